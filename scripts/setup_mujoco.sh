#!/usr/bin/env bash
# Installs MuJoCo 3.17.0's shared library into the project (.mujoco/lib) and the Debian EGL/Mesa
# packages that headless offscreen rendering needs. Idempotent: re-running does nothing when all
# pieces are present. Needs only PyPI (for the wheel) and Debian's archive (for the packages).
set -euo pipefail

MUJOCO_VERSION=3.17.0
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
LIB_DIR="$ROOT/.mujoco/lib"
DL_DIR="${MUJOCO_WHEEL_DIR:-$ROOT/.mujoco/wheel}"
SO="libmujoco.so.$MUJOCO_VERSION"

# 1. Debian packages for EGL on Mesa's software (llvmpipe) device.
PKGS=(libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libopengl0)
missing=()
for p in "${PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
    echo "setup_mujoco: installing ${missing[*]}"
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}"
fi

# 2. The shared library, unpacked from PyPI's wheel (the wheel bundles libmujoco.so).
if [ ! -f "$LIB_DIR/$SO" ]; then
    mkdir -p "$LIB_DIR" "$DL_DIR"
    whl="$(ls "$DL_DIR"/mujoco-"$MUJOCO_VERSION"-*manylinux*x86_64*.whl 2>/dev/null | head -n1 || true)"
    if [ -z "$whl" ]; then
        echo "setup_mujoco: downloading mujoco==$MUJOCO_VERSION wheel from PyPI"
        PY="$(command -v python3 || command -v python)"
        "$PY" -m pip download --no-deps --only-binary=:all: --platform manylinux_2_28_x86_64 \
            --python-version 3.11 --dest "$DL_DIR" "mujoco==$MUJOCO_VERSION" >/dev/null
        whl="$(ls "$DL_DIR"/mujoco-"$MUJOCO_VERSION"-*.whl | head -n1)"
    fi
    "$(command -v python3 || command -v python)" - "$whl" "$LIB_DIR" "$SO" <<'PY'
import sys, zipfile, shutil, os
whl, out, so = sys.argv[1:4]
with zipfile.ZipFile(whl) as z, z.open("mujoco/" + so) as src, open(os.path.join(out, so + ".part"), "wb") as dst:
    shutil.copyfileobj(src, dst)
os.replace(os.path.join(out, so + ".part"), os.path.join(out, so))
PY
fi
ln -sfn "$SO" "$LIB_DIR/libmujoco.so"
echo "setup_mujoco: MuJoCo $MUJOCO_VERSION ready in $LIB_DIR"
