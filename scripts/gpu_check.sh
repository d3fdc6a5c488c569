#!/usr/bin/env bash
# The prepared GPU check (scripts/gpu_check.py): install, then datagen with EGL, a few hundred
# iterations of the paper's Mask-RG, an evaluation, one JSON. About 10 minutes on one GPU.
#
#   bash scripts/gpu_check.sh [OUT.json]             installs from the lock (scripts/bootstrap.sh)
#   WHEELS=DIR bash scripts/gpu_check.sh [OUT.json]  a node with no package index: installs the
#                                                    toolkit's dependencies from a wheel folder
#   NO_INSTALL=1 bash scripts/gpu_check.sh [OUT.json] uses python3's packages as they are
#
# The lock pins CPython 3.11 wheels; a node with another Python (or its own CUDA torch) takes
# WHEELS or NO_INSTALL, and the JSON records the versions it ran with.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-gpu_check.json}
export MUJOCO_GL=${MUJOCO_GL:-egl}
export PYTHONUNBUFFERED=1

if [ "${NO_INSTALL:-0}" = 1 ]; then
  export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH}
  PY=python3
elif [ -n "${WHEELS:-}" ]; then
  # torch and torchvision are left to the node (its CUDA build); the rest comes from the folder.
  python3 -m pip install -q --no-index --find-links "$WHEELS" --target /tmp/gpu_check_site \
    mujoco trimesh manifold3d networkx coacd pycocotools faster-coco-eval \
    opencv-python-headless gymnasium matplotlib tqdm tomli-w scipy
  export PYTHONPATH=/tmp/gpu_check_site:$PWD
  PY=python3
else
  bash scripts/bootstrap.sh
  PY=.venv/bin/python
fi
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv || true
exec "$PY" scripts/gpu_check.py --out "$OUT"
