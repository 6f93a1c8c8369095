"""Dynamic images (approximate rank pooling), docs/network.md "Dynamic images" (the paper's §III).

    rho(I_1..I_H) = sum_t alpha_t * I_t
    alpha_t = 2 (H - t + 1) - (H + 1) (Harm_H - Harm_{t-1}),   Harm_0 = 0,  t = 1 oldest

followed by a min-max normalisation over *all* pixels and channels of one dynamic image:

    (d - min) / (max - min + 1e-6)

Two implementations of exactly the same function live here:

* ``dynamic_image_np`` / ``normalise_np`` (numpy, float32): used to precompute the training
  inputs per episode and to write the Rust parity fixture;
* ``dynamic_image_torch`` (torch, batched): used in training when the dynamic images are built
  on the fly from uint8 frames, and by the tests to prove both agree.

Numerics (the Rust runtime must evaluate it the same way). Because sum_t alpha_t = 0, the sum is
evaluated relative to the newest frame:

    rho = sum_{t=1}^{H-1} alpha_t * (I_t - I_H)

accumulated in float32 in the order t = 1 .. H-1 (oldest first), alpha_t computed in float64 and
rounded to float32 once. Mathematically this is the same sum; numerically it makes every pixel
that did not change *exactly* 0 whatever the rounding, order or FMA use. The naive float32
sum_t alpha_t I_t leaves rounding residue of ~1e-7 on a still buffer (e.g. the left-padded buffer
at the first step), and the min-max normalisation with its 1e-6 epsilon blows that residue up to
values of order 0.1-0.3: a faint copy of the frame that would differ between implementations.

The observation buffer of K frames is left-padded with copies of the first frame of the episode
(``buffer_indices``): at step t the buffer holds frames max(0, t-K+1) .. t.
"""

from __future__ import annotations

import numpy as np

EPS = 1e-6
K_DEFAULT = 4


def harmonic(n: int) -> float:
    """n-th harmonic number, Harm_0 = 0."""
    return float(sum(1.0 / i for i in range(1, n + 1)))


def alphas(h: int) -> np.ndarray:
    """Rank-pooling weights alpha_1..alpha_H (oldest first) as float64."""
    if h < 1:
        raise ValueError("H must be >= 1")
    hh = harmonic(h)
    return np.array(
        [2.0 * (h - t + 1) - (h + 1) * (hh - harmonic(t - 1)) for t in range(1, h + 1)],
        dtype=np.float64,
    )


def alphas_f32(h: int) -> np.ndarray:
    return alphas(h).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# numpy
# ----------------------------------------------------------------------------------------------


def rho_np(frames: np.ndarray, axis: int = 0) -> np.ndarray:
    """Un-normalised dynamic image of ``frames`` along ``axis`` (oldest first), float32:
    sum_{t<H} alpha_t (I_t - I_H), accumulated in float32, t ascending."""
    frames = np.asarray(frames, dtype=np.float32)
    frames = np.moveaxis(frames, axis, 0)
    a = alphas_f32(frames.shape[0])
    ref = frames[-1]
    out = np.zeros(frames.shape[1:], dtype=np.float32)
    for t in range(frames.shape[0] - 1):
        out += a[t] * (frames[t] - ref)
    return out


def normalise_np(d: np.ndarray, n_lead: int = 0) -> np.ndarray:
    """Min-max normalise; the first ``n_lead`` axes are batch axes (each item normalised alone)."""
    d = np.asarray(d, dtype=np.float32)
    red = tuple(range(n_lead, d.ndim))
    mn = d.min(axis=red, keepdims=True)
    mx = d.max(axis=red, keepdims=True)
    return ((d - mn) / (mx - mn + np.float32(EPS))).astype(np.float32)


def dynamic_image_np(frames: np.ndarray) -> np.ndarray:
    """Normalised dynamic image of a sequence ``frames`` [H, ...] (oldest first)."""
    return normalise_np(rho_np(frames, axis=0))


def buffer_indices(t_len: int, k: int = K_DEFAULT) -> np.ndarray:
    """[T, K] frame indices of the K-frame buffer at every step, left-padded with frame 0."""
    t = np.arange(t_len)[:, None]
    j = np.arange(k)[None, :] - (k - 1)
    return np.maximum(t + j, 0)


def episode_dyn_np(frames_u8: np.ndarray, k: int = K_DEFAULT) -> np.ndarray:
    """Normalised dynamic images of the K-buffer at every step of an episode.

    ``frames_u8``: [T, 3, R, R] uint8 (or float in [0, 1]). Returns [T, 3, R, R] float32.
    Vectorised over the episode (one pass per buffer slot).
    """
    f = _to_unit_float(frames_u8)
    idx = buffer_indices(f.shape[0], k)
    a = alphas_f32(k)
    d = np.zeros(f.shape, dtype=np.float32)
    for j in range(k - 1):  # idx[:, k-1] is t itself, the newest frame
        d += a[j] * (f[idx[:, j]] - f)
    return normalise_np(d, n_lead=1)


def episode_diff_np(frames_u8: np.ndarray, target_index: int = -1,
                    target_u8: np.ndarray | None = None) -> np.ndarray:
    """Normalised rho(I_t, I_T) at every step, I_T = ``target_u8`` ([3, R, R]) if given, else
    frame ``target_index`` (default the last)."""
    f = _to_unit_float(frames_u8)
    tgt = f[target_index] if target_u8 is None else _to_unit_float(target_u8)
    a = alphas_f32(2)
    d = np.zeros(f.shape, dtype=np.float32)
    d += a[0] * (f - tgt[None])
    return normalise_np(d, n_lead=1)


def _to_unit_float(x: np.ndarray) -> np.ndarray:
    if x.dtype == np.uint8:
        return x.astype(np.float32) / np.float32(255.0)
    return np.asarray(x, dtype=np.float32)


# ----------------------------------------------------------------------------------------------
# torch (batched)
# ----------------------------------------------------------------------------------------------


def dynamic_image_torch(frames, normalise: bool = True):
    """Batched dynamic image. ``frames``: [B, H, C, Hh, W] float in [0, 1] (oldest first).

    Returns [B, C, Hh, W] float32, each item min-max normalised over its C*Hh*W values.
    """
    import torch

    frames = frames.to(torch.float32)
    h = frames.shape[1]
    a = torch.from_numpy(alphas_f32(h)).to(frames.device)
    ref = frames[:, h - 1]
    d = torch.zeros_like(ref)
    for t in range(h - 1):
        d = d + a[t] * (frames[:, t] - ref)
    if not normalise:
        return d
    return normalise_torch(d)


def normalise_torch(d):
    flat = d.reshape(d.shape[0], -1)
    mn = flat.min(dim=1).values.view(-1, *([1] * (d.ndim - 1)))
    mx = flat.max(dim=1).values.view(-1, *([1] * (d.ndim - 1)))
    return (d - mn) / (mx - mn + EPS)


def u8_to_unit_torch(x):
    """uint8 tensor -> float32 in [0, 1] (same rounding as numpy: x / 255 in float32)."""
    import torch

    return x.to(torch.float32) / 255.0
