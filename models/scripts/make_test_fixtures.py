#!/usr/bin/env python3
"""Generate the committed test fixtures for the Rust runtime (reproducible, fixed seeds).

    .venv/bin/python models/scripts/make_test_fixtures.py [--out tests/data]

Writes into tests/data/:

* tiny_<variant>.onnx for geeco-f, geeco-d, geeco-r, e2evmc: randomly initialised (not trained)
  models at res 16, width 1/16, hidden 8, exported exactly like a real policy (contracts §2
  signature, metadata with geeco.dataset = "none", geeco.train_steps = "0").
* tiny_<variant>.parity.json: inputs and the PyTorch outputs for two control steps (random h/c,
  and zero h/c). The Rust runtime must reproduce the outputs within "tolerance" (1e-4).
* tiny64_geeco-f.onnx: the same tiny architecture at 64 px (6 conv layers), for tick-allocation
  tests of the runtime; no parity file (its inputs would make a large JSON; the res-16 files
  cover the same operators).
* tinyu2_geeco-f.onnx (+ .parity.json): the tiny GEECO-F with unshuffle 2 (a
  space-to-depth stem before conv1: conv1 reads 12 channels on an 8 px grid).
* dynimg_parity.json: random uint8 frames (H = 2, 3, 4, 5, 8, 16, plus left-padded and
  constant-buffer cases) and the dynamic image before ("raw") and after ("normalised") the
  min-max normalisation. Rust must match within "tolerance" (1e-5).

JSON layout: every array is {"shape": [...], "data": [flat, C order]}. Image inputs are
rounded to 4 decimals and the PyTorch outputs are computed from exactly those float32 values, so
the decimal text is the input. Frames of the dynimg fixture are stored as uint8 ("frames_u8");
the float frame is u8 / 255 in float32.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from geeco_models import dynimg  # noqa: E402
from geeco_models.export import (OUTPUT_NAMES, export_onnx, input_spec, metadata,  # noqa: E402
                                 ort_step, torch_step)
from geeco_models.nets import VARIANTS, build  # noqa: E402

TINY = dict(res=16, width=1 / 16, hidden=8)


def arr(x, digits=9):
    """float32 array -> JSON; 9 significant digits round-trip float32 exactly."""
    x = np.asarray(x, dtype=np.float32)
    flat = [float(f"{v:.{digits}g}") for v in x.reshape(-1).tolist()]
    return {"shape": list(x.shape), "data": flat}


def arr_dec4(x):
    """Inputs that are float32(a 4-decimal number): written as that short decimal."""
    x = np.asarray(x, dtype=np.float32)
    flat = [round(v, 4) for v in x.reshape(-1).tolist()]
    assert np.array_equal(np.array(flat, dtype=np.float32).reshape(x.shape), x)
    return {"shape": list(x.shape), "data": flat}


def arr_u8(x):
    x = np.asarray(x, dtype=np.uint8)
    return {"shape": list(x.shape), "data": x.reshape(-1).tolist()}


def rounded_inputs(net, seed, zero_state):
    g = torch.Generator().manual_seed(seed)
    xs = []
    for name, shape in input_spec(net):
        if name in ("h", "c"):
            x = torch.zeros(shape) if zero_state else torch.rand(shape, generator=g) - 0.5
        elif name.startswith("joints"):
            x = torch.rand(shape, generator=g) * 4 - 2
        else:
            x = torch.rand(shape, generator=g)
        x = torch.from_numpy(np.round(x.numpy().astype(np.float64), 4).astype(np.float32))
        xs.append(x)
    return xs


def make_model(variant, out_dir, seed, res=TINY["res"], tag="tiny", parity=True, unshuffle=1):
    torch.manual_seed(seed)
    net = build(variant=variant, res=res, width=TINY["width"], hidden=TINY["hidden"],
                unshuffle=unshuffle).eval()
    # larger-than-default head weights so the outputs span a useful range for the parity check
    with torch.no_grad():
        for head in (net.head_dee, net.head_grip, net.head_aux_ee, net.head_aux_obj):
            head.weight.mul_(4.0)
    onnx_name = f"{tag}_{variant}.onnx"
    path = os.path.join(out_dir, onnx_name)
    meta = metadata(variant, res, net.cfg.k, 1.0, "none", 0, "unknown")
    diff = export_onnx(net, path, meta)
    print(f"{onnx_name}: {os.path.getsize(path)} bytes, ort vs torch {diff:.2e}")
    if not parity:
        return
    cases = []
    for name, s, zero in (("random_state", seed + 100, False), ("zero_state", seed + 200, True)):
        xs = rounded_inputs(net, s, zero)
        ref = torch_step(net, xs)
        got = ort_step(path, net, xs)
        d = max(float(np.abs(a - b).max()) for a, b in zip(ref, got))
        assert d <= 1e-5, d
        cases.append({
            "name": name,
            "inputs": {n: arr_dec4(x.numpy()) for (n, _), x in zip(input_spec(net), xs)},
            "outputs": {n: arr(o) for n, o in zip(OUTPUT_NAMES, ref)},
            "onnxruntime_max_abs_diff": d,
        })
    doc = {"onnx": onnx_name, "variant": variant, "res": res, "unshuffle": unshuffle, "k": net.cfg.k,
           "hidden": net.cfg.hidden, "width": net.cfg.width, "tolerance": 1e-4,
           "generated_by": "models/scripts/make_test_fixtures.py", "seed": seed,
           "note": "outputs are PyTorch's; aux_ee/aux_obj in world metres", "cases": cases}
    jp = os.path.join(out_dir, f"{tag}_{variant}.parity.json")
    with open(jp, "w") as f:
        json.dump(doc, f, separators=(",", ":"))
    print(f"{os.path.basename(jp)}: {os.path.getsize(jp)} bytes")


def make_dynimg(out_dir, seed=1234):
    rng = np.random.default_rng(seed)
    cases = []

    def add(name, fr):
        f = fr.astype(np.float32) / np.float32(255.0)
        raw = dynimg.rho_np(f)
        norm = dynimg.normalise_np(raw)
        # cross-check the torch implementation and a float64 reference
        t = dynimg.dynamic_image_torch(torch.from_numpy(f)[None])[0].numpy()
        assert np.abs(t - norm).max() <= 1e-6, name
        r64 = np.tensordot(dynimg.alphas(len(f)), f.astype(np.float64), axes=1)
        assert np.abs(r64 - raw).max() <= 1e-5, name
        cases.append({"name": name, "h": int(fr.shape[0]), "alpha": dynimg.alphas(fr.shape[0]).tolist(),
                      "frames_u8": arr_u8(fr), "raw": arr(raw), "normalised": arr(norm)})

    for h in (2, 3, 4, 5, 8, 16):
        add(f"random_h{h}", rng.integers(0, 256, (h, 3, 5, 5), dtype=np.uint8))
    add("random_h4_8x8", rng.integers(0, 256, (4, 3, 8, 8), dtype=np.uint8))
    fr = rng.integers(0, 256, (2, 3, 5, 5), dtype=np.uint8)
    add("left_padded_step1_k4", fr[[0, 0, 0, 1]])  # buffer at step 1: I0 I0 I0 I1
    fr = rng.integers(0, 256, (3, 3, 5, 5), dtype=np.uint8)
    add("left_padded_step2_k4", fr[[0, 0, 1, 2]])
    still = rng.integers(0, 256, (1, 3, 5, 5), dtype=np.uint8)
    add("constant_k4", still[[0, 0, 0, 0]])  # robot at rest: rho = 0 exactly, normalised 0
    part = np.repeat(rng.integers(0, 256, (1, 3, 5, 5), dtype=np.uint8), 4, axis=0)
    part[2:, :, 1:3, 1:4] = rng.integers(0, 256, (2, 3, 2, 3), dtype=np.uint8)
    add("mostly_static_k4", part)  # unchanged pixels must all take the same value
    small = np.full((2, 3, 5, 5), 100, dtype=np.uint8)
    small[1, 0, 2, 2] = 101  # a one-level change in one pixel: range 1/510
    add("tiny_change_h2", small)
    doc = {"eps": dynimg.EPS, "tolerance": 1e-5,
           "formula": "rho = sum_t alpha_t * I_t, t = 1 oldest; "
                      "alpha_t = 2(H-t+1) - (H+1)(Harm_H - Harm_{t-1}); "
                      "evaluated as sum_{t=1}^{H-1} alpha_t * (I_t - I_H) in float32, t ascending "
                      "(alpha in float64 rounded to float32), so unchanged pixels are exactly 0; "
                      "normalised = (rho - min) / (max - min + eps) over all pixels and channels",
           "frames": "frames_u8 [H,3,h,w] C order, I_t = u8 / 255 as float32",
           "generated_by": "models/scripts/make_test_fixtures.py", "seed": seed, "cases": cases}
    p = os.path.join(out_dir, "dynimg_parity.json")
    with open(p, "w") as f:
        json.dump(doc, f, separators=(",", ":"))
    print(f"dynimg_parity.json: {os.path.getsize(p)} bytes, {len(cases)} cases")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(HERE, "..", "..", "tests", "data"))
    a = ap.parse_args(argv)
    out = os.path.abspath(a.out)
    os.makedirs(out, exist_ok=True)
    torch.set_num_threads(1)
    for i, v in enumerate(VARIANTS):
        make_model(v, out, seed=10 + i)
    make_model("geeco-f", out, seed=20, res=64, tag="tiny64", parity=False)
    make_model("geeco-f", out, seed=30, tag="tinyu2", unshuffle=2)
    make_dynimg(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
