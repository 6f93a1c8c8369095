"""Weight averaging ("model soup", Wortsman et al. 2022; SWA, Izmailov et al. 2018): the mean of
the weights of several checkpoints of one lineage, written as a new checkpoint.

    .venv/bin/python models/scripts/average_checkpoints.py --out runs/soup/last.pt A.pt B.pt [C.pt ...]

Checkpoints fine-tuned from the same weights tend to lie in one basin of the loss, where their
mean often generalises better than each of them, at no cost at inference (same network, same
size). Whether it helps here is for the closed-loop selection to say: pass the output to
``select_checkpoint.py --candidates`` beside its parents. All inputs must have the same network
configuration. The output keeps the first input's configuration, no optimiser state (it is not
for ``--resume``), ``step`` = the largest input step, and names its parents in ``averaged_from``.
"""

from __future__ import annotations

import argparse
import os
import sys

import torch


def average(paths: list[str]) -> dict:
    """The averaged checkpoint of `paths` (at least two, same ``net`` configuration)."""
    if len(paths) < 2:
        raise ValueError("average_checkpoints: give at least two checkpoints")
    cks = [torch.load(p, map_location="cpu", weights_only=False) for p in paths]
    for p, ck in zip(paths[1:], cks[1:]):
        if ck["net"] != cks[0]["net"]:
            raise ValueError(f"average_checkpoints: {p} has network {ck['net']}, "
                             f"{paths[0]} has {cks[0]['net']}: only the same network averages")
    model = {k: sum(ck["model"][k].double() for ck in cks).div(len(cks)).to(v.dtype)
             for k, v in cks[0]["model"].items()}
    return {"model": model, "net": cks[0]["net"], "config": cks[0].get("config", {}),
            "step": max(int(ck.get("step", 0)) for ck in cks),
            "averaged_from": [{"path": os.path.abspath(p), "step": ck.get("step")}
                              for p, ck in zip(paths, cks)]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="the averaged checkpoint (.pt)")
    p.add_argument("checkpoints", nargs="+", help="checkpoints to average (.pt)")
    a = p.parse_args()
    try:
        ck = average(a.checkpoints)
    except (ValueError, KeyError, FileNotFoundError) as e:
        sys.exit(str(e))
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    torch.save(ck, a.out)
    print(f"wrote {a.out}: mean of {len(a.checkpoints)} checkpoints, step {ck['step']}")


if __name__ == "__main__":
    main()
