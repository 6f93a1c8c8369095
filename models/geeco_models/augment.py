"""Random-shift image augmentation for training (``train --shift N``).

The random shift of DrQ (Yarats, Kostrikov & Fergus 2021) and the crop augmentation that
robomimic (Mandlekar et al. 2021) found to matter for image-based behaviour cloning: every image
of a window is translated by a whole number of pixels, at most N each way, borders filled by
replicating the edge. Here the offset is drawn per training stream when the stream starts an
episode and held for the whole episode, as if the camera stood a little elsewhere for that
demonstration: the LSTM sees a steady view, not one that jumps every step.

All image inputs of a window (the frame, the target, the frame buffer and both dynamic images)
move by the same offset, so what the command depends on (the gripper relative to the cube, the
cube relative to its pad) stays as it was. A dynamic image is a per-pixel weighted sum of frames,
so shifting it equals building it from shifted frames, padding included (up to its min-max
normalisation, which a pixel cut off at the border can move), and the precomputed dynamic images
need not be built again. The auxiliary pose targets are world coordinates and are left as they
are. Inference never shifts.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

# the image inputs of DemoDataset.gather, by variant; joints are not images
IMAGE_KEYS = ("obs", "dyn", "diff", "frames", "target")


def shift_images(inp: dict, offsets: np.ndarray, max_px: int) -> dict:
    """``inp`` with every image tensor ``[*lead, ..., H, W]`` translated by ``offsets
    [*lead, 2]`` (dy, dx in pixels, |d| <= max_px; content moves by +d)."""
    if max_px == 0:
        return inp
    out = dict(inp)
    for k in IMAGE_KEYS:
        if k not in inp:
            continue
        x = inp[k]
        lead = offsets.shape[:-1]
        h, w = x.shape[-2:]
        flat = x.reshape(int(np.prod(lead)), -1, h, w)
        padded = F.pad(flat, (max_px, max_px, max_px, max_px), mode="replicate")
        shifted = torch.empty_like(flat)
        for i, (dy, dx) in enumerate(offsets.reshape(-1, 2)):
            y0, x0 = max_px - int(dy), max_px - int(dx)
            shifted[i] = padded[i, :, y0:y0 + h, x0:x0 + w]
        out[k] = shifted.reshape(x.shape)
    return out


class EpisodeShift:
    """One offset per training stream, drawn anew at each episode start (``reset``)."""

    def __init__(self, n_streams: int, max_px: int, seed: int):
        if max_px < 0:
            raise ValueError(f"--shift {max_px}: must be >= 0 pixels")
        self.max_px = max_px
        self.rng = np.random.default_rng(seed)
        self.off = self._draw(n_streams)

    def _draw(self, n: int) -> np.ndarray:
        return self.rng.integers(-self.max_px, self.max_px + 1, size=(n, 2))

    def offsets(self, reset: np.ndarray) -> np.ndarray:
        """Offsets ``[B, L, 2]`` for a chunk whose ``reset [B, L]`` marks episode starts."""
        out = np.empty(reset.shape + (2,), dtype=np.int64)
        for j in range(reset.shape[1]):
            new = reset[:, j] > 0
            if new.any():
                self.off[new] = self._draw(int(new.sum()))
            out[:, j] = self.off
        return out

    def state_dict(self) -> dict:
        return {"off": self.off.tolist(), "rng": self.rng.bit_generator.state}

    def load_state_dict(self, s: dict):
        self.off = np.array(s["off"], dtype=np.int64)
        self.rng.bit_generator.state = s["rng"]
