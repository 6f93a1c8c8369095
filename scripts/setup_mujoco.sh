#!/usr/bin/env bash
# Installs what the Rust binaries need to build and run on a stock Debian 12/13 machine, and
# nothing more (no Python packages): the Debian packages for building (a C toolchain, some
# crates compile C) and for headless offscreen rendering (EGL on Mesa), and MuJoCo 3.17.0's
# shared library in the project (.mujoco/lib), taken from PyPI's wheel with Python's standard
# library only (a minimal Debian has no pip). Checks the Rust toolchain. Idempotent: a second
# run only checks and returns.
set -euo pipefail

MUJOCO_VERSION=3.17.0
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# Cargo.toml's rust-version: what the locked dependencies (mujoco-rs 7) need.
RUST_MIN="$(sed -n 's/^rust-version *= *"\(.*\)"/\1/p' "$ROOT/Cargo.toml")"
LIB_DIR="$ROOT/.mujoco/lib"
DL_DIR="${MUJOCO_WHEEL_DIR:-$ROOT/.mujoco/wheel}"
SO="libmujoco.so.$MUJOCO_VERSION"

# 1. Debian packages: python3 (for the wheel below), a C toolchain, EGL on Mesa's software
#    (llvmpipe) device.
PKGS=(python3 ca-certificates gcc libc6-dev pkg-config libegl1 libegl-mesa0 libgl1-mesa-dri
      libgles2 libopengl0)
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

# 2. The Rust toolchain: cargo would refuse an older rustc too, but only after fetching crates.
if ! command -v cargo >/dev/null; then
    echo "setup_mujoco: no cargo on PATH; install Rust $RUST_MIN or newer with rustup (https://rustup.rs)" >&2
    exit 1
fi
have="$(rustc --version | awk '{print $2}')"
if [ "$(printf '%s\n%s\n' "$RUST_MIN" "$have" | sort -V | head -n1)" != "$RUST_MIN" ]; then
    echo "setup_mujoco: rustc $have is older than $RUST_MIN, which the locked dependencies need; run: rustup update stable" >&2
    exit 1
fi

# 3. The shared library, unpacked from PyPI's wheel (the wheel bundles libmujoco.so).
if [ ! -f "$LIB_DIR/$SO" ]; then
    mkdir -p "$LIB_DIR" "$DL_DIR"
    echo "setup_mujoco: fetching MuJoCo $MUJOCO_VERSION from PyPI's wheel"
    python3 - "$MUJOCO_VERSION" "$DL_DIR" "$LIB_DIR" "$SO" <<'PY'
import glob, hashlib, json, os, shutil, sys, urllib.request, zipfile

version, dl_dir, lib_dir, so = sys.argv[1:5]
wheels = glob.glob(os.path.join(dl_dir, f"mujoco-{version}-*manylinux*x86_64*.whl"))
if wheels:
    whl = wheels[0]
else:
    # PyPI's simple index in its JSON form (PEP 691): file names, URLs and sha256 digests.
    req = urllib.request.Request("https://pypi.org/simple/mujoco/",
                                 headers={"Accept": "application/vnd.pypi.simple.v1+json"})
    with urllib.request.urlopen(req, timeout=60) as r:
        files = json.load(r)["files"]
    # Any CPython build carries the same libmujoco.so; take the first manylinux x86_64 one.
    f = next(f for f in files if f["filename"].startswith(f"mujoco-{version}-")
             and "manylinux" in f["filename"] and f["filename"].endswith("x86_64.whl"))
    whl = os.path.join(dl_dir, f["filename"])
    with urllib.request.urlopen(f["url"], timeout=600) as r, open(whl + ".part", "wb") as out:
        shutil.copyfileobj(r, out)
    digest = hashlib.sha256(open(whl + ".part", "rb").read()).hexdigest()
    if digest != f["hashes"]["sha256"]:
        sys.exit(f"setup_mujoco: {f['filename']}: sha256 {digest}, PyPI says {f['hashes']['sha256']}")
    os.replace(whl + ".part", whl)
with zipfile.ZipFile(whl) as z, z.open("mujoco/" + so) as src, open(os.path.join(lib_dir, so + ".part"), "wb") as dst:
    shutil.copyfileobj(src, dst)
os.replace(os.path.join(lib_dir, so + ".part"), os.path.join(lib_dir, so))
PY
fi
ln -sfn "$SO" "$LIB_DIR/libmujoco.so"
echo "setup_mujoco: MuJoCo $MUJOCO_VERSION ready in $LIB_DIR"
