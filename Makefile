# Two commands do all the set-up on a fresh machine:
#   make datagen PRESET=smoke   install, then generate a small dataset (minutes); `make datagen` is the paper run
#   make test                   install, then run the fast test suite
VENV   ?= .venv
PRESET ?= paper
STAMP  := $(VENV)/.installed

.PHONY: install datagen test test-slow lint

$(STAMP): pyproject.toml scripts/bootstrap.sh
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
