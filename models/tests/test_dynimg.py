import json
import os
from fractions import Fraction

import numpy as np
import pytest
import torch

from geeco_models import dynimg
from conftest import REPO_TESTS_DATA


def exact_alphas(h):
    harm = lambda n: sum((Fraction(1, i) for i in range(1, n + 1)), Fraction(0))
    return [2 * (h - t + 1) - (h + 1) * (harm(h) - harm(t - 1)) for t in range(1, h + 1)]


def test_alpha_values():
    assert np.allclose(dynimg.alphas(4), [-29 / 12, 7 / 12, 13 / 12, 3 / 4], atol=1e-12)
    assert np.allclose(dynimg.alphas(2), [-0.5, 0.5], atol=1e-12)
    for h in range(1, 17):
        assert np.allclose(dynimg.alphas(h), [float(a) for a in exact_alphas(h)], atol=1e-12)
        assert abs(dynimg.alphas(h).sum()) < 1e-9


def test_h2_is_half_difference():
    rng = np.random.default_rng(0)
    a, b = rng.random((2, 3, 6, 6), dtype=np.float32)
    assert np.allclose(dynimg.rho_np(np.stack([a, b])), 0.5 * (b - a), atol=1e-7)


def test_normalisation():
    rng = np.random.default_rng(1)
    fr = rng.random((4, 3, 7, 7), dtype=np.float32)
    d = dynimg.dynamic_image_np(fr)
    raw = dynimg.rho_np(fr)
    assert d.min() == 0.0 and 0.999 < d.max() < 1.0
    assert np.allclose(d, (raw - raw.min()) / (raw.max() - raw.min() + 1e-6), atol=1e-7)
    const = np.repeat(fr[:1], 4, axis=0)
    assert np.abs(dynimg.dynamic_image_np(const)).max() == 0.0  # exactly, not rounding noise
    t = dynimg.dynamic_image_torch(torch.from_numpy(const)[None])
    assert float(t.abs().max()) == 0.0


def test_unchanged_pixels_are_exactly_equal():
    rng = np.random.default_rng(4)
    fr = np.repeat(rng.random((1, 3, 6, 6), dtype=np.float32), 4, axis=0)
    fr[3, :, :2, :2] = rng.random((3, 2, 2), dtype=np.float32)  # only the newest frame changes
    fr[1, 0, 5, 5] = 0.3
    raw = dynimg.rho_np(fr)
    mask = np.ones(raw.shape, bool)
    mask[:, :2, :2] = False
    mask[0, 5, 5] = False
    assert np.all(raw[mask] == 0.0)
    norm = dynimg.dynamic_image_np(fr)
    assert len(np.unique(norm[mask])) == 1


def test_torch_equals_numpy():
    rng = np.random.default_rng(2)
    for h in (2, 4, 7):
        fr = rng.integers(0, 256, (5, h, 3, 9, 9), dtype=np.uint8)
        ref = np.stack([dynimg.dynamic_image_np(f.astype(np.float32) / 255) for f in fr])
        got = dynimg.dynamic_image_torch(dynimg.u8_to_unit_torch(torch.from_numpy(fr))).numpy()
        assert np.abs(ref - got).max() <= 1e-6


def test_buffer_left_padding():
    idx = dynimg.buffer_indices(6, 4)
    assert idx[0].tolist() == [0, 0, 0, 0]
    assert idx[1].tolist() == [0, 0, 0, 1]
    assert idx[2].tolist() == [0, 0, 1, 2]
    assert idx[3].tolist() == [0, 1, 2, 3]
    assert idx[5].tolist() == [2, 3, 4, 5]


def test_episode_vectorised_equals_per_step():
    rng = np.random.default_rng(3)
    fr = rng.integers(0, 256, (9, 3, 8, 8), dtype=np.uint8)
    f = fr.astype(np.float32) / np.float32(255)
    dyn = dynimg.episode_dyn_np(fr)
    diff = dynimg.episode_diff_np(fr)
    idx = dynimg.buffer_indices(9)
    for t in range(9):
        assert np.abs(dyn[t] - dynimg.dynamic_image_np(f[idx[t]])).max() <= 1e-6
        assert np.abs(diff[t] - dynimg.dynamic_image_np(np.stack([f[t], f[-1]]))).max() <= 1e-6


def test_committed_fixture_matches_code():
    p = os.path.join(REPO_TESTS_DATA, "dynimg_parity.json")
    if not os.path.exists(p):
        pytest.skip("tests/data/dynimg_parity.json not generated")
    doc = json.load(open(p))
    hs = {c["h"] for c in doc["cases"]}
    assert {2, 4}.issubset(hs) and max(hs) <= 16
    for c in doc["cases"]:
        fr = np.array(c["frames_u8"]["data"], dtype=np.uint8).reshape(c["frames_u8"]["shape"])
        f = fr.astype(np.float32) / np.float32(255)
        raw = np.array(c["raw"]["data"], np.float32).reshape(c["raw"]["shape"])
        norm = np.array(c["normalised"]["data"], np.float32).reshape(c["normalised"]["shape"])
        assert np.abs(dynimg.rho_np(f) - raw).max() <= 1e-6, c["name"]
        assert np.abs(dynimg.dynamic_image_np(f) - norm).max() <= 1e-6, c["name"]
