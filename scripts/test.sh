#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (geeco and hil_sim, headless MuJoCo), the
# Python training package, and the Gymnasium environment built from hil_sim. Installs what is
# missing first (scripts/setup.sh).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup.sh
# geeco_gym is a Python extension: maturin builds it below (cargo alone would link it to
# libpython, which a stock Debian lacks without python3-dev).
cargo test --workspace --exclude geeco_gym --locked
# The benchmark is a bench target, which cargo test does not build: keep it compiling.
cargo build --workspace --exclude geeco_gym --locked --benches
.venv/bin/python -m pytest models/tests
# The environment's extension module, in release (sharing target/ with the main job's build).
(cd hil_sim/gym && VIRTUAL_ENV="$ROOT/.venv" "$ROOT/.venv/bin/maturin" develop --release --locked -q)
.venv/bin/python -m pytest hil_sim/gym/tests
