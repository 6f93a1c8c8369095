import json
import os

import numpy as np
import pytest
import torch

from geeco_models import data as D
from geeco_models import dynimg, synth
from geeco_models.nets import AUX_CENTRE, AUX_SCALE
from safetensors.numpy import load_file


def raw_episode(root, entry):
    return load_file(os.path.join(root, entry["file"]))


def test_corrupt_episodes_skipped(dataset_dir, caplog):
    meta = json.load(open(os.path.join(dataset_dir, "meta.json")))
    with caplog.at_level("WARNING"):
        ds = D.DemoDataset(dataset_dir, "train")
    skipped = sorted(i for i, _ in ds.skipped)
    assert skipped == meta["broken"]
    reasons = " ".join(r for _, r in ds.skipped)
    assert "sha256" in reasons and "bytes" in reasons and "cannot read" in reasons
    assert all(e["index"] not in meta["broken"] for e in ds.entries)
    assert ds.n_episodes == 8
    assert "skipping episode" in caplog.text


def test_finished_only_leaves_out_episodes_still_moving_at_their_target(tmp_path):
    # The synthetic expert moves at every step; episodes 0 and 5 (train) are made to end still.
    root = str(tmp_path / "d")
    meta = synth.write_dataset(root, n_episodes=12, res=16, steps=20, seed=4)
    for k in (0, 5):
        synth.rewrite_episode(root, meta, k, lambda t: t["cmd"].__setitem__((-1, slice(0, 3)), 0))
    every = D.DemoDataset(root, "train")
    assert every.n_episodes == 8 and every.unfinished == []
    ds = D.DemoDataset(root, "train", finished_only=True)
    assert [e["index"] for e in ds.entries] == [0, 5]
    assert ds.unfinished == [1, 2, 3, 4, 6, 7] and ds.skipped == []
    # the windows and targets are those of the two episodes, as without the filter
    for i, k in enumerate((0, 5)):
        assert np.array_equal(ds.frames[ds.target_of_ep[i]], every.frames[every.target_of_ep[k]])
    with pytest.raises(ValueError, match="no readable episode.*4 unfinished left out"):
        D.DemoDataset(root, "val", finished_only=True)


def test_window_contents(dataset_dir):
    ds = D.DemoDataset(dataset_dir, "train", "geeco-f")
    e = 2
    ep = raw_episode(dataset_dir, ds.entries[e])
    rgb = ep["rgb"].astype(np.float32) / np.float32(255)  # [T, R, R, 3]
    chw = rgb.transpose(0, 3, 1, 2)
    T = rgb.shape[0]
    for t in (0, 1, 2, 3, 7, T - 1):
        w = ds.window(e, t)
        assert np.array_equal(w["obs"], chw[t])
        want = [max(0, t - 3 + j) for j in range(4)]
        assert w["buf_idx"].tolist() == want  # left padding with the first frame
        assert np.array_equal(w["frames"], chw[want])
        assert np.array_equal(w["joints_seq"], ep["joints"][want])
        assert np.array_equal(w["joints"], ep["joints"][t])
        assert np.array_equal(w["target"], chw[T - 1])  # I_T = last frame of the demonstration
        assert np.abs(w["dyn"] - dynimg.dynamic_image_np(chw[want])).max() <= 1e-6
        assert np.abs(w["diff"] - dynimg.dynamic_image_np(chw[[t, T - 1]])).max() <= 1e-6
        assert np.allclose(w["dee"], np.clip(ep["cmd"][t, :3], -1, 1))
        assert w["grip"] == ep["grip_class"][t] == int(ep["cmd"][t, 3]) + 1
        assert np.allclose(w["aux_ee"], (ep["ee"][t] - np.array(AUX_CENTRE)) / AUX_SCALE, atol=1e-6)
        assert np.allclose(w["aux_obj"], (ep["obj"][t] - np.array(AUX_CENTRE)) / AUX_SCALE, atol=1e-6)
    # at t = 0 the buffer is four copies of the first frame: the dynamic image is all zeros
    assert np.abs(ds.window(e, 0)["dyn"]).max() == 0.0


@pytest.mark.parametrize("variant", ["geeco-f", "geeco-d", "geeco-r", "e2evmc"])
def test_gather_precomputed_equals_on_the_fly(dataset_dir, variant):
    a = D.DemoDataset(dataset_dir, "val", variant, precompute=True)
    b = D.DemoDataset(dataset_dir, "val", variant, precompute=False)
    g = np.array([[0, 1, 2], [19, 20, 25]])
    ia, ta = a.gather(g)
    ib, tb = b.gather(g)
    assert set(ia) == set(ib)
    for k in ia:
        assert ia[k].shape[:2] == (2, 3)
        assert torch.allclose(ia[k], ib[k], atol=1e-6), k
    r = a.res
    shapes = {"obs": (2, 3, 3, r, r), "dyn": (2, 3, 3, r, r), "diff": (2, 3, 3, r, r),
              "joints": (2, 3, 7), "frames": (2, 3, 4, 3, r, r), "target": (2, 3, 3, r, r),
              "joints_seq": (2, 3, 4, 7)}
    for k, v in ia.items():
        assert tuple(v.shape) == shapes[k]
    assert ta["grip"].dtype == torch.int64 and ta["dee"].shape == (2, 3, 3)
    # window (1, 5) = global index 25
    w = a.window(1, 5)
    if "frames" in ia:
        assert np.array_equal(ia["frames"][1, 2].numpy(), w["frames"])
    if "diff" in ia:
        assert np.abs(ia["diff"][1, 2].numpy() - w["diff"]).max() <= 1e-6


