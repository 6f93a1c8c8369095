#!/usr/bin/env bash
# Installs everything the tests need on a fresh Debian machine, idempotently: what the Rust
# binaries need (scripts/setup_mujoco.sh) and the project's Python environment
# (scripts/setup_python.sh). A second run only checks and returns.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_mujoco.sh"
bash "$ROOT/scripts/setup_python.sh"
