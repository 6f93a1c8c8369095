import json
import os

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from geeco_models import train
from geeco_models.export import (OUTPUT_NAMES, export_onnx, input_spec, load_onnx, main as export_main,
                                 metadata, ort_step, random_inputs, set_deadband, torch_step)
from geeco_models.nets import VARIANTS, build
from conftest import REPO_TESTS_DATA

KEYS = ("geeco.variant", "geeco.res", "geeco.k", "geeco.lambda", "geeco.dataset",
        "geeco.train_steps", "geeco.commit", "geeco.aux_frame")

CONTRACT_INPUTS = {
    "geeco-f": ["obs", "dyn", "diff", "joints", "h", "c"],
    "geeco-d": ["obs", "diff", "joints", "h", "c"],
    "geeco-r": ["frames", "target", "joints_seq", "h", "c"],
    "e2evmc": ["frames", "joints_seq", "h", "c"],
}


@pytest.mark.parametrize("variant", VARIANTS)
def test_export_matches_torch(variant, tmp_path):
    torch.manual_seed(0)
    net = build(variant=variant, res=16, width=1 / 8, hidden=16)
    p = str(tmp_path / f"{variant}.onnx")
    diff = export_onnx(net, p, metadata(variant, 16, 4, 0, "ds", 7, "abc123"))
    assert diff <= 1e-5
    m = onnx.load(p)
    assert [o.version for o in m.opset_import if o.domain in ("", "ai.onnx")] == [17]
    assert [i.name for i in m.graph.input] == CONTRACT_INPUTS[variant]
    assert [o.name for o in m.graph.output] == list(OUTPUT_NAMES)
    dims = lambda v: [d.dim_value for d in v.type.tensor_type.shape.dim]
    shapes = {i.name: dims(i) for i in list(m.graph.input) + list(m.graph.output)}
    assert shapes["h"] == [1, 16] and shapes["c_out"] == [1, 16] and shapes["dee"] == [1, 3]
    if "frames" in shapes:
        assert shapes["frames"] == [1, 4, 3, 16, 16] and shapes["joints_seq"] == [1, 4, 7]
    else:
        assert shapes["obs"] == [1, 3, 16, 16] and shapes["joints"] == [1, 7]
    md = {p_.key: p_.value for p_ in m.metadata_props}
    assert md == {"geeco.variant": variant, "geeco.res": "16", "geeco.k": "4", "geeco.lambda": "0",
                  "geeco.dataset": "ds", "geeco.train_steps": "7", "geeco.commit": "abc123",
                  "geeco.aux_frame": "world"}
    # three chained control steps: state carried through h_out / c_out
    xs = random_inputs(net, seed=5, zero_state=True)
    for i in range(3):
        if i:
            xs[-2], xs[-1] = torch.from_numpy(ref[4]), torch.from_numpy(ref[5])
        ref = torch_step(net, xs)
        got = ort_step(p, net, xs)
        assert max(float(np.abs(a - b).max()) for a, b in zip(ref, got)) <= 1e-5
    # aux outputs are world coordinates: the graph adds the table centre
    net.eval()
    with torch.no_grad():
        out, _, _ = net({n: x.unsqueeze(1) for (n, _), x in zip(input_spec(net)[:-2], xs[:-2])},
                        xs[-2], xs[-1])
    assert np.allclose(ref[2], (out["aux_ee"][:, 0] * 0.25 + torch.tensor([1.40, 0.75, 0.2835])).numpy(),
                       atol=1e-6)


def test_export_cli_from_training_run(dataset_dir, tmp_path):
    run = tmp_path / "run"
    train.main(["--data", dataset_dir, "--variant", "geeco-d", "--res", "16", "--lambda", "0",
                "--steps", "3", "--out", str(run), "--width", "0.125", "--hidden", "16",
                "--batch", "4", "--no-progress", "--val-every", "3"])
    out = tmp_path / "m.onnx"
    assert export_main(["--ckpt", str(run), "--out", str(out)]) == 0
    md = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert set(KEYS) <= set(md)
    assert md["geeco.variant"] == "geeco-d" and md["geeco.train_steps"] == "3"
    assert md["geeco.lambda"] == "0" and md["geeco.dataset"].startswith(os.path.basename(dataset_dir))
    assert "geeco.view" not in md  # the paper's camera: the daemon's default


