#!/usr/bin/env python3
"""Build random-weight GEECO models of the exact paper architecture for benchmarking.

    .venv/bin/python models/scripts/make_bench_models.py [--out target/bench_models] \
        [--variants geeco-f,geeco-d,geeco-r] [--res 64,128,256] [--force]

For each (variant, resolution) it writes ``<out>/<variant>_<res>.onnx`` (full width, hidden 128,
K = 4, exported by ``geeco_models.export.export_onnx`` exactly like a trained policy, so the
benchmark times the graph a real policy has) and ``<out>/<variant>_<res>.json``, a sidecar with
the analytic cost of one control step:

    {"variant", "res", "hidden", "k", "params", "macs", "macs_by_part": {...},
     "conv_layers": [[in, cin, cout, stride, out], ...], "seed", "onnx"}

MACs count the multiply-accumulates of every Conv (out_h * out_w * cout * cin * 9), the LSTM
input projection (state * 4 hidden, once per LSTM step), its recurrent matmul (hidden * 4 hidden
per step), the FC layer and the four heads. Element-wise work (ReLU, gates, the [0,1] -> [-1,1]
rescale) is not counted: it is < 0.1 % at every resolution. GEECO-R runs psi_OBS on the K frames
and on the target (K + 1 encoder passes) and steps the LSTM K times.

Models are cached: an existing ONNX whose sidecar matches the requested configuration is kept
unless --force. Weights are random (torch seed fixed per model). PyTorch's default conv init
shrinks the signal by about 6x per ReLU layer, so after eight layers a random encoder's output
would hardly depend on the image and an accuracy check on it would prove nothing; the convs are
therefore re-initialised He-normal (std sqrt(2 / fan_in), bias N(0, 0.01)), which keeps the
activation scale through the encoder like a trained network does, and the heads are scaled up
like the test fixtures so that the commands span a useful range. Timing does not depend on it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
REPO = os.path.dirname(os.path.dirname(HERE))

import torch  # noqa: E402

from geeco_models.export import export_onnx, metadata  # noqa: E402
from geeco_models.nets import N_JOINTS, build, count_params, encoder_plan  # noqa: E402

HIDDEN = 128
K = 4
# One encoder pass per image input of one control step.
ENCODER_PASSES = {"geeco-f": 3, "geeco-d": 2, "geeco-r": K + 1, "e2evmc": K}
LSTM_STEPS = {"geeco-f": 1, "geeco-d": 1, "geeco-r": K, "e2evmc": K}
# Recorded in the sidecar: a cached model made with another init is rebuilt.
INIT = "conv he-normal, heads x4"


def encoder_macs(res: int):
    """(MACs of one encoder pass, conv layer table) for the full-width encoder at ``res``."""
    macs, layers, cin = 0, [], 3
    for (size, f, s, _b, _a, out) in encoder_plan(res, 1.0):
        macs += out * out * f * cin * 9
        layers.append([size, cin, f, s, out])
        cin = f
    return macs, layers, cin


def step_macs(variant: str, res: int, hidden: int = HIDDEN):
    enc, layers, ce = encoder_macs(res)
    n_img = {"geeco-f": 3, "geeco-d": 2, "geeco-r": 2, "e2evmc": 1}[variant]
    state = (n_img * ce + N_JOINTS) * 4
    steps = LSTM_STEPS[variant]
    parts = {
        "conv": ENCODER_PASSES[variant] * enc,
        "lstm_input": steps * state * 4 * hidden,
        "lstm_recurrent": steps * hidden * 4 * hidden,
        "fc_heads": hidden * hidden + 4 * 3 * hidden,
    }
    return sum(parts.values()), parts, layers


def seed_of(variant: str, res: int) -> int:
    return 1000 + 10 * ("geeco-f", "geeco-d", "geeco-r", "e2evmc").index(variant) + res // 64


def make(variant: str, res: int, out: str, force: bool) -> dict:
    base = os.path.join(out, f"{variant}_{res}")
    onnx_path, side_path = base + ".onnx", base + ".json"
    macs, parts, layers = step_macs(variant, res)
    want = {"variant": variant, "res": res, "hidden": HIDDEN, "k": K, "seed": seed_of(variant, res),
            "init": INIT}
    if not force and os.path.exists(onnx_path) and os.path.exists(side_path):
        with open(side_path) as f:
            old = json.load(f)
        if all(old.get(k) == v for k, v in want.items()):
            return old
    torch.manual_seed(want["seed"])
    net = build(variant=variant, res=res, width=1.0, hidden=HIDDEN, k=K).eval()
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.Conv2d):
                torch.nn.init.kaiming_normal_(m.weight, mode="fan_in", nonlinearity="relu")
                torch.nn.init.normal_(m.bias, 0.0, 0.01)
        for head in (net.head_dee, net.head_grip, net.head_aux_ee, net.head_aux_obj):
            head.weight.mul_(4.0)
    meta = metadata(variant, res, K, 1.0, "random-bench", 0, "bench")
    t0 = time.perf_counter()
    # The exporter's own onnxruntime-vs-PyTorch check, with a tolerance for full-width float32
    # accumulation over up to 2304-long dot products.
    diff = export_onnx(net, onnx_path, meta, verify=True, tol=1e-3)
    doc = dict(want, params=count_params(net), macs=macs, macs_by_part=parts, conv_layers=layers,
               onnx=os.path.basename(onnx_path), export_s=round(time.perf_counter() - t0, 2),
               ort_vs_torch_max_abs=diff)
    with open(side_path, "w") as f:
        json.dump(doc, f, indent=1)
    return doc


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(REPO, "target", "bench_models"))
    ap.add_argument("--variants", default="geeco-f,geeco-d,geeco-r")
    ap.add_argument("--res", default="64,128,256")
    ap.add_argument("--force", action="store_true", help="rebuild even when the cache matches")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    os.makedirs(a.out, exist_ok=True)
    for v in a.variants.split(","):
        for r in (int(x) for x in a.res.split(",")):
            d = make(v, r, a.out, a.force)
            print(f"{v} {r} px: {d['params'] / 1e6:.2f} M params, {d['macs'] / 1e9:.3f} GMAC/step "
                  f"-> {os.path.join(a.out, d['onnx'])}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
