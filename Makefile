# Two commands do all the set-up on a fresh machine:
#   make datagen PRESET=smoke   install, then generate a small dataset (minutes); `make datagen` is the paper run
#   make test                   install, then run the fast test suite
# Installs follow requirements/lock.txt exactly; `make lock` / `make lock-upgrade` change it.
VENV   ?= .venv
PRESET ?= paper
STAMP  := $(VENV)/.installed
LOCK   := requirements/lock.txt
# The tool that compiles the lock, in a venv of its own (pinned, so the lock's format is too).
LOCK_VENV  := .venv-lock
PIP_TOOLS  := pip-tools==7.7.0
COMPILE    := $(LOCK_VENV)/bin/pip-compile pyproject.toml requirements/lock.in --extra dev \
              --generate-hashes --allow-unsafe --strip-extras --no-emit-index-url \
              --no-emit-find-links --output-file $(LOCK)

.PHONY: install datagen test test-slow lint lock lock-upgrade

$(STAMP): pyproject.toml scripts/bootstrap.sh $(LOCK)
	bash scripts/bootstrap.sh $(VENV)
	touch $(STAMP)

install: $(STAMP)

datagen: $(STAMP)
	$(VENV)/bin/pipelines run datagen --preset $(PRESET)

test: $(STAMP)
	$(VENV)/bin/python -m pytest

test-slow: $(STAMP)
	$(VENV)/bin/python -m pytest -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .

$(LOCK_VENV)/bin/pip-compile:
	python3 -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install -q $(PIP_TOOLS)

# Re-resolve after editing pyproject.toml or requirements/lock.in, keeping every other pin.
lock: $(LOCK_VENV)/bin/pip-compile
	$(COMPILE)

# Move every package to the newest version the ranges and requirements/lock.in allow. Then run
# `make install test test-slow`: a geometry or physics upgrade shows up there first.
lock-upgrade: $(LOCK_VENV)/bin/pip-compile
	$(COMPILE) --upgrade
