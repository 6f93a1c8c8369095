#!/usr/bin/env bash
# The main job: installs what it runs (MuJoCo and the build packages; no Python packages),
# builds the controller and the simulator in release, and runs the shipped GEECO-F
# pick-and-place model in closed loop on 20 held-out test tasks at wall-clock 25 Hz, printing
# the success table and the controller's latency summary.
# Extra arguments go to `hil_sim eval` (e.g. --trials 200 --mode lockstep --jobs 2).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

bash scripts/setup_mujoco.sh
cargo build --release --locked -p geeco -p hil_sim
mkdir -p out
target/release/hil_sim eval \
    --model models/geeco-f_goal2cube2-pick_64.onnx \
    --scenario goal2cube2-pick --split test --seed 7 \
    --trials 20 --mode realtime \
    --report out/demo_report.json --video out/demo_video "$@"
