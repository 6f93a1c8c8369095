"""Label audit: how the labels of recorded datasets read in the states that matter.

    .venv/bin/python models/scripts/label_audit.py data/dagger-d-pick-descend-iter1 \\
        data/goal2cube2-pick-64-dart3k --episodes 400

On-policy data (``hil_sim collect``) is labelled by the relabelling expert in states the
expert never drove into; a wrong label there teaches the fine-tune the wrong thing, and a
success test of the relabeller cannot see it (a detour also succeeds). This prints, per
dataset, the label statistics docs/experiments.md quotes, beside the executed commands:

- pick-and-place: the gripper label while carrying, over the pad and near the cube on the
  table; and at the steps where the executed command closed near the cube, how often the cube
  was lifted within 15 steps and how often the label also said close.
- pushing: at pushing height within 15 cm of the cube, how often the label says "rise"
  (dz > 0.2) and the executed command did; in episodes that succeeded, the cosine between the
  label's and the executed horizontal move (median, and the share pointing away).

The skill is read from each dataset's meta.json.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from geeco_models.data import CorruptEpisode, load_meta, read_episode  # noqa: E402

TABLE_Z = 0.2835  # table top (docs/scene.md)
CUBE_HALF = 0.025
GOAL_DIST = 0.05  # the success radius (docs/expert_and_metrics.md, Metrics)


def grip_shares(g: np.ndarray) -> str:
    if len(g) == 0:
        return "-"
    return " / ".join(f"{100 * np.mean(g == v):.1f}" for v in (-1, 0, 1))


def pick(eps: list[dict]) -> list[tuple[str, str]]:
    carry, pad, near, close_lift, close_label = [], [], [], [], []
    for d in eps:
        ee, obj, goal, lab = d["ee"], d["obj"], d["goal"], d["cmd"]
        ex = d.get("executed", lab)
        lifted = obj[:, 2] > TABLE_Z + CUBE_HALF + 0.02
        over_pad = np.hypot(*(obj[:, :2] - goal[:, :2]).T) < GOAL_DIST
        off = obj - ee
        on_table_near = (obj[:, 2] < TABLE_Z + CUBE_HALF + 0.005) & (np.linalg.norm(off, axis=1) < 0.03)
        carry.append(lab[lifted & ~over_pad, 3])
        pad.append(lab[lifted & over_pad, 3])
        near.append(lab[on_table_near, 3])
        closing = on_table_near & (ex[:, 3] < 0)
        for t in np.flatnonzero(closing):
            close_lift.append(lifted[t:t + 15].any())
            close_label.append(lab[t, 3] < 0)
    cat = np.concatenate
    rows = [("gripper label carrying (close / no-op / open %)", grip_shares(cat(carry))),
            ("gripper label over the pad, lifted", grip_shares(cat(pad))),
            ("gripper label within 3 cm of the cube on the table", grip_shares(cat(near)))]
    if close_lift:
        rows.append(("executed closes near the cube: lifted within 15 steps / label also close",
                     f"{100 * np.mean(close_lift):.1f} % / {100 * np.mean(close_label):.1f} % "
                     f"of {len(close_lift)}"))
    return rows


def push(eps: list[dict]) -> list[tuple[str, str]]:
    rise_l, rise_e, cos = [], [], []
    for d in eps:
        ee, obj, goal, lab = d["ee"], d["obj"], d["goal"], d["cmd"]
        ex = d.get("executed", lab)
        ok = np.hypot(*(obj[-1, :2] - goal[-1, :2])) < GOAL_DIST
        low = (ee[:, 2] < obj[:, 2] + 0.015) & (np.hypot(*(obj[:, :2] - ee[:, :2]).T) < 0.15)
        rise_l.append(lab[low, 2] > 0.2)
        rise_e.append(ex[low, 2] > 0.2)
        if ok:
            ln, en = np.linalg.norm(lab[:, :2], axis=1), np.linalg.norm(ex[:, :2], axis=1)
            moving = low & (ln > 0.1) & (en > 0.1)
            cos.append((lab[moving, :2] * ex[moving, :2]).sum(1) / (ln[moving] * en[moving]))
    cat = np.concatenate
    c = cat(cos) if cos else np.zeros(0)
    return [("at pushing height near the cube: label rises / executed rises",
             f"{100 * cat(rise_l).mean():.1f} % / {100 * cat(rise_e).mean():.1f} %"),
            ("successful episodes, label against executed move: median cosine / share < 0",
             f"{np.median(c):.2f} / {100 * np.mean(c < 0):.1f} %" if len(c) else "-")]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data", nargs="+", help="dataset folders (hil_sim record or collect)")
    p.add_argument("--episodes", type=int, default=400, help="the first N episodes of each")
    a = p.parse_args(argv)
    for path in a.data:
        try:  # the training loader's verifying reader: sizes, SHA-256, shapes, finite values
            meta = load_meta(path)
            entries = sorted(meta.get("episodes", []), key=lambda e: e["index"])[:a.episodes]
            eps = [read_episode(path, e, int(meta["res"]), meta["steps"], meta["scenario"])
                   for e in entries]
        except (OSError, ValueError, KeyError, CorruptEpisode) as e:
            raise SystemExit(f"label_audit: {path}: {e}")
        if not eps:
            raise SystemExit(f"label_audit: {path}/meta.json lists no episodes")
        kind = "on-policy" if meta.get("on_policy") else "expert"
        print(f"\n{path} ({meta['scenario']}, {kind}, {len(eps)} episodes)")
        rows = push(eps) if "push" in meta["scenario"] else pick(eps)
        for name, value in rows:
            print(f"  {name}: {value}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
