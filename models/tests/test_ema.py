import json

import pytest
import torch

import onnx

from geeco_models import export, train
from geeco_models.ema import WeightEMA
from geeco_models.nets import NetConfig, build

from test_train import TINY


def argv(dataset_dir, out, steps, *extra):
    return ["--data", dataset_dir, "--steps", str(steps), "--out", str(out), *TINY, *extra]


def weights(path):
    return torch.load(path, weights_only=False)["model"]


def test_the_average_moves_each_parameter_by_one_minus_decay_and_copies_buffers():
    net = build(NetConfig(variant="geeco-f", res=16, width=0.25, hidden=32))
    ema = WeightEMA(net, 0.9)
    start = {k: v.clone() for k, v in net.state_dict().items()}
    with torch.no_grad():
        for p in net.parameters():
            p.add_(1.0)
        net.aux_scale.fill_(7.0)
    ema.update(net)
    params = dict(net.named_parameters())
    for k, v in ema.state_dict().items():
        want = start[k] + 0.1 if k in params else net.state_dict()[k]
        assert torch.allclose(v, want, atol=1e-6), k
    assert float(ema.state_dict()["aux_scale"]) == 7.0


@pytest.mark.parametrize("decay", [0.0, 1.0, -0.5, 1.5])
def test_a_decay_outside_the_open_unit_interval_is_refused(decay):
    net = build(NetConfig(variant="geeco-f", res=16, width=0.25, hidden=32))
    with pytest.raises(ValueError, match="decay"):
        WeightEMA(net, decay)


def test_train_refuses_an_ema_of_one_by_name(dataset_dir, tmp_path):
    with pytest.raises(SystemExit, match="--ema 1.0"):
        train.main(argv(dataset_dir, tmp_path / "r", 2, "--ema", "1"))


def test_the_average_leaves_training_alone_and_starts_from_the_warm_start(dataset_dir, tmp_path):
    base, plain, avg = tmp_path / "base", tmp_path / "plain", tmp_path / "avg"
    assert train.main(argv(dataset_dir, base, 4)) == 0
    warm = ["--init-from", str(base / "last.pt")]
    assert train.main(argv(dataset_dir, plain, 1, *warm)) == 0
    assert train.main(argv(dataset_dir, avg, 1, *warm, "--ema", "0.75")) == 0
    w0, w1, raw, ema = (weights(base / "last.pt"), weights(plain / "last.pt"),
                        weights(avg / "last.pt"), weights(avg / "ema_last.pt"))
    for k in w1:
        assert torch.equal(w1[k], raw[k]), k  # the raw weights train as without the average
    moved = 0
    for k, p in build(NetConfig(variant="geeco-f", res=16, width=0.25, hidden=32)).named_parameters():
        assert torch.allclose(ema[k], 0.75 * w0[k] + 0.25 * raw[k], atol=1e-6), k
        moved += not torch.equal(ema[k], w0[k])
    assert moved  # one step moved the average off the warm start


def test_kept_average_snapshots_validate_and_warm_start_another_run(dataset_dir, tmp_path):
    out = tmp_path / "r"
    assert train.main(argv(dataset_dir, out, 10, "--ema", "0.9", "--keep-every", "5")) == 0
    for f in ("ema_step_5.pt", "ema_step_10.pt", "ema_last.pt", "step_5.pt", "step_10.pt"):
        assert (out / f).exists(), f
    for k, v in weights(out / "ema_step_10.pt").items():
        assert torch.equal(v, weights(out / "ema_last.pt")[k]), k
    vals = [json.loads(x)["val"] for x in open(out / "metrics.jsonl") if '"val"' in x]
    assert vals and all(v["ema_action"] > 0 for v in vals)
    assert json.load(open(out / "config.json"))["ema"] == 0.9
    warm = tmp_path / "w"
    assert train.main(argv(dataset_dir, warm, 0, "--init-from", str(out / "ema_last.pt"))) == 0
    for k, v in weights(out / "ema_last.pt").items():
        assert torch.equal(v, weights(warm / "last.pt")[k]), k


def test_an_averaged_run_resumes_exactly(dataset_dir, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert train.main(argv(dataset_dir, a, 12, "--ema", "0.9")) == 0
    assert train.main(argv(dataset_dir, b, 6, "--ema", "0.9")) == 0
    assert train.main(argv(dataset_dir, b, 12, "--ema", "0.9", "--resume")) == 0
    wa, wb = weights(a / "ema_last.pt"), weights(b / "ema_last.pt")
    for k in wa:
        assert torch.allclose(wa[k], wb[k], atol=1e-6), k


def test_a_run_is_not_resumed_with_another_decay_and_old_runs_resume_without(dataset_dir, tmp_path):
    out = tmp_path / "r"
    assert train.main(argv(dataset_dir, out, 4, "--ema", "0.9")) == 0
    with pytest.raises(SystemExit, match="ema differ"):
        train.main(argv(dataset_dir, out, 6, "--resume"))
    old = tmp_path / "old"
    assert train.main(argv(dataset_dir, old, 4)) == 0
    cfg = json.loads((old / "config.json").read_text())
    del cfg["ema"], cfg["args"]["ema"]  # a run from before --ema existed
    (old / "config.json").write_text(json.dumps(cfg))
    assert train.main(argv(dataset_dir, old, 6, "--resume")) == 0
    assert not (old / "ema_last.pt").exists()


def test_a_run_from_before_the_average_is_not_resumed_with_one(dataset_dir, tmp_path):
    out = tmp_path / "r"
    assert train.main(argv(dataset_dir, out, 4)) == 0
    with pytest.raises(SystemExit, match="ema differ"):
        train.main(argv(dataset_dir, out, 6, "--ema", "0.9", "--resume"))


def test_a_stop_by_wall_time_saves_the_average_at_the_stop_step(dataset_dir, tmp_path):
    out = tmp_path / "r"
    assert train.main(argv(dataset_dir, out, 50, "--ema", "0.9", "--max-minutes", "1e-9")) == 0
    last = torch.load(out / "last.pt", weights_only=False)
    avg = torch.load(out / "ema_last.pt", weights_only=False)
    assert last["step"] == avg["step"] < 50
    for k, v in avg["model"].items():
        assert torch.equal(v, last["ema_state"][k]), k


def test_an_exported_average_says_so_in_its_metadata_and_the_raw_weights_do_not(dataset_dir,
                                                                              tmp_path):
    out = tmp_path / "r"
    assert train.main(argv(dataset_dir, out, 2, "--ema", "0.999")) == 0
    props = {}
    for name in ("ema_last", "last"):
        onnx_path = str(tmp_path / f"{name}.onnx")
        assert export.main(["--ckpt", str(out / f"{name}.pt"), "--out", onnx_path]) == 0
        props[name] = {p.key: p.value for p in onnx.load(onnx_path).metadata_props}
    assert props["ema_last"]["geeco.ema"] == "0.999"
    assert "geeco.ema" not in props["last"]