def test_a_workspace_view_run_exports_its_view(dataset_dir, tmp_path):
    import shutil
    data = tmp_path / "workspace"
    shutil.copytree(dataset_dir, data)
    with open(data / "meta.json") as f:
        meta = json.load(f)
    meta["view"] = "workspace"
    with open(data / "meta.json", "w") as f:
        json.dump(meta, f)
    run = tmp_path / "run"
    train.main(["--data", str(data), "--variant", "geeco-f", "--res", "16", "--steps", "1",
                "--out", str(run), "--width", "0.125", "--hidden", "16", "--batch", "2",
                "--no-progress", "--val-every", "1"])
    out = tmp_path / "m.onnx"
    assert export_main(["--ckpt", str(run), "--out", str(out)]) == 0
    md = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert md["geeco.view"] == "workspace"


def load_arr(a):
    return np.array(a["data"], dtype=np.float32).reshape(a["shape"])


@pytest.mark.parametrize("variant", VARIANTS)
def test_committed_tiny_models(variant):
    pj = os.path.join(REPO_TESTS_DATA, f"tiny_{variant}.parity.json")
    if not os.path.exists(pj):
        pytest.skip("fixtures not generated (scripts/make_test_fixtures.py)")
    doc = json.load(open(pj))
    path = os.path.join(REPO_TESTS_DATA, doc["onnx"])
    assert os.path.getsize(path) < 100_000
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    md = sess.get_modelmeta().custom_metadata_map
    assert md["geeco.variant"] == variant and md["geeco.aux_frame"] == "world"
    assert [i.name for i in sess.get_inputs()] == CONTRACT_INPUTS[variant]
    for case in doc["cases"]:
        feeds = {k: load_arr(v) for k, v in case["inputs"].items()}
        got = sess.run(list(OUTPUT_NAMES), feeds)
        for name, g in zip(OUTPUT_NAMES, got):
            assert np.abs(g - load_arr(case["outputs"][name])).max() <= 1e-5, (variant, name)


@pytest.mark.parametrize("variant", VARIANTS)
def test_load_onnx_rebuilds_the_exported_network(variant, tmp_path):
    torch.manual_seed(1)
    net = build(variant=variant, res=16, width=1 / 8, hidden=16)
    p = str(tmp_path / f"{variant}.onnx")
    export_onnx(net, p, metadata(variant, 16, 4, 1, "ds", 9, "abc123"))
    back, meta = load_onnx(p)
    assert back.cfg.variant == variant and back.cfg.res == 16 and back.cfg.hidden == 16
    assert back.cfg.width == net.cfg.width and meta["geeco.train_steps"] == "9"
    ref, got = net.state_dict(), back.state_dict()
    assert ref.keys() == got.keys()
    for k in ref:
        assert torch.equal(ref[k], got[k]), k


def test_load_onnx_refuses_what_is_not_a_geeco_export(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(ValueError, match="junk.onnx: not a readable ONNX model"):
        load_onnx(str(junk))
    net = build(variant="geeco-d", res=16, width=1 / 8, hidden=16)
    p = str(tmp_path / "nometa.onnx")
    export_onnx(net, p, {"geeco.aux_frame": "world"})
    with pytest.raises(ValueError, match="nometa.onnx: metadata .*geeco.variant"):
        load_onnx(p)


def test_set_deadband_writes_replaces_and_removes_the_key_and_leaves_the_graph(tmp_path):
    net = build(variant="geeco-f", res=16, width=1 / 8, hidden=16)
    p = str(tmp_path / "m.onnx")
    export_onnx(net, p, metadata("geeco-f", 16, 4, 1, "ds", 9, "abc123"))
    graph = onnx.load(p).graph.SerializeToString()
    meta = lambda: {m.key: m.value for m in onnx.load(p).metadata_props}
    set_deadband(p, 0.05)
    set_deadband(p, 0.03)
    assert meta()["geeco.deadband"] == "0.03" and meta()["geeco.variant"] == "geeco-f"
    assert list(meta()).count("geeco.deadband") == 1
    assert onnx.load(p).graph.SerializeToString() == graph
    set_deadband(p, 0.0)
    assert "geeco.deadband" not in meta() and len(meta()) == len(KEYS)
    with pytest.raises(ValueError, match="deadband 1.5: expected a number in \\[0, 1\\)"):
        set_deadband(p, 1.5)
