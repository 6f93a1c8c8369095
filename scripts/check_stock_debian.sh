#!/usr/bin/env bash
# Runs the README's two set-up commands in a chroot of stock Debian, whose python3 is Debian's
# own (PEP 668: pip refuses to install outside a virtual environment; minbase has no pip,
# venv, compiler or EGL). Not part of CI; needs root and debootstrap.
#
#   [KEEP_CLONE=1] bash scripts/check_stock_debian.sh [CHROOT=/work/debian12] [SUITE=bookworm] [demo|test|both]
#
# The chroot gets a fresh clone of this repository's HEAD at /work/geeco. The Rust toolchain
# is the host's (rustup cannot fetch one here), mounted read-only; everything else (Debian
# packages, MuJoCo, the .venv and its PyPI packages) the README's commands install themselves.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CHROOT="${1:-/work/debian12}"
SUITE="${2:-bookworm}"
WHAT="${3:-both}"

if [ ! -x "$CHROOT/usr/bin/apt-get" ]; then
    debootstrap --variant=minbase "$SUITE" "$CHROOT" http://deb.debian.org/debian
fi
cp /etc/resolv.conf "$CHROOT/etc/resolv.conf"
# A host that reaches the registries through a TLS-inspecting proxy trusts the proxy's CA; the
# chroot must too (Debian's ca-certificates takes it in when it is installed or updated).
if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    mkdir -p "$CHROOT/usr/local/share/ca-certificates"
    cp /usr/local/share/ca-certificates/*.crt "$CHROOT/usr/local/share/ca-certificates/"
    [ -x "$CHROOT/usr/sbin/update-ca-certificates" ] && chroot "$CHROOT" update-ca-certificates >/dev/null
fi
mounts=()
bind() {  # bind SRC DST [ro]
    mkdir -p "$CHROOT$2"
    mountpoint -q "$CHROOT$2" || { mount --bind "$1" "$CHROOT$2"; mounts+=("$CHROOT$2"); }
    [ "${3:-}" = ro ] && mount -o remount,bind,ro "$CHROOT$2" || true
}
cleanup() { for ((i=${#mounts[@]}-1; i>=0; i--)); do umount -l "${mounts[$i]}" || true; done; }
trap cleanup EXIT
# The chroot's root must be a mount point of its own, as a machine's is: `unshare -m` (the
# small-/dev/shm test) makes the root's propagation private and fails on a plain folder.
mountpoint -q "$CHROOT" || { mount --bind "$CHROOT" "$CHROOT"; mounts+=("$CHROOT"); }
bind /proc /proc; bind /sys /sys; bind /dev /dev; bind /dev/shm /dev/shm
bind "$HOME/.rustup" /root/.rustup ro
bind "$HOME/.cargo/bin" /root/.cargo/bin ro

# KEEP_CLONE=1 reruns in the clone (and build) of the previous run.
if [ "${KEEP_CLONE:-0}" != 1 ] || [ ! -d "$CHROOT/work/geeco" ]; then
    rm -rf "$CHROOT/work/geeco"
    mkdir -p "$CHROOT/work"
    git clone -q "$ROOT" "$CHROOT/work/geeco"
fi
run() {
    chroot "$CHROOT" /usr/bin/env -i HOME=/root PATH=/root/.cargo/bin:/usr/sbin:/usr/bin:/sbin:/bin \
        TERM=dumb bash -c "cd /work/geeco && $1"
}
echo "check_stock_debian: $(run 'python3 --version 2>&1 || echo no python3'), $(run '. /etc/os-release; echo $PRETTY_NAME')"
if [ "$WHAT" != test ]; then
    echo "check_stock_debian: the main job"
    run "bash scripts/demo.sh"
fi
if [ "$WHAT" != demo ]; then
    echo "check_stock_debian: all tests"
    run "bash scripts/test.sh"
fi
