import json
import os

import numpy as np
import pytest
import torch

from geeco_models import train

TINY = ["--res", "16", "--width", "0.25", "--hidden", "32", "--batch", "8", "--lr", "1e-3",
        "--log-every", "1", "--val-every", "10", "--ckpt-every", "10", "--no-progress",
        "--threads", "2"]


def run(dataset_dir, out, steps, *extra):
    argv = ["--data", dataset_dir, "--variant", "geeco-f", "--lambda", "1", "--steps", str(steps),
            "--out", str(out), *TINY, *extra]
    assert train.main(argv) == 0


def losses(out):
    recs = [json.loads(x) for x in open(os.path.join(out, "metrics.jsonl"))]
    return [r["loss"] for r in recs if "loss" in r], [r["val"] for r in recs if "val" in r]


def test_smoke_20_steps_lowers_loss(dataset_dir, tmp_path):
    out = tmp_path / "run"
    run(dataset_dir, out, 20)
    tr, val = losses(out)
    assert len(tr) == 20
    assert np.mean(tr[-5:]) < 0.9 * np.mean(tr[:5]), tr
    assert len(val) == 2 and val[-1]["total"] < val[0]["total"] * 1.05
    cfg = json.load(open(out / "config.json"))
    assert cfg["variant"] == "geeco-f" and cfg["lam"] == 1.0 and cfg["train_episodes"] == 8
    assert len(cfg["skipped_episodes"]) == 3  # the corrupt ones of the fixture dataset
    for f in ("last.pt", "best.pt", "streams_r0.pt", "summary.json"):
        assert (out / f).exists(), f
    s = json.load(open(out / "summary.json"))
    assert s["step"] == 20 and not s["interrupted"] and s["windows_per_s"] > 0


