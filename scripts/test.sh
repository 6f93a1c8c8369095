#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (geeco and hil_sim, headless MuJoCo) and the
# Python training package. Installs what is missing first (scripts/setup.sh).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup.sh
cargo test --workspace --locked
# The benchmark is a bench target, which cargo test does not build: keep it compiling.
cargo build --workspace --locked --benches
.venv/bin/python -m pytest models/tests
