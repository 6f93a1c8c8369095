"""ONNX export: one control step per call, explicit LSTM state (docs/contracts.md §2).

    python -m geeco_models.export --ckpt RUN_DIR[/best.pt] --out policy.onnx

``load_onnx`` is the inverse: it rebuilds the PyTorch network from an exported file (weights,
variant, resolution, width, hidden size), so a shipped model can be the warm start of a new run
(``train --init-from model.onnx``) when its checkpoint is gone. The rebuilt network is run against
the file with onnxruntime and refused unless both agree.

Graph: static shapes, batch 1, opset 17 (torch's dynamo exporter writes opset 18; the optimised
graph holds only Conv (TF-SAME padding folded into its asymmetric ``pads``), Relu, MatMul/Gemm,
Add, Mul, Sub, Sigmoid, Tanh, Slice, Reshape, Unsqueeze, Expand, Concat, and Transpose in a model
with the unshuffle stem (nets.py), which onnx's version converter takes down to 17). The aux
outputs are de-normalised inside the graph, so they are world coordinates in metres
(``geeco.aux_frame = world``). After writing, the file is checked with onnx.checker and run with
onnxruntime against PyTorch on random inputs.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import warnings

import numpy as np
import torch
import torch.nn as nn

from .nets import FILTERS, GeecoNet, NetConfig, build

log = logging.getLogger("geeco_models.export")

OPSET = 17
OUTPUT_NAMES = ("dee", "grip_logits", "aux_ee", "aux_obj", "h_out", "c_out")


def input_spec(net: GeecoNet):
    """[(name, shape)] of the ONNX inputs, in order (contracts §2)."""
    r, k, hd = net.cfg.res, net.cfg.k, net.cfg.hidden
    img = (1, 3, r, r)
    spec = {
        "geeco-f": [("obs", img), ("dyn", img), ("diff", img), ("joints", (1, 7))],
        "geeco-d": [("obs", img), ("diff", img), ("joints", (1, 7))],
        "geeco-r": [("frames", (1, k, 3, r, r)), ("target", img), ("joints_seq", (1, k, 7))],
        "e2evmc": [("frames", (1, k, 3, r, r)), ("joints_seq", (1, k, 7))],
    }[net.cfg.variant]
    return spec + [("h", (1, hd)), ("c", (1, hd))]


def output_spec(net: GeecoNet):
    hd = net.cfg.hidden
    return [("dee", (1, 3)), ("grip_logits", (1, 3)), ("aux_ee", (1, 3)), ("aux_obj", (1, 3)),
            ("h_out", (1, hd)), ("c_out", (1, hd))]


class StepModule(nn.Module):
    """One control step: contract inputs (batch 1) -> contract outputs (aux in world metres)."""

    def __init__(self, net: GeecoNet):
        super().__init__()
        self.net = net
        self.names = [n for n, _ in input_spec(net)][:-2]

    def forward(self, *xs):
        *ins, h, c = xs
        inp = {n: x.unsqueeze(1) for n, x in zip(self.names, ins)}  # add the L = 1 axis
        out, h2, c2 = self.net(inp, h, c)
        b = h.shape[0]
        r = lambda x: x.reshape(b, 3)
        return (r(out["dee"]), r(out["grip_logits"]), self.net.aux_to_world(r(out["aux_ee"])),
                self.net.aux_to_world(r(out["aux_obj"])), h2, c2)


def random_inputs(net: GeecoNet, seed: int = 0, zero_state: bool = False):
    """Contract-shaped random inputs: images in [0, 1], joints in [-2, 2] rad, h/c in [-0.5, 0.5]."""
    g = torch.Generator().manual_seed(seed)
    xs = []
    for name, shape in input_spec(net):
        if name in ("h", "c"):
            x = torch.zeros(shape) if zero_state else torch.rand(shape, generator=g) - 0.5
        elif name.startswith("joints"):
            x = (torch.rand(shape, generator=g) * 4 - 2)
        else:
            x = torch.rand(shape, generator=g)
        xs.append(x.float())
    return xs


def metadata(variant, res, k, lam, dataset, train_steps, commit, ema=0.0, view="paper"):
    """The ONNX metadata_props of an export; ``geeco.ema`` (the decay) only for a moving average
    of the weights (``train --ema``), so that an averaged model is told from the raw one;
    ``geeco.view`` only for another camera view than the paper's (the daemon announces it, and
    hil_sim renders it)."""
    meta = {
        "geeco.variant": variant,
        "geeco.res": str(int(res)),
        "geeco.k": str(int(k)),
        "geeco.lambda": f"{float(lam):g}",
        "geeco.dataset": str(dataset),
        "geeco.train_steps": str(int(train_steps)),
        "geeco.commit": str(commit),
        "geeco.aux_frame": "world",
    }
    if ema:
        meta["geeco.ema"] = f"{float(ema):g}"
    if view != "paper":
        meta["geeco.view"] = str(view)
    return meta


def set_deadband(path: str, units: float) -> None:
    """Writes the daemon's deadband for this model (``geeco.deadband``, command units) into an
    exported file, in place; 0 removes the key. The daemon holds moves below it unless its
    config says otherwise (docs/contracts.md §2). The graph and weights are left as they are."""
    import onnx

    if not 0.0 <= units < 1.0:
        raise ValueError(f"deadband {units}: expected a number in [0, 1) command units")
    model = onnx.load(path)
    keep = [(m.key, m.value) for m in model.metadata_props if m.key != "geeco.deadband"]
    if units:
        keep.append(("geeco.deadband", f"{float(units):g}"))
    del model.metadata_props[:]
    for kk, vv in keep:
        m = model.metadata_props.add()
        m.key, m.value = kk, vv
    onnx.save(model, path)


def export_onnx(net: GeecoNet, path: str, meta: dict, verify: bool = True, tol: float = 1e-5):
    """Export ``net`` to ``path`` with ``meta`` as metadata_props; returns max abs diff."""
    net = net.eval().cpu()
    doc = (f"GEECO policy {meta.get('geeco.variant')} at {meta.get('geeco.res')} px, "
           "one control step per call, explicit LSTM state (docs/contracts.md §2)")
    model = write_module(StepModule(net).eval(), random_inputs(net, seed=1),
                         [n for n, _ in input_spec(net)], meta, path, doc,
                         check=lambda m: _check_signature(m, net))
    if not verify:
        return None
    diff = max_diff_to_file(net, path)
    if diff > tol:
        raise RuntimeError(f"{path}: onnxruntime differs from PyTorch by {diff:.3g} > {tol}")
    return diff


def write_module(step: nn.Module, xs, input_names, meta: dict, path: str, doc: str, check=None):
    """Traces ``step`` on the example inputs ``xs`` and writes it to ``path`` at opset 17 with
    ``meta`` as metadata_props, after onnx.checker and ``check(model)`` (if given) accept it."""
    import onnx
    import onnx.version_converter

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prog = torch.onnx.export(step, tuple(xs), None, input_names=list(input_names),
                                 output_names=list(OUTPUT_NAMES), opset_version=18, dynamo=True,
                                 optimize=True, verbose=False)
    model = onnx.version_converter.convert_version(prog.model_proto, OPSET)
    model.producer_name = "geeco_models"
    model.doc_string = doc
    del model.metadata_props[:]
    for kk, vv in meta.items():
        p = model.metadata_props.add()
        p.key, p.value = kk, str(vv)
    onnx.checker.check_model(model, full_check=True)
    if check is not None:
        check(model)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    onnx.save(model, path)
    return model


def max_diff_to_file(net: GeecoNet, path: str) -> float:
    """Max abs difference between PyTorch and onnxruntime on two random input sets (one with a
    zero LSTM state, as at the start of a task)."""
    diff = 0.0
    for seed, zero in ((2, False), (3, True)):
        xs = random_inputs(net, seed=seed, zero_state=zero)
        diff = max(diff, max(float(np.abs(a - b).max())
                             for a, b in zip(torch_step(net, xs), ort_step(path, net, xs))))
    return diff


def _check_signature(model, net):
    def shp(v):
        return tuple(d.dim_value for d in v.type.tensor_type.shape.dim)

    got_in = [(i.name, shp(i)) for i in model.graph.input]
    got_out = [(o.name, shp(o)) for o in model.graph.output]
    want_in = [(n, tuple(s)) for n, s in input_spec(net)]
    want_out = [(n, tuple(s)) for n, s in output_spec(net)]
    if got_in != want_in or got_out != want_out:
        raise RuntimeError(f"signature mismatch: inputs {got_in} outputs {got_out}, "
                           f"contract {want_in} / {want_out}")


@torch.no_grad()
def torch_step(net: GeecoNet, xs):
    return [o.numpy() for o in StepModule(net.eval())(*xs)]


def ort_step(path: str, net: GeecoNet, xs):
    return ort_run(path, {n: x.numpy() for (n, _), x in zip(input_spec(net), xs)})


def ort_run(path: str, feeds: dict):
    """The contract outputs of the ONNX file at ``path`` on ``feeds``, onnxruntime on one thread."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    return sess.run(list(OUTPUT_NAMES), feeds)


