#!/usr/bin/env bash
# Reproduces models/geeco-f_goal2cube2-pick_64.onnx from nothing: three recordings (the last
# one later extended to twice its episodes), a training chain of three warm-started runs and a
# low-lr polish, then stage 3's schedule and the polish once more, and that schedule once more
# on the doubled recording, then a short low-lr fine-tune on the first 3000 episodes;
# closed-loop selection on the validation split after each shipped stage, and the held-out
# table. The shipped chain trained for 465 min in all on this
# project's 2-core machine (its card); recording 8000 episodes (3000 took 20 min) and the
# selections add about two hours. Re-run it to continue after a stop.
#
# The shipped chain stopped some runs early by wall time (train --max-minutes) across session
# boundaries; this script runs every schedule to its end, so it reproduces the recipe, not the
# exact weights. Its result lands in runs/reproduce/; compare its table with the card's.
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"
MODEL=geeco-f_goal2cube2-pick_64
setup

# 1. From scratch on clean demonstrations.
pick_stage1

# 2. Fine-tuned on demonstrations with execution noise (DART): they show recoveries.
record goal2cube2-pick-64-dart --scenario goal2cube2-pick --episodes 1000 --res 64 --seed 7 \
    --noise 0.5 --noise-rate 0.3
train f-pick-64-dart --data data/goal2cube2-pick-64-dart "${F64[@]}" --amp bf16 \
    --steps 40000 --lr 1e-4 --init-from "$RUNS/f-pick-64/best.pt" --keep-every 4000 --val-every 2000
select_model f-pick-64-dart goal2cube2-pick "$RUNS/base-$MODEL.onnx" \
    step_16000.pt step_24000.pt step_32000.pt best.pt last.pt

# 3. Three times the noisy data, lr decayed, warm-started from stage 2's selected model; the
#    stage-2 model stays a candidate, so it is only replaced when validation says so.
record goal2cube2-pick-64-dart3k --scenario goal2cube2-pick --episodes 3000 --res 64 --seed 7 \
    --noise 0.5 --noise-rate 0.3
train f-pick-64-dart3k --data data/goal2cube2-pick-64-dart3k "${F64[@]}" --amp bf16 \
    --steps 19500 --lr 1e-4 --lr-decay-from 9500 --lr-final 1e-5 \
    --init-from "$RUNS/base-$MODEL.onnx" \
    --keep-every 4000 --val-every 2000
select_model f-pick-64-dart3k goal2cube2-pick "$RUNS/base2-$MODEL.onnx" \
    step_12000.pt step_16000.pt last.pt "$RUNS/base-$MODEL.onnx"

# 4. A polish on the same data in float32 at a fifth of stage 3's first learning rate, held for
#    4000 steps (GEECO-D's recipe; docs/experiments.md, "A low-lr polish"), selected against stage 3 on
#    200 validation trials.
train f-pick-64-polish --data data/goal2cube2-pick-64-dart3k "${F64[@]}" --threads 1 --amp off \
    --steps 4000 --lr 2e-5 --init-from "$RUNS/base2-$MODEL.onnx" --keep-every 2000 --val-every 2000
TRIALS=200 select_model f-pick-64-polish goal2cube2-pick "$RUNS/base3-$MODEL.onnx" \
    step_4000.pt "$RUNS/base2-$MODEL.onnx"

# 5. Stage 3's schedule once more, shortened to 16000 steps, from the polished model (the pair
#    that lifted GEECO-D; docs/experiments.md, "The stage-and-polish pair"). Its end is not selected on
#    its own: the polish below starts from it.
train f-pick-64-pair-stage --data data/goal2cube2-pick-64-dart3k "${F64[@]}" --threads 1 \
    --amp bf16 --steps 16000 --lr 1e-4 --lr-decay-from 8000 --lr-final 1e-5 \
    --init-from "$RUNS/base3-$MODEL.onnx" --keep-every 4000 --val-every 2000

# 6. The polish once more, bf16, 2000 steps at 2e-5, selected against step 4's model.
train f-pick-64-pair-polish --data data/goal2cube2-pick-64-dart3k "${F64[@]}" --threads 1 \
    --amp bf16 --steps 2000 --lr 2e-5 --init-from "$RUNS/f-pick-64-pair-stage/last.pt" \
    --keep-every 2000 --val-every 2000
TRIALS=200 select_model f-pick-64-pair-polish goal2cube2-pick "$RUNS/base4-$MODEL.onnx" \
    last.pt "$RUNS/base3-$MODEL.onnx"

# 7. The 3000-episode recording extended to 6000 (the same seed and noise: 3000 more training
#    tasks), then stage 5's schedule on it, selected against step 6's model. A polish after it
#    (2000 steps at 2e-5) scored below it on validation and is not part of the chain.
extend_recording goal2cube2-pick-64-dart3k goal2cube2-pick-64-dart6k
record goal2cube2-pick-64-dart6k --scenario goal2cube2-pick --episodes 6000 --res 64 --seed 7 \
    --noise 0.5 --noise-rate 0.3
train f-pick-64-6k-stage --data data/goal2cube2-pick-64-dart6k "${F64[@]}" --threads 1 \
    --amp bf16 --steps 16000 --lr 1e-4 --lr-decay-from 8000 --lr-final 1e-5 \
    --init-from "$RUNS/base4-$MODEL.onnx" --keep-every 4000 --val-every 2000
TRIALS=200 select_model f-pick-64-6k-stage goal2cube2-pick "$RUNS/base5-$MODEL.onnx" \
    last.pt "$RUNS/base4-$MODEL.onnx"

# 8. A short low-lr fine-tune on the first 3000 episodes (the dart3k recording, 1504 training
#    episodes): 3000 steps, lr 3e-5 held to 1500, then linear to 1e-5, float32 (made as the
#    lambda-1 control of the lambda-0 measurement; docs/experiments.md, "Lambda 0 against
#    lambda 1 in a fine-tune"), selected against step 7's model.
train f-pick-64-lowlr --data data/goal2cube2-pick-64-dart3k "${F64[@]}" --threads 1 \
    --amp off --precompute no --steps 3000 --lr 3e-5 --lr-decay-from 1500 --lr-final 1e-5 \
    --init-from "$RUNS/base5-$MODEL.onnx" --keep-every 0 --val-every 3000
TRIALS=200 select_model f-pick-64-lowlr goal2cube2-pick "$RUNS/$MODEL.onnx" \
    last.pt "$RUNS/base5-$MODEL.onnx"

evaluate "$RUNS/$MODEL.onnx" goal2cube2-pick "$RUNS/eval_$MODEL.json"
card "$RUNS/$MODEL.onnx" "$RUNS/f-pick-64-lowlr" "$RUNS/eval_$MODEL.json"
stage "done: $RUNS/$MODEL.onnx, table in $RUNS/eval_$MODEL.json" \
    "(shipped: the first 200 of models/reports/eval_${MODEL}_test1000.json)"
