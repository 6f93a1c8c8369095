import json

import numpy as np
import pytest
import torch

from geeco_models import dynimg, train
from geeco_models.augment import EpisodeShift, shift_images

from test_train import TINY


def dot_image(lead, c, h, w, y, x):
    img = torch.zeros(*lead, c, h, w)
    img[..., y, x] = 1.0
    return img


def test_every_image_of_a_window_moves_by_its_offset():
    one = lambda: dot_image((2, 1), 3, 8, 8, 3, 4)
    inp = {"obs": one(), "dyn": one(), "diff": one(), "target": one(),
           "frames": dot_image((2, 1, 4), 3, 8, 8, 3, 4), "joints": torch.ones(2, 1, 7)}
    offs = np.array([[[1, -2]], [[0, 0]]])
    out = shift_images(inp, offs, 2)
    for k in ("obs", "dyn", "diff", "target"):
        assert out[k][0, 0, :, 4, 2].eq(1).all() and out[k][0].sum() == 3, k
        assert torch.equal(out[k][1], inp[k][1]), k
    assert out["frames"][0, 0, :, :, 4, 2].eq(1).all() and out["frames"][0].sum() == 12
    assert torch.equal(out["joints"], inp["joints"])  # not an image
    assert shift_images(inp, offs, 0) is inp


def test_borders_are_filled_by_replicating_the_edge():
    img = torch.arange(16.0).reshape(1, 1, 1, 4, 4)
    out = shift_images({"obs": img}, np.array([[[0, 1]]]), 1)["obs"][0, 0, 0]
    assert torch.equal(out[:, 0], img[0, 0, 0, :, 0]) and torch.equal(out[:, 1:], img[0, 0, 0, :, :3])


def test_shifting_a_dynamic_image_equals_building_it_from_shifted_frames():
    frames = torch.rand(1, 4, 3, 16, 16)
    offs = np.array([[[2, -1]]])
    di = dynimg.dynamic_image_torch(frames, normalise=False)[:, None]
    shifted_frames = shift_images({"frames": frames[None]}, offs, 2)["frames"][0]
    from_shifted = dynimg.dynamic_image_torch(shifted_frames, normalise=False)[:, None]
    assert torch.allclose(shift_images({"dyn": di}, offs, 2)["dyn"], from_shifted, atol=1e-6)


def test_an_offset_is_held_for_an_episode_and_redrawn_at_the_next():
    s = EpisodeShift(64, 2, seed=0)
    first = s.offsets(np.zeros((64, 3), np.float32))
    assert (first == first[:, :1]).all()
    reset = np.zeros((64, 3), np.float32)
    reset[:32, 1] = 1.0  # an episode starts in the middle of the chunk
    second = s.offsets(reset)
    assert (second[:, 0] == first[:, 0]).all()  # before the start: the old episode's offset
    assert (second[32:] == first[32:, :1]).all()  # no new episode: unchanged
    assert (second[:32, 1] != first[:32, 0]).any()  # the new episodes: drawn anew ...
    assert (second[:32, 2] == second[:32, 1]).all()  # ... and held


def test_every_offset_within_the_bound_is_drawn():
    s = EpisodeShift(1000, 2, seed=0)
    drawn = {tuple(o) for o in s.offsets(np.ones((1000, 1), np.float32))[:, 0]}
    assert drawn == {(dy, dx) for dy in range(-2, 3) for dx in range(-2, 3)}


def test_a_negative_shift_is_refused():
    with pytest.raises(ValueError, match="--shift -1"):
        EpisodeShift(4, -1, seed=0)


def test_a_shift_of_half_the_image_is_refused_by_name(dataset_dir, tmp_path):
    with pytest.raises(SystemExit, match=r"--shift 8 must lie in \[0, --res / 2 = 8\)"):
        train.main(["--data", dataset_dir, "--steps", "2", "--out", str(tmp_path / "r"), *TINY,
                    "--shift", "8"])


def test_a_shifted_run_resumes_exactly(dataset_dir, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    argv = lambda out, steps: ["--data", dataset_dir, "--steps", str(steps), "--out", str(out),
                               *TINY, "--shift", "2"]
    assert train.main(argv(a, 12)) == 0
    assert train.main(argv(b, 6)) == 0
    assert train.main(argv(b, 12) + ["--resume"]) == 0
    wa = torch.load(a / "last.pt", weights_only=False)["model"]
    wb = torch.load(b / "last.pt", weights_only=False)["model"]
    for k in wa:
        assert torch.allclose(wa[k], wb[k], atol=1e-6), k
    unshifted = tmp_path / "c"
    assert train.main(argv(unshifted, 12)[:-2]) == 0
    wc = torch.load(unshifted / "last.pt", weights_only=False)["model"]
    assert any(not torch.allclose(wa[k], wc[k]) for k in wa)  # the shift reached the network


def test_a_run_from_before_the_shift_existed_resumes_unshifted(dataset_dir, tmp_path):
    out = tmp_path / "r"
    base = ["--data", dataset_dir, "--steps", "4", "--out", str(out), *TINY]
    assert train.main(base) == 0
    cfg = json.loads((out / "config.json").read_text())
    del cfg["shift"], cfg["args"]["shift"]
    (out / "config.json").write_text(json.dumps(cfg))
    assert train.main(base[:3] + ["6"] + base[4:] + ["--resume"]) == 0
    assert torch.load(out / "last.pt", weights_only=False)["step"] == 6


def test_a_shifted_run_is_not_resumed_without_its_shift(dataset_dir, tmp_path):
    out = tmp_path / "r"
    base = ["--data", dataset_dir, "--steps", "4", "--out", str(out), *TINY]
    assert train.main(base + ["--shift", "1"]) == 0
    with pytest.raises(SystemExit, match="shift differ"):
        train.main(base[:3] + ["6"] + base[4:] + ["--resume"])


def test_the_stream_warm_up_sees_each_stream_s_shift(dataset_dir):
    from geeco_models import data as D
    from geeco_models.nets import NetConfig, build

    ds = D.DemoDataset(dataset_dir, "train", "geeco-f")
    torch.manual_seed(0)
    model = build(NetConfig(variant="geeco-f", res=16, width=0.25, hidden=32))
    states = []
    for max_px in (0, 2):
        batcher = D.StreamBatcher(ds, 8, 1, seed=0)
        shifter = EpisodeShift(8, max_px, seed=0)
        shifter.off[:] = max_px  # every stream shifted, when shifting
        h, c = model.zero_state(8, "cpu")
        h, _ = train.warmup_streams(model, ds, batcher, h, c, "cpu", shifter)
        states.append(h)
    warmed = [b for b, _ in D.StreamBatcher(ds, 8, 1, seed=0).warmup_prefixes()]
    assert warmed and all(not torch.allclose(states[0][b], states[1][b]) for b in warmed)
