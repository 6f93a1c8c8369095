#!/usr/bin/env python3
"""Measure loader and training throughput on this machine.

    .venv/bin/python models/scripts/bench.py --res 64 --variant geeco-f --steps 30 [--data DIR]

Without --data a synthetic dataset in the recorder format (40 episodes x 100 steps) is written to
a temporary folder. Reports: episode read + verify time, dynamic-image precompute time, loader
windows/s (precomputed and on-the-fly dynamic images), and the training step time at --batch
(forward + backward + Adam, the real train.py loop; median over the steps after the first 5).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

import torch  # noqa: E402

from geeco_models import data as D  # noqa: E402
from geeco_models import synth, train  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--data")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--variant", default="geeco-f")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seq-len", type=int, default=1)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    tmp = None
    root = a.data
    if root is None:  # tmp (dataset + run) is removed at the end
        tmp = tempfile.mkdtemp(prefix="geeco_bench_")
        root = os.path.join(tmp, "data")
        t0 = time.perf_counter()
        synth.write_dataset(root, a.episodes, a.res, 100, seed=0)
        meta = json.load(open(os.path.join(root, "meta.json")))
        for e in meta["episodes"]:
            e["split"] = "train" if e["index"] % 8 else "val"
        json.dump(meta, open(os.path.join(root, "meta.json"), "w"))
        print(f"synthetic dataset: {a.episodes} episodes at {a.res} px in {time.perf_counter() - t0:.1f}s")
    res = {}
    for pre in (True, False):
        ds = D.DemoDataset(root, "train", a.variant, precompute=pre)
        wps = D.measure_loader(ds, a.batch, a.seq_len, n_batches=100)
        key = "precomputed" if pre else "on_the_fly"
        res[key] = {"episodes": ds.n_episodes, "windows": len(ds), "read_verify_s": ds.read_s,
                    "precompute_s": ds.precompute_s, "loader_windows_per_s": wps}
        print(f"loader ({key}): {ds.n_episodes} episodes / {len(ds)} windows, read+verify "
              f"{ds.read_s:.2f}s ({ds.read_s / ds.n_episodes * 1e3:.1f} ms/episode), dynimg "
              f"precompute {ds.precompute_s:.2f}s ({ds.precompute_s / ds.n_episodes * 1e3:.1f} ms/episode), "
              f"batches {wps:.0f} windows/s")
    if tmp is None:
        tmp = tempfile.mkdtemp(prefix="geeco_bench_")
    out = os.path.join(tmp, "run")
    t0 = time.perf_counter()
    train.main(["--data", root, "--variant", a.variant, "--res", str(a.res), "--steps", str(a.steps),
                "--out", out, "--batch", str(a.batch), "--seq-len", str(a.seq_len), "--val-every",
                str(10 ** 9), "--ckpt-every", str(10 ** 9), "--threads", str(a.threads), "--no-progress"])
    s = json.load(open(os.path.join(out, "summary.json")))
    res["train"] = {"s_per_step": s["s_per_step_median"], "windows_per_s": s["windows_per_s"],
                    "steps_per_hour": 3600 / s["s_per_step_median"], "wall_s": time.perf_counter() - t0}
    print(f"train {a.variant} {a.res}px batch {a.batch}x{a.seq_len}: {s['s_per_step_median']:.3f} s/step, "
          f"{s['windows_per_s']:.0f} windows/s, {3600 / s['s_per_step_median']:.0f} steps/hour "
          f"({a.threads} threads)")
    print(json.dumps(res))
    if tmp is not None:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
