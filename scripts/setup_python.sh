#!/usr/bin/env bash
# Creates the project's Python environment (.venv) and installs the training package and the
# test tools into it, idempotently. Works with Debian's own python3, which refuses pip installs
# outside a virtual environment (PEP 668): python3-venv and python3-pip are installed if missing.
#
# The environment sees the interpreter's own site-packages (--system-site-packages), so a
# machine whose python3 already has PyTorch does not download it again; on Debian's python3
# that site is empty of these packages and pip installs them into .venv.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
VENV="$ROOT/.venv"
PY="$VENV/bin/python"

if [ ! -x "$PY" ]; then
    if ! python3 -c "import venv, ensurepip" 2>/dev/null; then
        echo "setup_python: installing python3-venv python3-pip"
        SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv python3-pip
    fi
    echo "setup_python: creating $VENV"
    python3 -m venv --system-site-packages "$VENV"
fi

# torchcodec (LeRobot's video decoder) loads the system's FFmpeg libraries.
if ! compgen -G "/usr/lib/*/libavcodec.so.*" >/dev/null; then
    echo "setup_python: installing FFmpeg's libraries (Debian package ffmpeg)"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends ffmpeg
fi
if ! "$PY" -c "import geeco_models, torch, onnx, onnxruntime, safetensors, tqdm, matplotlib, huggingface_hub, pytest, ledataset, torchcodec, av" 2>/dev/null; then
    # Say so plainly before pip fails half-way with Errno 28: PyTorch and the rest need about
    # 8 GB, in .venv and in pip's temporary folder (both on this disk unless TMPDIR is not).
    FREE_GB=$(( $(df --output=avail -k "$ROOT" | tail -n 1) / 1048576 ))
    if ! "$PY" -c "import torch" 2>/dev/null && [ "$FREE_GB" -lt 8 ]; then
        echo "setup_python: only ${FREE_GB} GB free on the disk of $ROOT; installing PyTorch and the rest needs about 8 GB" >&2
        exit 1
    fi
    echo "setup_python: installing the Python package models/ into .venv (PyTorch, ONNX, onnxruntime, matplotlib, huggingface_hub, LeRobot's dataset package, pytest)"
    # lerobot-dataset without its declared requirements: they would downgrade numpy (see the
    # lerobot group in models/pyproject.toml); the ones its import needs are in that group.
    # --no-cache-dir: PyPI's PyTorch wheel brings about 4 GB of CUDA libraries; pip's cache
    # would keep a second copy of the downloads (a CI run once ran out of disk in this step).
    "$PY" -m pip install -q --no-cache-dir --no-deps lerobot-dataset==0.4.4
    "$PY" -m pip install -q --no-cache-dir -e "./models[test,lerobot]"
fi
# The Gymnasium environment's build tool and runtime (scripts/test.sh builds the package).
if ! "$PY" -c "import gymnasium" 2>/dev/null || [ ! -x "$VENV/bin/maturin" ]; then
    echo "setup_python: installing maturin and gymnasium into .venv"
    "$PY" -m pip install -q --no-cache-dir "maturin>=1.9.4,<2" "gymnasium>=1.0"
fi
echo "setup_python: ready ($PY)"