def test_resume_continues_exactly(dataset_dir, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run(dataset_dir, a, 12)
    run(dataset_dir, b, 6)
    run(dataset_dir, b, 12, "--resume")
    wa = torch.load(a / "last.pt", weights_only=False)
    wb = torch.load(b / "last.pt", weights_only=False)
    assert wa["step"] == wb["step"] == 12
    for k in wa["model"]:
        assert torch.allclose(wa["model"][k], wb["model"][k], atol=1e-6), k
    cfg = json.load(open(b / "config.json"))
    assert cfg["resumed_from_steps"] == 6
    walls = [json.loads(x)["wall_s"] for x in open(b / "metrics.jsonl") if '"loss"' in x]
    assert len(walls) >= 2 and walls == sorted(walls)  # the total, not restarted by --resume
    assert cfg["earlier_schedules"] == [
        {"steps": 6, "lr_decay_from": None, "lr_final": None, "until_step": 6}]


def test_resuming_a_finished_run_leaves_it_as_it_is(dataset_dir, tmp_path, monkeypatch):
    out = tmp_path / "done"
    run(dataset_dir, out, 6)
    files = ("summary.json", "config.json", "metrics.jsonl", "last.pt")
    before = {f: (out / f).read_bytes() for f in files}

    def no_loading(*a, **k):
        raise AssertionError("a finished run's episodes must not be loaded")

    monkeypatch.setattr(train.D, "DemoDataset", no_loading)
    run(dataset_dir, out, 6, "--resume")
    assert {f: (out / f).read_bytes() for f in files} == before
    monkeypatch.undo()
    # a run killed before it wrote its summary is not finished: the resume writes it
    (out / "summary.json").unlink()
    run(dataset_dir, out, 6, "--resume")
    assert json.load(open(out / "summary.json"))["step"] == 6


def test_resume_with_another_schedule_keeps_the_earlier_one(dataset_dir, tmp_path):
    out = tmp_path / "s"
    run(dataset_dir, out, 6, "--lr-decay-from", "2")
    run(dataset_dir, out, 10, "--resume", "--lr-decay-from", "6", "--lr-final", "1e-6")
    run(dataset_dir, out, 12, "--resume", "--lr-decay-from", "6", "--lr-final", "1e-6")
    cfg = json.load(open(out / "config.json"))
    assert (cfg["steps"], cfg["lr_decay_from"], cfg["lr_final"]) == (12, 6, 1e-6)
    assert cfg["earlier_schedules"] == [
        {"steps": 6, "lr_decay_from": 2, "lr_final": 1e-5, "until_step": 6},
        {"steps": 10, "lr_decay_from": 6, "lr_final": 1e-6, "until_step": 10}]


def test_resume_refuses_other_config(dataset_dir, tmp_path):
    out = tmp_path / "c"
    run(dataset_dir, out, 2)
    for steps in (4, 2):  # a run to go on, and a finished one
        with pytest.raises(SystemExit, match="seq_len"):
            run(dataset_dir, out, steps, "--resume", "--seq-len", "2")
        with pytest.raises(SystemExit, match="finished_only"):  # other episodes: other streams
            run(dataset_dir, out, steps, "--resume", "--finished-only")


def test_bf16_autocast_warm_start_and_kept_snapshots(dataset_dir, tmp_path):
    base, warm = tmp_path / "base", tmp_path / "warm"
    run(dataset_dir, base, 10)
    run(dataset_dir, warm, 20, "--amp", "bf16", "--init-from", str(base / "best.pt"),
        "--keep-every", "10")
    tr, _ = losses(warm)
    assert all(np.isfinite(tr)) and np.mean(tr[-5:]) < np.mean(tr[:5]), tr
    recs = [json.loads(x) for x in open(warm / "metrics.jsonl")]
    assert all(r["grad_norm"] > 0 for r in recs if "loss" in r)
    cfg = json.load(open(warm / "config.json"))
    assert cfg["amp"] == "bf16" and cfg["init_from_step"] == 10
    assert (warm / "step_10.pt").exists() and (warm / "step_20.pt").exists()


def test_init_from_refuses_another_network(dataset_dir, tmp_path):
    base = tmp_path / "base"
    run(dataset_dir, base, 2)
    try:
        run(dataset_dir, tmp_path / "other", 2, "--init-from", str(base / "best.pt"),
            "--hidden", "16")
    except SystemExit as e:
        assert "--init-from" in str(e) and "differs" in str(e)
    else:
        raise AssertionError("--init-from with another network must fail")


def test_init_from_starts_from_those_weights(dataset_dir, tmp_path):
    base, warm = tmp_path / "base", tmp_path / "warm0"
    run(dataset_dir, base, 4)
    run(dataset_dir, warm, 0, "--init-from", str(base / "best.pt"))  # no step: the loaded weights
    w0 = torch.load(base / "best.pt", weights_only=False)["model"]
    w1 = torch.load(warm / "last.pt", weights_only=False)["model"]
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k


def test_init_from_another_variant_takes_the_shared_weights(dataset_dir, tmp_path):
    base, warm = tmp_path / "base_f", tmp_path / "warm_d"
    run(dataset_dir, base, 2)
    run(dataset_dir, warm, 0, "--variant", "geeco-d", "--init-from", str(base / "best.pt"))
    w_f = torch.load(base / "best.pt", weights_only=False)["model"]
    w_d = torch.load(warm / "last.pt", weights_only=False)["model"]
    assert not any(k.startswith("enc_dyn.") for k in w_d)
    for k in ("enc_obs.layers.0.conv.weight", "enc_diff.layers.0.conv.weight", "cell.hh.weight"):
        assert torch.equal(w_f[k], w_d[k]), k
    cfg = json.load(open(warm / "config.json"))
    assert cfg["variant"] == "geeco-d" and cfg["init_from_variant"] == "geeco-f"
    assert cfg["init_fresh"] == []


def test_init_from_onnx_starts_from_the_exported_weights(dataset_dir, tmp_path):
    from geeco_models.export import main as export_main

    base, warm = tmp_path / "base", tmp_path / "warm_onnx"
    run(dataset_dir, base, 4)
    onnx_path = tmp_path / "base.onnx"
    assert export_main(["--ckpt", str(base / "best.pt"), "--out", str(onnx_path)]) == 0
    run(dataset_dir, warm, 0, "--init-from", str(onnx_path))
    w0 = torch.load(base / "best.pt", weights_only=False)["model"]
    w1 = torch.load(warm / "last.pt", weights_only=False)["model"]
    assert w0.keys() == w1.keys()
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    cfg = json.load(open(warm / "config.json"))
    assert cfg["init_from"].endswith("base.onnx") and cfg["init_from_step"] == 4
    try:
        run(dataset_dir, tmp_path / "other", 0, "--init-from", str(onnx_path), "--hidden", "16")
    except SystemExit as e:
        assert "differs" in str(e)
    else:
        raise AssertionError("--init-from an .onnx of another network must fail")


def test_init_from_a_half_resolution_network_lifts_it_by_unshuffle(dataset_dir, tmp_path):
    from geeco_models import synth
    from geeco_models.export import load_onnx, main as export_main
    from geeco_models.nets import lift_unshuffle

    base, warm = tmp_path / "base16", tmp_path / "warm32"
    run(dataset_dir, base, 2)
    data32 = str(tmp_path / "demos32")
    synth.write_dataset(data32, n_episodes=8, res=32, steps=20, seed=3)
    tiny32 = [*TINY[TINY.index("--width"):], "--res", "32", "--unshuffle", "2"]
    argv = ["--data", data32, "--variant", "geeco-f", "--steps", "0", "--out", str(warm),
            "--init-from", str(base / "best.pt"), *tiny32]
    assert train.main(argv) == 0
    w16 = torch.load(base / "best.pt", weights_only=False)["model"]
    w32 = torch.load(warm / "last.pt", weights_only=False)["model"]
    for k, t in lift_unshuffle(w16, 2).items():
        assert torch.equal(t, w32[k]), k
    assert json.load(open(warm / "config.json"))["unshuffle"] == 2
    onnx_path = tmp_path / "warm32.onnx"  # the export keeps it: conv1 reads 12 channels
    assert export_main(["--ckpt", str(warm / "last.pt"), "--out", str(onnx_path)]) == 0
    assert load_onnx(str(onnx_path))[0].cfg.unshuffle == 2
    with pytest.raises(SystemExit, match="unshuffle 3 does not divide the resolution 32"):
        train.main(["--data", data32, "--steps", "0", "--out", str(tmp_path / "bad"),
                    *tiny32[:-1], "3"])


def test_lr_schedule_is_constant_then_linear():
    assert train.lr_at(0, 1e-4, 100, None, 1e-5) == 1e-4
    assert train.lr_at(99, 1e-4, 100, None, 1e-5) == 1e-4
    assert train.lr_at(49, 1e-4, 100, 50, 1e-5) == 1e-4
    assert np.isclose(train.lr_at(75, 1e-4, 100, 50, 1e-5), 5.5e-5)
    assert np.isclose(train.lr_at(100, 1e-4, 100, 50, 1e-5), 1e-5)


def test_resume_switches_on_lr_decay(dataset_dir, tmp_path):
    out = tmp_path / "decay"
    run(dataset_dir, out, 6)
    run(dataset_dir, out, 12, "--resume", "--lr-decay-from", "8", "--lr-final", "1e-4")
    lrs = [r["lr"] for r in map(json.loads, open(out / "metrics.jsonl")) if "lr" in r]
    assert lrs[:8] == [1e-3] * 8 and lrs[-1] < lrs[-2] < lrs[8] == 1e-3, lrs
    assert json.load(open(out / "config.json"))["lr_decay_from"] == 8
    try:
        run(dataset_dir, tmp_path / "bad", 4, "--lr-decay-from", "4")
    except SystemExit as e:
        assert "--lr-decay-from 4" in str(e)
    else:
        raise AssertionError("a decay that starts at --steps must be refused")


def test_two_data_folders_train_one_run_and_are_both_recorded(dataset_dir, tmp_path):
    from geeco_models import synth
    other = str(tmp_path / "other")
    synth.write_dataset(other, n_episodes=8, res=16, steps=20, seed=5)
    out = tmp_path / "run"
    argv = ["--data", dataset_dir, other, "--variant", "geeco-f", "--lambda", "1", "--steps", "2",
            "--out", str(out), *TINY]
    assert train.main(argv) == 0
    cfg = json.load(open(out / "config.json"))
    from geeco_models.data import DemoDataset
    assert cfg["train_episodes"] == 8 + DemoDataset(other, "train").n_episodes
    assert cfg["data"] == [os.path.abspath(dataset_dir), os.path.abspath(other)]
    assert "+" in cfg["dataset"]


def test_resume_refuses_another_dataset(dataset_dir, tmp_path):
    from geeco_models import synth
    other = str(tmp_path / "other")
    synth.write_dataset(other, n_episodes=8, res=16, steps=20, seed=5)
    out = tmp_path / "run"
    run(dataset_dir, out, 2)
    argv = ["--data", dataset_dir, other, "--variant", "geeco-f", "--lambda", "1", "--steps", "4",
            "--out", str(out), *TINY, "--resume"]
    try:
        train.main(argv)
    except SystemExit as e:
        assert "dataset" in str(e)
    else:
        raise AssertionError("resume with other data folders must fail")


def test_a_saved_config_reruns_the_same_recipe(dataset_dir, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    run(dataset_dir, a, 8)
    assert train.main(["--config", str(a / "config.json"), "--out", str(b)]) == 0
    wa = torch.load(a / "last.pt", weights_only=False)
    wb = torch.load(b / "last.pt", weights_only=False)
    assert wa["step"] == wb["step"] == 8
    for k in wa["model"]:
        assert torch.equal(wa["model"][k], wb["model"][k]), k
    ca, cb = (json.load(open(d / "config.json")) for d in (a, b))
    assert ca["args"] == cb["args"]
    # flags on the command line override the file
    args = train.parse_args(["--config", str(a / "config.json"), "--out", str(tmp_path / "c"),
                             "--steps", "3", "--lr", "5e-4"])
    assert (args.steps, args.lr, args.hidden, args.variant) == (3, 5e-4, 32, "geeco-f")


def test_a_config_from_before_args_were_saved_still_reruns(dataset_dir, tmp_path):
    run(dataset_dir, tmp_path / "a", 4, "--max-minutes", "30")
    cfg = json.load(open(tmp_path / "a" / "config.json"))
    assert "max_minutes" not in cfg["args"]  # a session's time limit is not part of the recipe
    del cfg["args"]
    assert cfg["lr_final"] is None  # no decay: older configs say null
    old = tmp_path / "old.json"
    old.write_text(json.dumps(cfg))
    args = train.parse_args(["--config", str(old), "--out", str(tmp_path / "b")])
    assert (args.steps, args.res, args.hidden, args.lam) == (4, 16, 32, 1.0)
    assert args.data == [os.path.abspath(dataset_dir)] and args.channels_last in ("yes", "no")
    assert args.lr_final == 1e-5 and args.max_minutes is None
    assert train.main(["--config", str(old), "--out", str(tmp_path / "b")]) == 0


def test_a_bad_config_is_refused_by_name(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"hello": 1}')
    try:
        train.parse_args(["--config", str(bad), "--out", str(tmp_path / "o")])
    except SystemExit as e:
        assert "not a training run's config.json" in str(e)
    else:
        raise AssertionError("a file that is not a config was accepted")
    try:
        train.parse_args(["--out", str(tmp_path / "o")])
    except SystemExit as e:
        assert e.code == 2  # argparse's usage error: --data, --steps required
    else:
        raise AssertionError("no --data and no --config was accepted")


def test_native_bf16_is_read_from_the_cpu_flags(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\n")
    assert train.cpu_has_native_bf16(str(info)) is False
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 avx512f avx512_bf16\n")
    assert train.cpu_has_native_bf16(str(info)) is True
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 amx_bf16 amx_tile\n")
    assert train.cpu_has_native_bf16(str(info)) is True
    assert train.cpu_has_native_bf16(str(tmp_path / "missing")) is None
