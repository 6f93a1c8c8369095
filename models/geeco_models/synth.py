"""A synthetic dataset in the exact recorder format (contracts §1), for tests and benchmarks.

Top-down toy scene: a grey background, a blue pad (goal), a red cube (object) and a white square
(the gripper, its size growing with height). The "expert" moves the gripper to the cube and then
to the pad with the scripted expert's proportional law (docs/expert_and_metrics.md), closes on the
cube, opens over the pad. It has the structure of the real data (commands that depend on where
things are in the image), so a few training steps visibly lower the loss.
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np


def _px(p, res):
    # world (x in [1.0, 1.5], y in [0.35, 1.15]) -> pixel (row, col)
    row = (p[0] - 1.0) / 0.5 * (res - 1)
    col = (p[1] - 0.35) / 0.8 * (res - 1)
    return int(np.clip(round(row), 0, res - 1)), int(np.clip(round(col), 0, res - 1))


def _square(img, rc, half, colour):
    r, c = rc
    img[max(0, r - half):r + half + 1, max(0, c - half):c + half + 1] = colour


def make_episode(rng: np.random.Generator, res: int, steps: int, task_obj: int, task_goal: int):
    objs = [np.array([rng.uniform(1.1, 1.4), rng.uniform(0.4, 1.1), 0.3085]) for _ in range(2)]
    goals = [np.array([rng.uniform(1.1, 1.4), rng.uniform(0.4, 1.1), 0.2960]) for _ in range(2)]
    ee = np.array([1.3419, 0.7491, 0.555]) + rng.normal(0, 0.01, 3)
    obj = objs[task_obj]
    goal = goals[task_goal]
    held = False
    rec = {k: [] for k in ("rgb", "joints", "cmd", "grip_class", "ee", "obj", "goal", "finger")}
    bg = np.array([90, 90, 100], dtype=np.uint8)
    for _ in range(steps):
        img = np.empty((res, res, 3), dtype=np.uint8)
        img[:] = bg
        half = max(1, res // 32)
        for i, gp in enumerate(goals):
            _square(img, _px(gp, res), half + 1, (0, 0, 255) if i == 0 else (0, 255, 0))
        for i, op in enumerate(objs):
            _square(img, _px(op, res), half, (255, 0, 0) if i == 0 else (255, 255, 0))
        _square(img, _px(ee, res), max(1, int(half * (ee[2] / 0.4))), (230, 230, 230))
        if not held:
            tgt = obj + np.array([0, 0, 0.0])
            g = 1.0 if np.linalg.norm(tgt - ee) > 0.01 else -1.0
            if g < 0:
                held = True
        else:
            tgt = goal + np.array([0, 0, 0.05])
            g = -1.0 if np.linalg.norm(tgt[:2] - ee[:2]) > 0.01 else 1.0
        cmd = 6.0 * (tgt - ee)
        joints = np.concatenate([ee - np.array([1.3, 0.75, 0.4]), np.sin(ee * 3.0), [0.1 * g]])
        rec["rgb"].append(img)
        rec["joints"].append(joints.astype(np.float32))
        rec["cmd"].append(np.array([*cmd, g], dtype=np.float32))
        rec["grip_class"].append(int(g) + 1)
        rec["ee"].append(ee.astype(np.float32))
        rec["obj"].append(obj.astype(np.float32))
        rec["goal"].append(goal.astype(np.float32))
        rec["finger"].append(np.array([0.02, 0.02] if held else [0.05, 0.05], dtype=np.float32))
        ee = ee + 0.05 * np.clip(cmd, -1, 1)
        if held:
            obj[:] = ee - np.array([0, 0, 0.0])
    out = {}
    for k, v in rec.items():
        a = np.stack(v) if k != "grip_class" else np.array(v, dtype=np.int64)
        out[k] = np.ascontiguousarray(a)
    return out


def write_dataset(root: str, n_episodes: int = 8, res: int = 16, steps: int = 20, seed: int = 0,
                  scenario: str = "synthetic-pick") -> dict:
    """Write ``n_episodes`` episodes + meta.json; returns the meta dict."""
    from safetensors.numpy import save as st_save

    rng = np.random.default_rng(seed)
    os.makedirs(os.path.join(root, "episodes"), exist_ok=True)
    splits_cycle = ("train", "train", "val", "test")
    tasks = [(o, g) for o in range(2) for g in range(2)]
    seen = {t: 0 for t in tasks}
    entries = []
    for i in range(n_episodes):
        task = tasks[i % 4]
        split = splits_cycle[seen[task] % 4]
        seen[task] += 1
        ep = make_episode(rng, res, steps, *task)
        raw = st_save(ep)
        rel = f"episodes/ep_{i:06d}.safetensors"
        with open(os.path.join(root, rel), "wb") as f:
            f.write(raw)
        entries.append({"index": i, "file": rel, "seed": int(seed * 1000 + i), "layout": i // 4,
                        "task": {"object": task[0], "goal": task[1]}, "split": split,
                        "bytes": len(raw), "sha256": hashlib.sha256(raw).hexdigest(),
                        "success": True})
    meta = {"format": "geeco-demos", "version": 1, "scenario": scenario, "res": res,
            "steps": steps, "seed": seed, "episodes": entries}
    with open(os.path.join(root, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    return meta


def rewrite_episode(root: str, meta: dict, k: int, change, header: dict | None = None) -> None:
    """Rewrites episode k's tensors through ``change`` (edits the dict in place) and stores its
    new size and hash in ``meta.json``: a dataset that differs from a recorded one only where a
    test says."""
    from safetensors.numpy import load, save

    entry = meta["episodes"][k]
    path = os.path.join(root, entry["file"])
    with open(path, "rb") as f:
        tensors = load(f.read())
    change(tensors)
    raw = save(tensors, metadata=header)
    with open(path, "wb") as f:
        f.write(raw)
    entry["bytes"], entry["sha256"] = len(raw), hashlib.sha256(raw).hexdigest()
    with open(os.path.join(root, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