def load_onnx(path: str, tol: float = 1e-4):
    """(network, metadata) rebuilt from an exported ONNX file.

    Initialisers keep their PyTorch names, except the weights of linear layers, which the
    exporter stores transposed under generated names: such a weight is the B input of the MatMul
    whose output is added to ``<layer>.bias``. The result is checked against onnxruntime on random
    inputs (max abs difference <= ``tol``); any mismatch raises ``ValueError`` naming the file.
    """
    import onnx
    from onnx import numpy_helper

    try:
        model = onnx.load(path)
    except Exception as e:  # noqa: BLE001 - onnx raises several types for a bad file
        raise ValueError(f"{path}: not a readable ONNX model ({e})") from e
    meta = {p.key: p.value for p in model.metadata_props}
    missing = [k for k in ("geeco.variant", "geeco.res", "geeco.k") if k not in meta]
    if missing:
        raise ValueError(f"{path}: metadata {missing} missing; expected a geeco_models export")
    if meta.get("geeco.aux_frame") != "world":
        raise ValueError(f"{path}: geeco.aux_frame {meta.get('geeco.aux_frame')!r}, expected 'world'")
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    producer = {o: n for n in model.graph.node for o in n.output}
    weights = {k: v for k, v in inits.items() if k.startswith("net.")}
    for node in model.graph.node:  # Add(MatMul(x, W^T), <layer>.bias) -> <layer>.weight = W
        bias = next((i for i in node.input if i.startswith("net.") and i.endswith(".bias")), None)
        if node.op_type != "Add" or bias is None:
            continue
        mm = next((producer[i] for i in node.input if i in producer), None)
        if mm is not None and mm.op_type == "MatMul" and mm.input[1] in inits:
            weights.setdefault(bias[:-len("bias")] + "weight", inits[mm.input[1]].T)
    try:
        first = weights["net.enc_obs.layers.0.conv.weight"]
        hidden = int(weights["net.cell.hh.weight"].shape[1])
    except KeyError as e:
        raise ValueError(f"{path}: no initialiser {e}; expected a geeco_models export") from e
    unshuffle = math.isqrt(first.shape[1] // 3)  # conv1 reads 3 unshuffle^2 channels
    cfg = NetConfig(variant=meta["geeco.variant"], res=int(meta["geeco.res"]),
                    k=int(meta["geeco.k"]), width=first.shape[0] / FILTERS[0], hidden=hidden,
                    unshuffle=unshuffle,
                    aux_centre=tuple(float(x) for x in weights["net.aux_centre"]),
                    aux_scale=float(weights["net.aux_scale"]))
    net = build(cfg)
    state = {k[len("net."):]: torch.from_numpy(np.array(v, dtype=np.float32)) for k, v in weights.items()}
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise ValueError(f"{path}: weights do not fit {cfg.variant} at {cfg.res} px ({e})") from e
    diff = max_diff_to_file(net.eval(), path)
    if diff > tol:
        raise ValueError(f"{path}: the rebuilt network differs from the file by {diff:.3g} > {tol}")
    return net, meta


def load_checkpoint(path: str):
    if os.path.isdir(path):
        cand = os.path.join(path, "best.pt")
        path = cand if os.path.exists(cand) else os.path.join(path, "last.pt")
    ck = torch.load(path, map_location="cpu", weights_only=False)
    net = build(ck["net"])
    net.load_state_dict(ck["model"])
    return net.eval(), ck, path


def checkpoint_metadata(net: GeecoNet, ck: dict) -> dict:
    """The metadata of a checkpoint's export: its run's settings, the checkout's commit if the
    run did not record one."""
    from .train import git_commit

    cfg = ck.get("config", {})
    commit = cfg.get("commit", "unknown")
    if commit == "unknown":
        commit = git_commit()
    return metadata(net.cfg.variant, net.cfg.res, net.cfg.k, cfg.get("lam", 0.0),
                    cfg.get("dataset", "unknown"), ck.get("step", 0), commit, ck.get("ema", 0.0),
                    cfg.get("view", "paper"))


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m geeco_models.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True, help="checkpoint file, or run folder (best.pt)")
    p.add_argument("--out", required=True, help="output .onnx path")
    p.add_argument("--no-verify", action="store_true")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    net, ck, path = load_checkpoint(a.ckpt)
    meta = checkpoint_metadata(net, ck)
    diff = export_onnx(net, a.out, meta, verify=not a.no_verify)
    size = os.path.getsize(a.out)
    print(f"wrote {a.out} ({size / 1e6:.2f} MB) from {path} (step {ck.get('step')}); "
          + (f"onnxruntime vs PyTorch max abs diff {diff:.2e}" if diff is not None else "not verified"))
    for kk, vv in meta.items():
        print(f"  {kk} = {vv}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