def test_stream_batcher(dataset_dir):
    ds = D.DemoDataset(dataset_dir, "train")
    sb = D.StreamBatcher(ds, n_streams=3, seq_len=4, seed=5)
    assert sb.needs_warmup
    for b, g in sb.warmup_prefixes():
        assert g[0] == ds.start[sb.ep[b]] and len(g) == sb.t[b]
    prev = [None] * 3
    seen = set()
    for _ in range(40):
        ch = sb.next()
        for b in range(3):
            for j in range(4):
                g = ch.g[b, j]
                e = ds.ep_of[g]
                t = g - ds.start[e]
                seen.add(e)
                assert ch.reset[b, j] == (1.0 if t == 0 else 0.0)
                if prev[b] is not None and t > 0:
                    assert g == prev[b] + 1  # consecutive windows of one episode
                prev[b] = g
    assert seen == set(range(ds.n_episodes))
    st = sb.state_dict()
    nxt = sb.next()
    sb2 = D.StreamBatcher(ds, n_streams=3, seq_len=4, seed=5)
    sb2.load_state_dict(st)
    assert np.array_equal(sb2.next().g, nxt.g)


def test_stream_batcher_shards_across_ranks(dataset_dir):
    ds = D.DemoDataset(dataset_dir, "train")
    orders = [D.StreamBatcher(ds, 1, 1, seed=0, rank=r, world=2)._order for r in (0, 1)]
    assert not set(orders[0]) & set(orders[1])
    assert set(orders[0]) | set(orders[1]) == set(range(ds.n_episodes))


def test_val_chunks_cover_whole_episodes(dataset_dir):
    ds = D.DemoDataset(dataset_dir, "val")
    got = []
    for g, reset, mask in D.val_chunks(ds, range(ds.n_episodes), group=3, chunk=7):
        assert reset[:, 0].all() == (g[0, 0] == ds.start[ds.ep_of[g[0, 0]]])
        got.extend(g[mask > 0].tolist())
    assert sorted(got) == list(range(len(ds)))


def test_loader_throughput(dataset_dir):
    ds = D.DemoDataset(dataset_dir, "train")
    wps = D.measure_loader(ds, 32, 1, n_batches=10)
    assert wps > 500  # far above what the network consumes


def test_several_folders_read_as_one_dataset_in_order(dataset_dir, tmp_path):
    other = str(tmp_path / "other")
    from geeco_models import synth
    synth.write_dataset(other, n_episodes=8, res=16, steps=20, seed=5)
    one, two = D.DemoDataset(dataset_dir, "train"), D.DemoDataset(other, "train")
    both = D.DemoDataset([dataset_dir, other], "train")
    assert both.n_episodes == one.n_episodes + two.n_episodes
    assert len(both.skipped) == len(one.skipped)  # the fixture's corrupt episodes, once
    assert np.array_equal(both.frames, np.concatenate([one.frames, two.frames]))
    # the target of a window of the second folder is that episode's own last frame
    e = one.n_episodes
    assert np.array_equal(both.window(e, 3)["target"], two.window(0, 3)["target"])
    assert D.dataset_id([dataset_dir, other]) == f"{D.dataset_id(dataset_dir)}+{D.dataset_id(other)}"


def test_folders_recorded_differently_do_not_train_together(dataset_dir, tmp_path):
    other = str(tmp_path / "r32")
    from geeco_models import synth
    synth.write_dataset(other, n_episodes=4, res=32, steps=20, seed=5)
    with pytest.raises(ValueError, match=r"r32/meta.json: .*'res': 32.* differs from .*recorded alike"):
        D.DemoDataset([dataset_dir, other], "train")


def test_folders_of_two_camera_views_do_not_train_together(dataset_dir, tmp_path):
    import shutil
    other = str(tmp_path / "workspace")
    shutil.copytree(dataset_dir, other)
    with open(os.path.join(other, "meta.json")) as f:
        meta = json.load(f)
    meta["view"] = "workspace"
    with open(os.path.join(other, "meta.json"), "w") as f:
        json.dump(meta, f)
    assert D.view_of(meta) == "workspace" and D.view_of(D.load_meta(dataset_dir)) == "paper"
    with pytest.raises(ValueError, match=r"workspace/meta.json: .*'view': 'workspace'.* differs from "
                                         r".*'view': 'paper'.*recorded alike"):
        D.DemoDataset([dataset_dir, other], "train")


def test_meta_without_an_episode_length_is_refused(tmp_path):
    from geeco_models import synth
    root = str(tmp_path / "nosteps")
    synth.write_dataset(root, n_episodes=4, res=16, steps=20, seed=5)
    path = os.path.join(root, "meta.json")
    meta = json.load(open(path))
    del meta["steps"]
    json.dump(meta, open(path, "w"))
    with pytest.raises(ValueError, match=r"nosteps/meta.json: steps is None, expected the episode length"):
        D.DemoDataset(root, "train")
