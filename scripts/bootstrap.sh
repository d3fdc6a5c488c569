#!/usr/bin/env bash
# Installs everything the toolkit needs into a virtual environment (default .venv).
# Safe to re-run: each step checks first and skips what is already in place.
set -euo pipefail

VENV=${1:-.venv}
PYTHON=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-"torch==2.14.1 torchvision==0.29.1"}

log() { printf '[bootstrap] %s\n' "$*"; }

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

# 2. The virtual environment and Python packages.
if [ ! -x "$VENV/bin/python" ]; then
  log "creating virtual environment $VENV"
  "$PYTHON" -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
if ! "$VENV/bin/python" -c "import torch, torchvision" 2>/dev/null; then
  log "installing $TORCH_SPEC (large; taken from local disk where available)"
  $PIP install -q --upgrade pip
  # shellcheck disable=SC2086
  $PIP install -q $TORCH_SPEC
fi
log "installing the toolkit (editable) with its dev extra"
$PIP install -q -e ".[dev]"
log "done: $("$VENV/bin/python" -c 'import torch, mujoco; print(f"torch {torch.__version__}, mujoco {mujoco.__version__}")')"
