"""An exponential moving average of the weights during training (``train --ema DECAY``).

Behaviour cloning is scored in closed loop, where small weight changes move the success rate a
lot: neighbouring checkpoints of one run push 66 and 81 % of the same validation tasks
(docs/experiments.md, "An eighth push stage"). Averaging the weights over the last ~1 / (1 -
DECAY) steps smooths that step-to-step noise; robomimic and Diffusion Policy evaluate their
policies from such an average (Polyak & Juditsky 1992 for the idea). The average is a second
copy of the weights, updated after every optimiser step as

    ema <- decay * ema + (1 - decay) * w

and started from the weights the run starts from, with no warm-up: after N steps those keep a
share of DECAY^N (0.9998: 37 % at step 5000, 5 % at 15000, 2 % at 20000). That suits the
warm-started runs this project trains, whose start is a trained model; in a run from scratch
the early averages still hold much of the random initialisation. Buffers (the auxiliary
frame's centre and scale) are copied, not averaged. The raw weights still train and are what
``last.pt``, ``best.pt`` and ``step_N.pt`` hold; the average goes to ``ema_last.pt`` and
``ema_step_N.pt``, checkpoints of the same form with ``"ema": DECAY`` set, so export (which
writes ``geeco.ema`` into the ONNX metadata) and closed-loop selection take them like any other.
"""

from __future__ import annotations

import torch


class WeightEMA:
    """The moving average of one model's parameters (float tensors, same shapes and layout)."""

    def __init__(self, model: torch.nn.Module, decay: float):
        if not 0.0 < decay < 1.0:
            raise ValueError(f"EMA decay {decay} must lie in (0, 1)")
        self.decay = decay
        self.avg = {k: v.detach().clone() for k, v in model.state_dict().items()}
        self._params = dict(model.named_parameters())

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """One step of the average, after the optimiser's step."""
        for k, v in model.state_dict().items():
            if k in self._params:
                self.avg[k].lerp_(v.detach(), 1.0 - self.decay)
            else:
                self.avg[k].copy_(v)

    def state_dict(self) -> dict:
        """The averaged weights, loadable by ``model.load_state_dict``."""
        return self.avg

    def load_state_dict(self, avg: dict) -> None:
        missing = set(self.avg) ^ set(avg)
        if missing:
            raise ValueError(f"EMA state does not match the model: {sorted(missing)}")
        for k, v in avg.items():
            self.avg[k].copy_(v)
