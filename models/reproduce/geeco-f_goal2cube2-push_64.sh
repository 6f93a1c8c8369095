#!/usr/bin/env bash
# Reproduces models/geeco-f_goal2cube2-push_64.onnx from nothing: the pick-and-place model's
# first stage as the warm start, four push recordings, seven warm-started push runs with
# closed-loop selection on the validation split after each, and the held-out table. The shipped
# chain trained for 602 min in all on this project's 2-core machine (its card); recording
# 11000 episodes (3000 took 20 min) and the selections add about three hours. Re-run
# it to continue after a stop.
#
# The shipped chain stopped some runs early by wall time (train --max-minutes) across session
# boundaries; this script runs every schedule to its end, so it reproduces the recipe, not the
# exact weights. Its result lands in runs/reproduce/; compare its table with the card's.
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
MODEL=geeco-f_goal2cube2-push_64
NOISY=(--scenario goal2cube2-push --res 64 --seed 7 --noise 0.5 --noise-rate 0.3)
setup

# 1. The pick-and-place model's first stage (clean demonstrations) is the warm start.
pick_stage1

# 2. Pushing, on demonstrations with execution noise (DART).
record goal2cube2-push-64-dart "${NOISY[@]}" --episodes 1000
train f-push-64-dart --data data/goal2cube2-push-64-dart "${F64[@]}" --amp bf16 \
    --steps 40000 --lr 1e-4 --init-from "$RUNS/f-pick-64/best.pt" --keep-every 4000 --val-every 2000
select_model f-push-64-dart goal2cube2-push "$RUNS/base-$MODEL.onnx" \
    step_24000.pt step_32000.pt best.pt last.pt

# 3. Three times the noisy data, lr decayed.
record goal2cube2-push-64-dart3k "${NOISY[@]}" --episodes 3000
train f-push-64-dart3k --data data/goal2cube2-push-64-dart3k "${F64[@]}" --amp bf16 \
    --steps 19500 --lr 1e-4 --lr-decay-from 9500 --lr-final 1e-5 \
    --init-from "$RUNS/base-$MODEL.onnx" \
    --keep-every 4000 --val-every 2000
select_model f-push-64-dart3k goal2cube2-push "$RUNS/base2-$MODEL.onnx" \
    step_12000.pt step_16000.pt last.pt "$RUNS/base-$MODEL.onnx"

# 4. 6000 noisy episodes (the 3000 above, then 3000 more of the same seed) and 3000 with
#    noise in the contact phases too.
extend_recording goal2cube2-push-64-dart3k goal2cube2-push-64-dart6k
record goal2cube2-push-64-dart6k "${NOISY[@]}" --episodes 6000
record goal2cube2-push-64-dart3k-contact "${NOISY[@]}" --episodes 3000 --contact-noise 0.15
train f-push-64-dart6k-contact --data data/goal2cube2-push-64-dart6k \
    data/goal2cube2-push-64-dart3k-contact "${F64[@]}" --amp bf16 --steps 20000 --lr 1e-4 \
    --lr-decay-from 10000 --lr-final 1e-5 --init-from "$RUNS/base2-$MODEL.onnx" \
    --keep-every 4000 --val-every 2000
select_model f-push-64-dart6k-contact goal2cube2-push "$RUNS/base3-$MODEL.onnx" \
    step_12000.pt step_16000.pt last.pt "$RUNS/base2-$MODEL.onnx"

# 5-7. The same 9000 episodes and the same schedule again, each stage from the one before;
#      selected on 200 validation tasks (60 cannot tell these models apart).
repeat_stage() {   # repeat_stage RUN FROM.onnx OUT.onnx
    train "$1" --data data/goal2cube2-push-64-dart6k data/goal2cube2-push-64-dart3k-contact \
        "${F64[@]}" --amp bf16 --steps 20000 --lr 1e-4 --lr-decay-from 10000 --lr-final 1e-5 \
        --init-from "$2" --keep-every 4000 --val-every 2000
    TRIALS=200 select_model "$1" goal2cube2-push "$3" last.pt step_16000.pt "$2"
}
repeat_stage f-push-64-stage5 "$RUNS/base3-$MODEL.onnx" "$RUNS/base4-$MODEL.onnx"
repeat_stage f-push-64-stage6 "$RUNS/base4-$MODEL.onnx" "$RUNS/base5-$MODEL.onnx"
repeat_stage f-push-64-stage7 "$RUNS/base5-$MODEL.onnx" "$RUNS/base6-$MODEL.onnx"

# 8. Truncated backpropagation through 4 consecutive windows, with a moving average of the
#    weights; every candidate (the seventh stage's model among them) scored with the daemon's
#    deadband 0.03, which the selected model carries (docs/experiments.md, "A deadband on the
#    daemon's moves" and "Truncated backpropagation through 4 windows").
train f-push-64-bptt4 --data data/goal2cube2-push-64-dart6k data/goal2cube2-push-64-dart3k-contact \
    "${F64[@]}" --amp bf16 --seq-len 4 --steps 6000 --lr 1e-4 --lr-decay-from 3000 \
    --lr-final 1e-5 --init-from "$RUNS/base6-$MODEL.onnx" --keep-every 1500 --val-every 1500 \
    --ema 0.999
TRIALS=200 DEADBAND=0.03 select_model f-push-64-bptt4 goal2cube2-push "$RUNS/$MODEL.onnx" \
    ema_last.pt last.pt ema_step_4500.pt ema_step_3000.pt "$RUNS/base6-$MODEL.onnx"

evaluate "$RUNS/$MODEL.onnx" goal2cube2-push "$RUNS/eval_$MODEL.json"
card "$RUNS/$MODEL.onnx" "$RUNS/f-push-64-stage7" "$RUNS/eval_$MODEL.json"
stage "done: $RUNS/$MODEL.onnx, table in $RUNS/eval_$MODEL.json" \
    "(shipped: the first 200 of models/reports/eval_${MODEL}_test1000.json)"
