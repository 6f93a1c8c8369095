"""Open-loop fit of an exported policy on recorded demonstrations (a diagnostic, not the metric).

    .venv/bin/python models/scripts/open_loop.py --onnx models/X.onnx --data data/D [data/E ...] \
        --split test [--episodes 20]

Runs the ONNX in onnxruntime over whole episodes of a split, the LSTM state carried from zero as
at run time, on the *recorded* frames (so the policy never sees the consequences of its own
commands), and prints the mean squared error of dee against the expert's (clipped) command, over
all axes (as the training loss's dee term and ``train``'s validation action loss, which the
gripper's near-zero cross-entropy hardly changes) and per axis, the fraction of its variance explained (R^2), the cosine between predicted and
expert moves where the expert moves (|dee| > 0.2), the gripper class accuracy, and the aux
position errors in cm. A model that fits here and fails in closed loop drifts; one that does not
fit here is undertrained.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import onnxruntime as ort

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from geeco_models import data as D  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--onnx", required=True)
    p.add_argument("--data", required=True, nargs="+", help="one or more recordings, as train --data")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--episodes", type=int, default=20)
    a = p.parse_args()
    sess = ort.InferenceSession(a.onnx, providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    variant = meta.get("geeco.variant")
    if variant is None:
        sys.exit(f"{a.onnx}: no geeco.variant metadata; not a GEECO policy export")
    ds = D.DemoDataset(a.data, split=a.split, variant=variant, max_episodes=a.episodes)
    names = [i.name for i in sess.get_inputs()]
    hidden = sess.get_inputs()[names.index("h")].shape[1]
    pred, grip_ok, cos, e_ee, e_obj = [], [], [], [], []
    for ep in range(ds.n_episodes):
        h = np.zeros((1, hidden), np.float32)
        c = h.copy()
        for t in range(ds.lens[ep]):
            w = ds.window(ep, t)
            feed = {n: np.asarray(w[n], np.float32)[None] for n in names if n not in ("h", "c")}
            dee, grip, aux_ee, aux_obj, h, c = sess.run(None, {**feed, "h": h, "c": c})
            g = ds.gidx(ep, t)
            pred.append(dee[0])
            grip_ok.append(grip[0].argmax() == ds.grip[g])
            e_ee.append(np.linalg.norm(aux_ee[0] - ds.ee[g]))
            e_obj.append(np.linalg.norm(aux_obj[0] - ds.obj[g]))
            y = ds.dee[g]
            if np.linalg.norm(y) > 0.2:
                cos.append(float(dee[0] @ y / (np.linalg.norm(dee[0]) * np.linalg.norm(y) + 1e-9)))
    pred = np.array(pred)
    label = ds.dee[: len(pred)]
    mse = ((pred - label) ** 2).mean(0)
    r2 = 1.0 - mse / label.var(0)
    print(f"{a.onnx} on {' + '.join(a.data)} ({a.split}, {ds.n_episodes} episodes, {len(pred)} windows)")
    print("dee MSE  %.5f  (x %.4f  y %.4f  z %.4f)" % (mse.mean(), *mse))
    print("dee R^2  x %.3f  y %.3f  z %.3f" % tuple(r2))
    print(f"cos(pred, expert) where the expert moves: mean {np.mean(cos):.3f}, "
          f"> 0.7 on {100 * np.mean(np.array(cos) > 0.7):.1f} %")
    print(f"gripper class accuracy {100 * np.mean(grip_ok):.1f} %; aux error ee "
          f"{100 * np.mean(e_ee):.1f} cm, object {100 * np.mean(e_obj):.1f} cm")


if __name__ == "__main__":
    main()
