"""Closed-loop trace of an exported policy beside the relabelling expert (a diagnostic).

    .venv/bin/python models/scripts/closed_loop_trace.py --onnx models/X.onnx \
        --scenario goal2cube2-push --split val --seed 7 --trials 0 5 17 [--steps 200] \
        [--deadband U] [--out runs/trace.npz]      # --trials -200: the first 200 trials

Runs the ONNX in onnxruntime in ``geeco_gym`` (hil_sim's own episodes, physics and metrics),
with the runtime's inputs (the model's K-frame buffer left-padded at the start, its dynamic image,
the current-against-target dynamic image, the LSTM state carried from zero, the model's
deadband), and at every step also asks the relabelling expert what it would command in the
state the policy reached. It prints, per trial, the outcome and where the policy's path parts
from the expert's: the first step the object is within 5 cm of its goal, whether it left
again, the object's distance to the goal at the end, and the mean |policy - expert| command
before and after the first success; for a failure, how many final steps it held still and how
far the other cube moved, and a closing line counts both. ``--out`` keeps the per-step arrays
(policy and expert commands, ee, object, goal, the other object) for plots. Closed loop here
is the gym's, not the daemon's: the numbers agree with ``hil_sim eval`` to onnxruntime's
rounding, not bit for bit.
"""

from __future__ import annotations

import argparse
import os
import sys

import geeco_gym
import gymnasium
import numpy as np
import onnxruntime as ort

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from geeco_models import dynimg  # noqa: E402

# geeco_gym registers one environment per hil_sim scenario: {scenario name: gym id}.
SCENARIO_IDS = {name: env for env, name in geeco_gym.ENV_IDS.items()}
SUCCESS_RADIUS = 0.05


