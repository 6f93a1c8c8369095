"""An output ensemble of GEECO policies of one variant and resolution, as one ONNX file.

    .venv/bin/python models/scripts/ensemble_onnx.py --out runs/ens/push3.onnx \
        models/geeco-f_goal2cube2-push_64.onnx runs/a/ema_last.pt runs/b/ema_last.pt [--deadband 0.03]

Each member sees the same inputs and keeps its own LSTM state; the file's ``h`` and ``c`` are the
members' states side by side ([1, N x 128]), so the daemon, which reads the hidden size from the
``h`` input (docs/contracts.md §2), runs it unchanged. The commands are the members' mean: ``dee``,
``grip_logits`` and the aux outputs averaged. Unlike a weight average (``average_checkpoints.py``)
it costs N networks per tick and N times the file size; what it buys is for the closed-loop
selection to say. Members are exported ONNX files (rebuilt with ``export.load_onnx``) or
checkpoints (``.pt``). The metadata is the first member's, with ``geeco.ensemble`` (N) and
``geeco.ensemble_of`` (the members' file names); ``train --init-from`` cannot start from such a file.
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch
import torch.nn as nn

from geeco_models import export


class EnsembleStep(nn.Module):
    """N contract steps on split LSTM states; commands averaged (see the module doc)."""

    def __init__(self, nets):
        super().__init__()
        self.members = nn.ModuleList(export.StepModule(n.eval()) for n in nets)
        self.hidden = nets[0].cfg.hidden

    def forward(self, *xs):
        *ins, h, c = xs
        hd = self.hidden  # slices, not split: onnx's converter has no Split adapter 18 -> 17
        outs = [m(*ins, h[:, i * hd:(i + 1) * hd], c[:, i * hd:(i + 1) * hd])
                for i, m in enumerate(self.members)]
        mean = [sum(o[j] for o in outs) * (1.0 / len(outs)) for j in range(4)]
        return (*mean, torch.cat([o[4] for o in outs], 1), torch.cat([o[5] for o in outs], 1))


def load_member(path: str):
    """(network, metadata) of one member: an exported ONNX or a checkpoint."""
    if path.endswith(".onnx"):
        return export.load_onnx(path)
    net, ck, _ = export.load_checkpoint(path)
    return net, export.checkpoint_metadata(net, ck)


def build(paths: list[str]):
    if len(paths) < 2:
        raise ValueError("ensemble_onnx: give at least two members")
    loaded = [load_member(p) for p in paths]
    first = loaded[0][0].cfg
    for p, (net, _) in zip(paths, loaded):
        c = net.cfg
        if (c.variant, c.res, c.k, c.hidden) != (first.variant, first.res, first.k, first.hidden):
            raise ValueError(f"ensemble_onnx: {p} is {c.variant} {c.res} px K {c.k} hidden {c.hidden}; "
                             f"{paths[0]} is {first.variant} {first.res} px K {first.k} hidden {first.hidden}")
    meta = dict(loaded[0][1])
    meta.pop("geeco.deadband", None)
    meta["geeco.ensemble"] = str(len(paths))
    meta["geeco.ensemble_of"] = " + ".join(os.path.basename(p) for p in paths)
    return EnsembleStep([n for n, _ in loaded]).eval(), [n for n, _ in loaded], meta


def write(step: EnsembleStep, nets, meta: dict, out: str) -> float:
    """Exports ``step`` to ``out``; returns its max abs difference to PyTorch (onnxruntime)."""
    n = len(nets)
    spec = [(name, (1, s[1] * n) if name in ("h", "c") else s) for name, s in export.input_spec(nets[0])]
    g = torch.Generator().manual_seed(5)
    xs = [torch.rand(s, generator=g) - (0.5 if name in ("h", "c") else 0.0) for name, s in spec]
    export.write_module(step, xs, [nm for nm, _ in spec], meta, out,
                        f"ensemble of {n} GEECO policies, commands averaged (models/scripts/ensemble_onnx.py)")
    got = export.ort_run(out, {nm: x.numpy() for (nm, _), x in zip(spec, xs)})
    with torch.no_grad():
        want = [o.numpy() for o in step(*xs)]
    return max(float(np.abs(a - b).max()) for a, b in zip(got, want))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="the ensemble's .onnx path")
    p.add_argument("--deadband", type=float, default=0.0,
                   help="geeco.deadband to write into the file (command units; 0: none)")
    p.add_argument("members", nargs="+", help="exported .onnx files or checkpoints (.pt)")
    a = p.parse_args(argv)
    try:
        step, nets, meta = build(a.members)
    except (ValueError, FileNotFoundError, KeyError) as e:
        sys.exit(str(e))
    diff = write(step, nets, meta, a.out)
    if diff > 1e-4:
        sys.exit(f"{a.out}: onnxruntime differs from PyTorch by {diff:.3g} > 1e-4")
    if a.deadband:
        export.set_deadband(a.out, a.deadband)
    print(f"wrote {a.out} ({os.path.getsize(a.out) / 1e6:.1f} MB): mean of {len(nets)} members, "
          f"onnxruntime vs PyTorch max abs diff {diff:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
