"""models/scripts/ensemble_onnx.py: one ONNX file whose commands are its members' mean."""
import importlib.util
import os

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from geeco_models import export
from geeco_models.nets import build

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "scripts", "ensemble_onnx.py")
spec = importlib.util.spec_from_file_location("ensemble_onnx", SCRIPT)
ensemble_onnx = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ensemble_onnx)

TINY = dict(variant="geeco-f", res=16, width=1 / 16, hidden=8)


def save(path, net):
    torch.save({"model": net.state_dict(), "net": net.cfg.to_dict(), "config": {"lam": 1.0},
                "step": 5}, path)
    return str(path)


def test_the_file_averages_the_members_commands_and_carries_each_members_state(tmp_path):
    torch.manual_seed(0)
    a, b = build(**TINY).eval(), build(**TINY).eval()
    paths = [save(tmp_path / "a.pt", a), save(tmp_path / "b.pt", b)]
    out = str(tmp_path / "ens.onnx")
    assert ensemble_onnx.main(["--out", out, "--deadband", "0.03", *paths]) == 0

    model = onnx.load(out)
    meta = {p.key: p.value for p in model.metadata_props}
    assert meta["geeco.ensemble"] == "2" and meta["geeco.deadband"] == "0.03"
    assert meta["geeco.variant"] == "geeco-f" and meta["geeco.ensemble_of"] == "a.pt + b.pt"
    h_in = next(i for i in model.graph.input if i.name == "h")
    assert [d.dim_value for d in h_in.type.tensor_type.shape.dim] == [1, 16]

    xs = export.random_inputs(a, seed=3)  # one member's contract inputs; states stacked below
    ha, hb, ca, cb = (torch.rand(1, 8) - 0.5 for _ in range(4))
    ins = {n: x.numpy() for (n, _), x in zip(export.input_spec(a), xs)}
    ins["h"], ins["c"] = torch.cat([ha, hb], 1).numpy(), torch.cat([ca, cb], 1).numpy()
    got = ort.InferenceSession(out, providers=["CPUExecutionProvider"]).run(list(export.OUTPUT_NAMES), ins)
    oa = export.torch_step(a, [*xs[:-2], ha, ca])
    ob = export.torch_step(b, [*xs[:-2], hb, cb])
    for j in range(4):  # dee, grip_logits, aux_ee, aux_obj: the mean
        np.testing.assert_allclose(got[j], (oa[j] + ob[j]) / 2, atol=1e-5)
    for j in (4, 5):  # h_out, c_out: each member's own, side by side
        np.testing.assert_allclose(got[j], np.concatenate([oa[j], ob[j]], 1), atol=1e-5)


def test_members_of_different_networks_are_refused_naming_both(tmp_path):
    pa = save(tmp_path / "a.pt", build(**TINY))
    pb = save(tmp_path / "b.pt", build(**{**TINY, "hidden": 16}))
    with pytest.raises(ValueError, match="b.pt is geeco-f 16 px K 4 hidden 16; .*a.pt is .*hidden 8"):
        ensemble_onnx.build([pa, pb])
    with pytest.raises(ValueError, match="at least two"):
        ensemble_onnx.build([pa])
