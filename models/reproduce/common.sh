# Shared steps of the reproduction scripts beside this file; sourced, not run.
#
# Every step can be re-run: `hil_sim record` resumes a partly written dataset, `train
# --resume` continues a run from its last.pt (or starts it), an evaluation goes on from its
# finished trials (`eval --resume`), and a selection or evaluation whose output exists is
# skipped. So a reproduction that is stopped (a session's end, Ctrl-C) goes on where
# it stopped when its script is started again. Data goes to data/, runs to runs/reproduce/,
# nothing in models/ is overwritten. Run names are the script's own (f-pick-64-lowlr, ...: one
# per stage of the chain, in order); the cards and RESULTS.md name the runs of the chain as it
# was first run (runs/lam1-pick-64-lowlr, ...). runs/reproduce/baseN-MODEL.onnx is the model
# the Nth selection of a chain chose.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
PY="$ROOT/.venv/bin/python"
HIL="$ROOT/target/release/hil_sim"
RUNS="runs/reproduce"
SCRIPT="$(realpath --relative-to="$ROOT" "${BASH_SOURCE[1]}")"   # the script that sourced this

stage() { echo; echo "== $(date -u +%H:%M:%S) $*"; }

setup() {
    stage "setup: packages, MuJoCo, .venv, release build"
    bash scripts/setup.sh
    cargo build --release --locked -p geeco -p hil_sim
    mkdir -p "$RUNS" data
}

# record DATASET hil_sim-record-arguments...
record() {
    local name="$1"; shift
    stage "record data/$name"
    "$HIL" record "$@" --out "data/$name"
}

# extend_recording FROM TO: TO starts as FROM's episodes (hard links, no copy), so that a
# `record` into TO with the same seed and more episodes adds only the new ones. Made aside,
# then renamed: never half made. meta.json is a copy of its own, since record rewrites it.
extend_recording() {
    local from="data/$1" to="data/$2"
    if [ -e "$to" ]; then return; fi
    rm -rf "$to.part"
    cp -al "$from" "$to.part"
    rm "$to.part/meta.json"
    cp "$from/meta.json" "$to.part/"
    mv "$to.part" "$to"
}

# train RUN train-arguments...   (the run goes to runs/reproduce/RUN)
train() {
    local run="$1"; shift
    stage "train $RUNS/$run"
    "$PY" -m geeco_models.train "$@" --out "$RUNS/$run" --resume --no-progress
}

# select RUN SCENARIO OUT.onnx candidates...   (60 validation trials each, or TRIALS, both
# cores; with the daemon's deadband DEADBAND, 0 unless set, which the selected model carries); the selected model gets a card from its validation report, so that a later stage
# warm-started from it counts its training time. A candidate an earlier selection of this
# reproduction scored (the stage's start, say) is not run again (select_checkpoint --reuse).
select_model() {
    local run="$1" scenario="$2" out="$3"; shift 3
    stage "select among $*"
    # The card is written last: without it, a selection that stopped midway runs again.
    if [ -f "${out%.onnx}.md" ]; then echo "selected before: $out"; return; fi
    local earlier=()
    mapfile -t earlier < <(compgen -G "$RUNS/*/selection.json" || true)
    "$PY" models/scripts/select_checkpoint.py --run "$RUNS/$run" --scenario "$scenario" \
        --trials "${TRIALS:-60}" --deadband "${DEADBAND:-0}" --jobs 2 --out "$out" \
        --candidates "$@" --reuse "${earlier[@]}"
    local report
    report="$("$PY" -c 'import json, sys; print(json.load(open(sys.argv[1]))["selected"]["report"])' \
        "$RUNS/$run/selection.json")"
    card "$out" "$RUNS/$run" "$report"
}

# evaluate MODEL.onnx SCENARIO REPORT.json: the held-out test table, 200 trials, lockstep
# (a stopped evaluation goes on from its finished trials)
evaluate() {
    local model="$1" scenario="$2" report="$3"
    stage "evaluate $model on 200 held-out test tasks"
    if [ -f "$report" ]; then echo "evaluated before: $report"; return; fi
    "$HIL" eval --model "$model" --scenario "$scenario" --trials 200 --mode lockstep \
        --split test --seed 7 --jobs 2 --resume --report "$report"
}

# card MODEL.onnx RUN REPORT.json: the model card beside the model
card() {
    stage "model card for $1"
    "$PY" models/scripts/model_card.py --onnx "$1" --run "$2" --eval "$3" \
        --out "${1%.onnx}.md" --reproduce "$SCRIPT"
}

# GEECO-F at 64 px: the flags both GEECO-F chains train with (bf16 from their stage 2 on, as shipped)
F64=(--variant geeco-f --res 64 --lambda 1 --threads 2)

# pick_stage1: the clean pick-and-place recording and GEECO-F's first run on it, from scratch;
# the pick-and-place chain goes on from it and the push chain is warm-started from it.
pick_stage1() {
    record goal2cube2-pick-64 --scenario goal2cube2-pick --episodes 1000 --res 64 --seed 7
    train f-pick-64 --data data/goal2cube2-pick-64 "${F64[@]}" --steps 30000 --lr 3e-4 --val-every 1000
}
