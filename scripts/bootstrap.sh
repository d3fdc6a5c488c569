#!/usr/bin/env bash
# Installs everything the toolkit needs into a virtual environment (default .venv), exactly as
# requirements/lock.txt pins it: every package at one version, checked against its sha256.
# Safe to re-run: each step checks first and skips what is already in place.
#
#   bash scripts/bootstrap.sh [VENV]              the lock (Linux x86-64, CPython 3.11)
#   UNLOCKED=1 bash scripts/bootstrap.sh [VENV]   pyproject's ranges instead, for other machines
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${1:-.venv}
PYTHON=${PYTHON:-python3}
LOCK=requirements/lock.txt

log() { printf '[bootstrap] %s\n' "$*"; }
die() { printf '[bootstrap] error: %s\n' "$*" >&2; exit 1; }

# 1. Headless GL for MuJoCo rendering (Mesa through EGL, OSMesa as a fallback).
gl_packages="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"
missing=""
for p in $gl_packages; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    log "installing headless GL packages:$missing"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >/dev/null
  else
    log "WARNING: headless GL packages missing:$missing"
    log "         install them (sudo apt-get install$missing) or rendering will fail."
  fi
fi

# 2. The lock is for one platform: say so before creating anything.
platform=$("$PYTHON" -c 'import platform, sys; print(f"{sys.platform}-{platform.machine()}-{sys.version_info[0]}.{sys.version_info[1]}")')
if [ "${UNLOCKED:-0}" != 1 ] && [ "$platform" != "linux-x86_64-3.11" ]; then
  die "$LOCK is for linux-x86_64 with Python 3.11, this is $platform. Point PYTHON at a
           Python 3.11, or install from pyproject's version ranges with
           UNLOCKED=1 bash scripts/bootstrap.sh (datasets may then differ from ours; every run's
           lock.json records the versions it was made with)."
fi

# 3. The virtual environment and the packages.
if [ ! -x "$VENV/bin/python" ]; then
  log "creating virtual environment $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
if [ "${UNLOCKED:-0}" = 1 ]; then
  log "UNLOCKED=1: installing from pyproject.toml's ranges (not reproducible)"
  $PIP install -q "torch>=2.4" "torchvision>=0.19"
  $PIP install -q -e ".[dev]"
else
  # --no-deps: the lock already lists every dependency; anything it misses is a lock bug that
  # the import check below reports, rather than pip quietly taking today's version.
  log "installing $LOCK (torch is large; pip takes it from local disk where available)"
  $PIP install -q --require-hashes --no-deps -r "$LOCK"
  # No build isolation: the build backend (setuptools) comes from the lock too.
  log "installing the toolkit (editable)"
  $PIP install -q --no-deps --no-build-isolation -e .
  "$VENV/bin/python" - "$LOCK" <<'PY'
import importlib.metadata as md
import re
import sys

pins = dict(re.findall(r"^([A-Za-z0-9_.\-]+)==(\S+)", open(sys.argv[1]).read(), re.M))
wrong = []
for name, version in sorted(pins.items()):
    try:
        have = md.version(name)
    except md.PackageNotFoundError:
        have = "missing"
    if have != version:
        wrong.append(f"{name} {have} (lock: {version})")
if wrong:
    sys.exit("[bootstrap] error: the environment does not match the lock: " + ", ".join(wrong))
print(f"[bootstrap] {len(pins)} packages match the lock")
PY
fi
log "done: $("$VENV/bin/python" -c 'import torch, mujoco, manifold3d; print(f"torch {torch.__version__}, mujoco {mujoco.__version__}")')"
