#!/usr/bin/env bash
# Reproduces the success tables of the shipped models (RESULTS.md, model cards): held-out test
# tasks (test split of the datasets recorded with seed 7), lockstep, 200 steps, 200 trials each
# unless the flags say otherwise.
#
#   bash scripts/eval_shipped.sh [generalisation] [extra hil_sim eval flags]
#
# Without "generalisation": every model in models/ on the Goal2Cube2 scenario it was trained
# for (the Table I rows), to out/eval_<model>.json. With it: each pick-and-place model on the
# four generalisation scenes, to out/eval_<model>_on_<scene>.json. Extra flags go to
# `hil_sim eval` and override the defaults (e.g. --trials 1000 --jobs 2).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scenes=()
if [ "${1:-}" = generalisation ]; then
    shift
    scenes=(fg-clutter bg-prisma nut-on-cone ball-in-cup)
fi
cargo build --release --locked -p geeco -p hil_sim
mkdir -p out
for model in models/geeco-*_goal2cube2-*_64.onnx; do
    name="$(basename "$model" .onnx)"     # geeco-<variant>_<scenario>_64
    trained="${name#*_}"; trained="${trained%_*}"
    runs=("$trained")
    if [ ${#scenes[@]} -gt 0 ]; then
        [ "$trained" = goal2cube2-pick ] || continue
        runs=("${scenes[@]}")
    fi
    for scenario in "${runs[@]}"; do
        suffix=$([ "$scenario" = "$trained" ] && true || echo "_on_$scenario")
        target/release/hil_sim eval --model "$model" --scenario "$scenario" \
            --trials 200 --mode lockstep --split test --seed 7 \
            --report "out/eval_${name}${suffix}.json" "$@"
    done
done
