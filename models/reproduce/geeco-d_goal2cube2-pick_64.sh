#!/usr/bin/env bash
# Reproduces the GEECO-D pick-and-place row (64 px) from nothing: the GEECO-F pick-and-place
# model's whole chain first (geeco-f_goal2cube2-pick_64.sh, which records the data this stage
# uses too), then one GEECO-D run warm-started from the shared weights (all but psi_DYN and its
# LSTM input columns; models/README.md, "Warm start across variants") of that chain's stage 3,
# GEECO-F before its own polish, as the shipped GEECO-D was; then a low-lr polish, the first
# stage's schedule once more from the polished model, a second polish, closed-loop selection on
# the validation split after each; last, the first stage's schedule on the 6000-episode
# recording the GEECO-F script makes; then a fine-tune with a drifting back wall in a third of
# the episodes (for BG:Prisma), and the held-out table. The shipped GEECO-D chain trained
# for 608 min in all on this project's 2-core machine (its card), its GEECO-F start included.
# Re-run it to continue after a stop.
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
MODEL=geeco-d_goal2cube2-pick_64
BASE="$RUNS/base2-geeco-f_goal2cube2-pick_64.onnx"   # GEECO-F before its polish, as shipped
bash "$(dirname "${BASH_SOURCE[0]}")/geeco-f_goal2cube2-pick_64.sh"

# 1. GEECO-D on the 3000-episode noisy recording, from GEECO-F's weights, lr decayed.
train d-pick-64-from-f --data data/goal2cube2-pick-64-dart3k \
    --variant geeco-d --res 64 --lambda 1 --threads 1 --amp bf16 \
    --steps 20000 --lr 1e-4 --lr-decay-from 10000 --lr-final 1e-5 \
    --init-from "$BASE" --keep-every 5000 --val-every 2500
select_model d-pick-64-from-f goal2cube2-pick "$RUNS/base-$MODEL.onnx" \
    step_10000.pt step_15000.pt best.pt last.pt

# 2. A polish on the same data in float32 at a fifth of stage 1's first learning rate: 4000
#    steps at 2e-5 (the checkpoint kept), then 4000 decaying to 2e-6. Selected against
#    stage 1 on 200 validation trials: 60 cannot tell them apart.
train d-pick-64-polish --data data/goal2cube2-pick-64-dart3k \
    --variant geeco-d --res 64 --lambda 1 --threads 1 --amp off \
    --steps 8000 --lr 2e-5 --lr-decay-from 4000 --lr-final 2e-6 \
    --init-from "$RUNS/base-$MODEL.onnx" --keep-every 4000 --val-every 2000
TRIALS=200 select_model d-pick-64-polish goal2cube2-pick "$RUNS/base2-$MODEL.onnx" \
    step_4000.pt last.pt "$RUNS/base-$MODEL.onnx"

# 3. Stage 1's schedule, shortened to 16000 steps, from the polished model. Its end scores level
#    with its start on validation place and below it on pick, so the polish below starts from
#    the end of it (scored and carded here so that the chain's training time adds up).
train d-pick-64-stage2 --data data/goal2cube2-pick-64-dart3k \
    --variant geeco-d --res 64 --lambda 1 --threads 1 --amp bf16 \
    --steps 16000 --lr 1e-4 --lr-decay-from 8000 --lr-final 1e-5 \
    --init-from "$RUNS/base2-$MODEL.onnx" --keep-every 4000 --val-every 2000
TRIALS=200 select_model d-pick-64-stage2 goal2cube2-pick "$RUNS/base3-$MODEL.onnx" last.pt

# 4. The polish of step 2 once more (bf16 this time), on stage 3's end; its step 2000 was
#    kept (shipped from the fifteenth to the eighteenth stop) and is step 5's start.
train d-pick-64-stage2-polish --data data/goal2cube2-pick-64-dart3k \
    --variant geeco-d --res 64 --lambda 1 --threads 1 --amp bf16 \
    --steps 4000 --lr 2e-5 --init-from "$RUNS/base3-$MODEL.onnx" --keep-every 2000 --val-every 2000
TRIALS=200 select_model d-pick-64-stage2-polish goal2cube2-pick "$RUNS/base4-$MODEL.onnx" \
    step_2000.pt step_4000.pt "$RUNS/base2-$MODEL.onnx"

# 5. Step 3's schedule on twice the data (the 6000-episode recording of the GEECO-F script's
#    step 7: 3000 training episodes instead of 1504), from step 4's choice.
train d-pick-64-6k-stage --data data/goal2cube2-pick-64-dart6k \
    --variant geeco-d --res 64 --lambda 1 --threads 1 --amp bf16 \
    --steps 16000 --lr 1e-4 --lr-decay-from 8000 --lr-final 1e-5 \
    --init-from "$RUNS/base4-$MODEL.onnx" --keep-every 4000 --val-every 2000
TRIALS=200 select_model d-pick-64-6k-stage goal2cube2-pick "$RUNS/base5-$MODEL.onnx" \
    last.pt "$RUNS/base4-$MODEL.onnx"

# 6. BG:Prisma: step 5's choice fine-tuned on the same 6000 episodes plus 3000 recorded again
#    with a drifting striped back wall (a third of the training episodes; hil_sim/README.md,
#    "Backdrop randomisation"), 20000 steps at half step 5's learning rate, two threads.
record goal2cube2-pick-64-dart3k-drifting --scenario goal2cube2-pick --episodes 3000 --res 64 \
    --seed 7 --noise 0.5 --noise-rate 0.3 --backdrop drifting-stripes
train d-pick-64-6k-drift --data data/goal2cube2-pick-64-dart6k data/goal2cube2-pick-64-dart3k-drifting \
    --variant geeco-d --res 64 --lambda 1 --threads 2 --amp bf16 \
    --steps 20000 --lr 5e-5 --lr-decay-from 10000 --lr-final 5e-6 \
    --init-from "$RUNS/base5-$MODEL.onnx" --keep-every 5000 --val-every 5000
TRIALS=200 select_model d-pick-64-6k-drift goal2cube2-pick "$RUNS/$MODEL.onnx" \
    step_10000.pt last.pt

evaluate "$RUNS/$MODEL.onnx" goal2cube2-pick "$RUNS/eval_$MODEL.json"
card "$RUNS/$MODEL.onnx" "$RUNS/d-pick-64-6k-drift" "$RUNS/eval_$MODEL.json"
stage "done: $RUNS/$MODEL.onnx, table in $RUNS/eval_$MODEL.json" \
    "(shipped: the first 200 of models/reports/eval_${MODEL}_test1000.json)"
