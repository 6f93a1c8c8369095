#!/usr/bin/env bash
# Reproduces the success tables of the shipped models (RESULTS.md, model cards): 200 held-out
# test tasks each (test split of the datasets recorded with seed 7), lockstep, 200 steps.
# Usage: bash scripts/eval_shipped.sh [extra hil_sim eval flags, e.g. --jobs 2]
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
cargo build --release --locked -p geeco -p hil_sim
mkdir -p out
for scenario in goal2cube2-pick goal2cube2-push; do
    target/release/hil_sim eval --model "models/geeco-f_${scenario}_64.onnx" --scenario "$scenario" \
        --trials 200 --mode lockstep --split test --seed 7 \
        --report "out/eval_geeco-f_${scenario}_64.json" "$@"
done
