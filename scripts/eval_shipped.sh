#!/usr/bin/env bash
# Reproduces the success tables of the shipped models (RESULTS.md, model cards): held-out test
# tasks (test split of the datasets recorded with seed 7), lockstep, 200 steps, 200 trials each
# unless the flags say otherwise.
#
#   bash scripts/eval_shipped.sh [generalisation] [extra hil_sim eval flags]
#
# Without "generalisation": each model on its own Goal2Cube2 scenario (the Table I row), to
# out/eval_geeco-f_<scenario>_64.json. With it: the pick-and-place model on the four
# generalisation scenes, to out/eval_geeco-f_goal2cube2-pick_64_on_<scene>.json. Extra flags go
# to `hil_sim eval` and override the defaults (e.g. --trials 1000 --jobs 2).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
runs=("goal2cube2-pick goal2cube2-pick" "goal2cube2-push goal2cube2-push")
if [ "${1:-}" = generalisation ]; then
    shift
    runs=()
    for scene in fg-clutter bg-prisma nut-on-cone ball-in-cup; do
        runs+=("goal2cube2-pick $scene")
    done
fi
cargo build --release --locked -p geeco -p hil_sim
mkdir -p out
for run in "${runs[@]}"; do
    read -r trained scenario <<<"$run"
    suffix=$([ "$trained" = "$scenario" ] && true || echo "_on_$scenario")
    target/release/hil_sim eval --model "models/geeco-f_${trained}_64.onnx" --scenario "$scenario" \
        --trials 200 --mode lockstep --split test --seed 7 \
        --report "out/eval_geeco-f_${trained}_64${suffix}.json" "$@"
done
