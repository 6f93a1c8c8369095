#!/usr/bin/env bash
# Installs everything the project needs on a fresh Debian machine with the Rust toolchain and
# Python 3.11, idempotently: the EGL/Mesa packages and MuJoCo 3.17 (scripts/setup_mujoco.sh) and
# the Python training package with its test tools. A second run only checks and returns.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup_mujoco.sh

PY="$(command -v python3)"
if ! "$PY" -c "import geeco_models, torch, onnx, onnxruntime, safetensors, tqdm, pytest" 2>/dev/null; then
    echo "setup: installing the Python package models/ (PyTorch, ONNX, onnxruntime, pytest)"
    "$PY" -m pip install -q -e "./models[test]"
fi
echo "setup: ready"