def unit_chw(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(img.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)


def run_trial(sess: ort.InferenceSession, env, split: str, seed: int, index: int, steps: int,
              deadband: float = 0.0) -> dict:
    names = [i.name for i in sess.get_inputs()]
    if set(names) != {"obs", "dyn", "diff", "joints", "h", "c"}:
        sys.exit(f"inputs {names}: this diagnostic feeds GEECO-F models only")
    hidden = sess.get_inputs()[names.index("h")].shape[1]
    k = int(sess.get_modelmeta().custom_metadata_map["geeco.k"])  # the frame buffer's length
    obs, _ = env.reset(options={"split": split, "dataset_seed": seed, "index": index})
    target = unit_chw(obs["goal_image"])
    frames: list[np.ndarray] = []
    h = np.zeros((1, hidden), np.float32)
    c = h.copy()
    rec = {k: [] for k in ("policy", "expert", "ee", "obj", "goal", "other")}
    no_other = np.full(3, np.nan)  # scenes with one task object
    for _ in range(steps):
        cur = unit_chw(obs["image"])
        frames = frames[1:] + [cur] if frames else [cur] * k
        feed = {
            "obs": cur[None],
            "dyn": dynimg.dynamic_image_np(np.stack(frames))[None],
            "diff": dynimg.dynamic_image_np(np.stack([cur, target]))[None],
            "joints": obs["joints"][None],
            "h": h,
            "c": c,
        }
        dee, grip, _, _, h, c = sess.run(None, feed)
        expert = env.unwrapped.expert_action()
        truth = env.unwrapped.truth()
        move = np.clip(dee[0], -1, 1)
        if np.abs(move).max() < deadband:  # the daemon's deadband (src/controller.rs)
            move = np.zeros(3, np.float32)
        action = np.array([*move, float(grip[0].argmax()) - 1.0], np.float32)
        rec["policy"].append(action)
        rec["expert"].append(expert)
        rec["ee"].append(truth["ee"])
        rec["obj"].append(truth["obj"])
        rec["goal"].append(truth["goal"])
        rec["other"].append(no_other if truth["other"] is None else truth["other"])
        obs, _, _, _, info = env.step(action)
    out = {k: np.array(v) for k, v in rec.items()}
    out["info"] = info
    return out


# A failure that ends this many steps or more without a move: the policy thinks it is done.
HELD_STILL_STEPS = 20
# A failure that moved the other task object this far touched it.
OTHER_MOVED = 0.02


def end_distance(r: dict) -> float:
    """The object's distance to its goal (horizontal, m) at the last step."""
    return float(np.linalg.norm(r["obj"][-1, :2] - r["goal"][-1, :2]))


def other_moved(r: dict) -> float:
    """How far (horizontal, m) the other task object ended from where it started; NaN where
    the scene has one. A failure that moved it pushed the wrong cube, or into it."""
    return float(np.linalg.norm(r["other"][-1, :2] - r["other"][0, :2]))


def still_steps(r: dict) -> int:
    """How many final steps the policy sent no move."""
    still = np.abs(r["policy"][:, :3]).max(1) == 0
    return len(still) if still.all() else int(np.argmin(still[::-1]))


def summarise(index: int, r: dict) -> str:
    dist = np.linalg.norm(r["obj"][:, :2] - r["goal"][:, :2], axis=1)
    on = dist < SUCCESS_RADIUS
    first = int(np.argmax(on)) if on.any() else None
    gap = np.abs(r["policy"][:, :3] - r["expert"][:, :3]).mean(1)
    ok = bool(r["info"]["is_success"])
    parts = [f"trial {index:3d}: {'success' if ok else 'FAIL   '} end dist {100 * dist[-1]:5.1f} cm"]
    if first is None:
        parts.append(f"never within 5 cm (closest {100 * dist.min():.1f} cm at step {int(dist.argmin())})")
    else:
        left = int(np.argmax(~on[first:])) + first if (~on[first:]).any() else None
        parts.append(f"first on pad at step {first}" + (f", off again at {left}" if left else ""))
        parts.append(f"|policy-expert| before {gap[:first].mean():.3f}, after {gap[first:].mean():.3f}")
        moved = np.abs(r["policy"][first:, :3]).max(1)
        parts.append(f"policy |move| after: median {np.median(moved):.3f}, max {moved.max():.2f}")
    if not ok:
        # A policy that holds still here thinks it is done (the expert would still move).
        parts.append(f"still for its last {still_steps(r)} steps")
        if not np.isnan(other_moved(r)):
            parts.append(f"other cube moved {100 * other_moved(r):.1f} cm")
    return "; ".join(parts)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--onnx", required=True)
    p.add_argument("--scenario", default="goal2cube2-push", choices=sorted(SCENARIO_IDS))
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--seed", type=int, default=7, help="the dataset's seed, as hil_sim eval --seed")
    p.add_argument("--trials", type=int, nargs="+", required=True,
                   help="trial indices of the split; one negative N: the first N trials")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--deadband", type=float, default=None,
                   help="send no move when no axis reaches this many units, as the daemon does "
                        "[default: the model's own geeco.deadband, else 0]")
    p.add_argument("--out", help="save the per-step arrays of every trial here (.npz)")
    a = p.parse_args()
    sess = ort.InferenceSession(a.onnx, providers=["CPUExecutionProvider"])
    res = int(sess.get_inputs()[0].shape[-1])
    meta = sess.get_modelmeta().custom_metadata_map
    if a.deadband is None:
        a.deadband = float(meta.get("geeco.deadband", 0.0))
    # The camera view the model was trained on, as the daemon announces it to hil_sim.
    env = gymnasium.make(SCENARIO_IDS[a.scenario], res=res, max_steps=a.steps,
                         max_episode_steps=a.steps, terminate_on_success=False,
                         view=meta.get("geeco.view", "paper"))
    saved = {}
    wins = 0
    held = []  # end distances of the failures that end held still
    moved_other = 0  # failures that moved the other object (2 cm or more)
    trials = list(range(-a.trials[0])) if a.trials[0] < 0 else a.trials
    for i in trials:
        r = run_trial(sess, env, a.split, a.seed, i, a.steps, a.deadband)
        print(summarise(i, r), flush=True)
        ok = bool(r["info"]["is_success"])
        wins += ok
        if not ok and still_steps(r) >= HELD_STILL_STEPS:
            held.append(end_distance(r))
        moved_other += not ok and other_moved(r) >= OTHER_MOVED
        for k in ("policy", "expert", "ee", "obj", "goal", "other"):
            saved[f"{i}_{k}"] = r[k]
    print(f"{wins} of {len(trials)} succeeded")
    near = sum(d <= 0.10 for d in held)
    print(f"{len(held)} of {len(trials) - wins} failures end held still for {HELD_STILL_STEPS}+ "
          f"steps ({near} of them within 10 cm); {moved_other} moved the other object "
          f"{100 * OTHER_MOVED:.0f} cm or more")
    if a.out:
        np.savez_compressed(a.out, **saved)


if __name__ == "__main__":
    main()
