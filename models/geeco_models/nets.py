"""GEECO-F, GEECO-D, GEECO-R and E2EVMC (docs/network.md; the paper's §III and appendix A-C).

Encoder (psi_OBS, psi_DYN, psi_DIFF; same shape, weights not shared)
--------------------------------------------------------------------
The paper's table: conv1 stride 1, conv2..conv8 stride 2, filters 32, 48, 64, 128, 192, 256, 256,
256, kernel 3, ReLU, TF "SAME" padding; 256 px in, 2 x 2 x 256 out.

At a resolution R the encoder keeps conv1 (stride 1) followed by the first n stride-2 layers of
the table, n = the number of ceil-halvings that take R down to 2:

    R = 256: 8 layers, strides 1,2,2,2,2,2,2,2, filters 32,48,64,128,192,256,256,256 -> 2x2x256
    R = 128: 7 layers, strides 1,2,2,2,2,2,2,   filters 32,48,64,128,192,256,256     -> 2x2x256
    R =  64: 6 layers, strides 1,2,2,2,2,2,     filters 32,48,64,128,192,256         -> 2x2x256
    R =  32: 5 layers, strides 1,2,2,2,2,       filters 32,48,64,128,192             -> 2x2x192
    R =  16: 4 layers, strides 1,2,2,2,         filters 32,48,64,128                 -> 2x2x128

i.e. "drop stride-2 layers" drops them from the end of the table, so that for R >= 64 the output
is 2 x 2 x 256 exactly as in the paper. TF SAME padding: out = ceil(in / s), total padding
max((out - 1) s + 3 - in, 0), the smaller half before: stride 1 pads (1, 1); stride 2 on an even
size pads (0 before, 1 after); on an odd size (1, 1). ``width`` multiplies every filter count
(tiny test models use width 1/16).

Unshuffle (ours, not the paper's): with ``unshuffle`` f > 1 the encoder first rearranges each
f x f block of pixels into channels (space-to-depth, torch's pixel_unshuffle), so a res-px image
becomes a (res / f)-px grid of 3 f^2 channels and the layers above are those of res / f. A 128 px
network with f = 2 thus has the 64 px network's shape but for conv1's input channels, and starts
from a trained 64 px network exactly (``lift_unshuffle``): the finer pixels reach conv1 while
everything above it runs at the 64 px cost (docs/network.md, "Resolution").

Images enter the encoders in [0, 1] (contracts §2); the encoder maps them to [-1, 1] first.

State and decoder
-----------------
* GEECO-F: s_t = psi_OBS(I_t) ++ psi_DYN(rho(I_{t-K+1..t})) ++ tile(x_t) ++ psi_DIFF(rho(I_t, I_T))
  (channel concatenation, 2 x 2 x 775 = 3100 values at full width); one LSTM step per window.
* GEECO-D: s_t = psi_OBS(I_t) ++ tile(x_t) ++ psi_DIFF(rho(I_t, I_T)); one LSTM step per window
  (this is the contracts §2 signature, `obs`, `diff`, `joints`; the paper's appendix also steps
  -D over the K frames, the contract does not).
* GEECO-R: per frame j of the buffer, s_j = psi_OBS(I_j) ++ tile(x_j) ++ (psi_OBS(I_T) - psi_OBS(I_j));
  the LSTM steps over the K frames, the command is decoded after the K-th.
* E2EVMC: per frame j, s_j = psi(I_j) ++ tile(x_j); LSTM over the K frames, no target image.

LSTM (explicit h, c; gate order i, f, g, o as torch.nn.LSTMCell), FC(hidden) + ReLU, four linear
heads: dee (3), grip_logits (3; 0 close, 1 no-op, 2 open = g + 1), aux_ee (3), aux_obj (3).

Aux targets are trained in a normalised frame: q_n = (q_world - AUX_CENTRE) / AUX_SCALE with
AUX_CENTRE = the centre of the table top (1.40, 0.75, 0.2835) and AUX_SCALE = 0.25 m, so that they
are O(1) like the commands. The exported ONNX graph undoes this (aux = q_n * scale + centre), so
its aux outputs are world coordinates in metres (metadata ``geeco.aux_frame = world``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

VARIANTS = ("geeco-f", "geeco-d", "geeco-r", "e2evmc")
FILTERS = (32, 48, 64, 128, 192, 256, 256, 256)
N_JOINTS = 7
K_DEFAULT = 4
# table-top centre (docs/scene.md, Scene: table body (1.40, 0.75), surface z = 0.2835), 25 cm scale
AUX_CENTRE = (1.40, 0.75, 0.2835)
AUX_SCALE = 0.25


# The LSTM state's channel blocks per variant, in the order states() concatenates them
# ("target_minus_obs" is GEECO-R's psi_OBS(I_T) - psi_OBS(I_j); the others name their encoder's
# output, or the tiled joints).
STATE_BLOCKS = {
    "geeco-f": ("obs", "dyn", "joints", "diff"),
    "geeco-d": ("obs", "joints", "diff"),
    "geeco-r": ("obs", "joints", "target_minus_obs"),
    "e2evmc": ("obs", "joints"),
}


def _block_channels(block: str, enc_channels: int) -> int:
    return N_JOINTS if block == "joints" else enc_channels


def state_columns(variant: str, enc_channels: int) -> dict[str, torch.Tensor]:
    """Each state block's columns in the flattened LSTM input. The state is [C, 2, 2] flattened
    channel-major, so channel c holds columns 4c .. 4c + 3."""
    cols, c0 = {}, 0
    for b in STATE_BLOCKS[variant]:
        n = _block_channels(b, enc_channels)
        cols[b] = torch.arange(4 * c0, 4 * (c0 + n))
        c0 += n
    return cols


@dataclass
class NetConfig:
    variant: str = "geeco-f"
    res: int = 64
    width: float = 1.0
    hidden: int = 128
    k: int = K_DEFAULT
    unshuffle: int = 1  # space-to-depth factor before conv1 (module docstring)
    aux_centre: tuple = field(default_factory=lambda: AUX_CENTRE)
    aux_scale: float = AUX_SCALE

    def to_dict(self):
        d = asdict(self)
        d["aux_centre"] = list(self.aux_centre)
        return d

    @staticmethod
    def from_dict(d):
        d = dict(d)
        d["aux_centre"] = tuple(d.get("aux_centre", AUX_CENTRE))
        return NetConfig(**d)


def tf_same_pads(size: int, stride: int, kernel: int = 3):
    out = -(-size // stride)
    total = max((out - 1) * stride + kernel - size, 0)
    before = total // 2
    return before, total - before, out


def encoder_plan(res: int, width: float = 1.0):
    """[(in_size, filters, stride, pad_before, pad_after, out_size)] for one encoder."""
    n2 = 0
    s = res
    while s > 2:
        s = -(-s // 2)
        n2 += 1
    if s != 2:
        raise ValueError(f"resolution {res} does not reduce to 2 x 2")
    if n2 > len(FILTERS) - 1:
        raise ValueError(f"resolution {res} needs {n2 + 1} conv layers, the table has {len(FILTERS)}")
    plan = []
    size = res
    for i in range(n2 + 1):
        stride = 1 if i == 0 else 2
        b, a, out = tf_same_pads(size, stride)
        plan.append((size, max(1, int(round(FILTERS[i] * width))), stride, b, a, out))
        size = out
    assert size == 2
    return plan


class SameConv(nn.Module):
    """3x3 conv + ReLU with TF-SAME padding for a known input size."""

    def __init__(self, cin, cout, stride, pad_before, pad_after):
        super().__init__()
        self.sym = pad_before == pad_after
        self.pads = (pad_before, pad_after, pad_before, pad_after)  # F.pad: (left, right, top, bottom)
        self.conv = nn.Conv2d(cin, cout, 3, stride=stride, padding=pad_before if self.sym else 0)

    def forward(self, x):
        if not self.sym:
            x = F.pad(x, self.pads)
        return F.relu(self.conv(x))


def grid_res(res: int, unshuffle: int) -> int:
    """The size conv1 sees: ``res`` px after an ``unshuffle`` x ``unshuffle`` space-to-depth."""
    if unshuffle < 1 or res % unshuffle:
        raise ValueError(f"unshuffle {unshuffle} does not divide the resolution {res}")
    return res // unshuffle


class Encoder(nn.Module):
    def __init__(self, res: int, width: float = 1.0, unshuffle: int = 1):
        super().__init__()
        self.unshuffle = unshuffle
        self.plan = encoder_plan(grid_res(res, unshuffle), width)
        layers = []
        c = 3 * unshuffle * unshuffle
        for (_, f, s, b, a, _) in self.plan:
            layers.append(SameConv(c, f, s, b, a))
            c = f
        self.layers = nn.Sequential(*layers)
        self.out_channels = c

    def forward(self, x):  # x in [0, 1], [N, 3, R, R] -> [N, C, 2, 2]
        x = x * 2.0 - 1.0
        f = self.unshuffle
        if f > 1:  # reshape + transpose (pixel_unshuffle's channel order): plain ops for tract
            n, c, h, w = x.shape
            x = x.reshape(n, c, h // f, f, w // f, f).permute(0, 1, 3, 5, 2, 4)
            x = x.reshape(n, c * f * f, h // f, w // f)
        return self.layers(x)


class LSTMCellExplicit(nn.Module):
    """LSTM cell with the gate algebra of torch.nn.LSTMCell, written out so that the ONNX graph is
    plain MatMul/Add/Sigmoid/Tanh/Mul (what tract runs best). The input projection can be applied
    to a whole sequence at once (``project``)."""

    def __init__(self, n_in: int, hidden: int):
        super().__init__()
        self.hidden = hidden
        self.ih = nn.Linear(n_in, 4 * hidden)
        self.hh = nn.Linear(hidden, 4 * hidden, bias=False)
        bound = 1.0 / math.sqrt(hidden)
        for p in (self.ih.weight, self.ih.bias, self.hh.weight):
            nn.init.uniform_(p, -bound, bound)
        with torch.no_grad():  # forget-gate bias 1: remember by default
            self.ih.bias[hidden:2 * hidden].add_(1.0)

    def project(self, x):
        return self.ih(x)

    def step(self, xp, h, c):
        g = xp + self.hh(h)
        n = self.hidden  # slices, not chunk: Split changed in opset 18 and does not down-convert
        i, f, gg, o = g[:, :n], g[:, n:2 * n], g[:, 2 * n:3 * n], g[:, 3 * n:]
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(gg)
        h = torch.sigmoid(o) * torch.tanh(c)
        return h, c


class GeecoNet(nn.Module):
    """All four variants. ``forward`` runs a batch of B sequences of L consecutive windows.

    Inputs (dict of tensors, B x L leading axes):
      geeco-f: obs, dyn, diff [B,L,3,R,R]; joints [B,L,7]
      geeco-d: obs, diff [B,L,3,R,R]; joints [B,L,7]
      geeco-r: frames [B,L,K,3,R,R]; target [B,L,3,R,R]; joints_seq [B,L,K,7]
      e2evmc:  frames [B,L,K,3,R,R]; joints_seq [B,L,K,7]
    h, c: [B, hidden] state before the first window; reset: optional [B, L] float (1 = zero the
    state before this window, i.e. it is the first window of an episode).
    Returns dict dee, grip_logits, aux_ee, aux_obj [B,L,3] (aux in the normalised frame) and the
    final h, c.
    """

    def __init__(self, cfg: NetConfig):
        super().__init__()
        if cfg.variant not in VARIANTS:
            raise ValueError(f"unknown variant {cfg.variant!r}; one of {VARIANTS}")
        self.cfg = cfg
        v = cfg.variant
        blocks = STATE_BLOCKS[v]
        enc = lambda: Encoder(cfg.res, cfg.width, cfg.unshuffle)
        self.enc_obs = enc()
        if "dyn" in blocks:
            self.enc_dyn = enc()
        if "diff" in blocks:
            self.enc_diff = enc()
        self.enc_channels = self.enc_obs.out_channels
        ch = sum(_block_channels(b, self.enc_channels) for b in blocks)
        self.state_channels = ch
        self.state_size = ch * 4
        self.per_frame = v in ("geeco-r", "e2evmc")
        self.cell = LSTMCellExplicit(self.state_size, cfg.hidden)
        self.fc = nn.Linear(cfg.hidden, cfg.hidden)
        self.head_dee = nn.Linear(cfg.hidden, 3)
        self.head_grip = nn.Linear(cfg.hidden, 3)
        self.head_aux_ee = nn.Linear(cfg.hidden, 3)
        self.head_aux_obj = nn.Linear(cfg.hidden, 3)
        self.register_buffer("aux_centre", torch.tensor(cfg.aux_centre, dtype=torch.float32))
        self.register_buffer("aux_scale", torch.tensor(float(cfg.aux_scale), dtype=torch.float32))

    @property
    def input_names(self):
        return {
            "geeco-f": ("obs", "dyn", "diff", "joints"),
            "geeco-d": ("obs", "diff", "joints"),
            "geeco-r": ("frames", "target", "joints_seq"),
            "e2evmc": ("frames", "joints_seq"),
        }[self.cfg.variant]

    @staticmethod
    def _tile(j):  # [N, 7] -> [N, 7, 2, 2]
        return j[:, :, None, None].expand(-1, -1, 2, 2)

    def states(self, inp):
        """Per-window LSTM inputs: [B, L, S, state_size] with S = 1 (F, D) or K (R, E2EVMC)."""
        v = self.cfg.variant
        if not self.per_frame:
            b, l = inp["obs"].shape[:2]
            fl = lambda x: x.reshape(b * l, *x.shape[2:])
            parts = [self.enc_obs(fl(inp["obs"]))]
            if v == "geeco-f":
                parts.append(self.enc_dyn(fl(inp["dyn"])))
            parts.append(self._tile(fl(inp["joints"])))
            parts.append(self.enc_diff(fl(inp["diff"])))
            s = torch.cat(parts, dim=1)
            return s.reshape(b, l, 1, self.state_size)
        fr = inp["frames"]
        b, l, k = fr.shape[:3]
        r = self.cfg.res
        e = self.enc_obs(fr.reshape(b * l * k, 3, r, r))  # [BLK, C, 2, 2]
        js = self._tile(inp["joints_seq"].reshape(b * l * k, N_JOINTS))
        if v == "geeco-r":
            et = self.enc_obs(inp["target"].reshape(b * l, 3, r, r))
            et = et[:, None].expand(-1, k, -1, -1, -1).reshape(e.shape)
            s = torch.cat([e, js, et - e], dim=1)
        else:
            s = torch.cat([e, js], dim=1)
        return s.reshape(b, l, k, self.state_size)

    def decode(self, h):
        z = F.relu(self.fc(h))
        return self.head_dee(z), self.head_grip(z), self.head_aux_ee(z), self.head_aux_obj(z)

    def forward(self, inp, h, c, reset=None):
        s = self.states(inp)
        b, l, n_sub = s.shape[:3]
        xp = self.cell.project(s)  # one matmul for the whole chunk
        outs = []
        for t in range(l):
            if reset is not None:
                keep = (1.0 - reset[:, t]).unsqueeze(1)
                h = h * keep
                c = c * keep
            for j in range(n_sub):  # slice + reshape (no Gather in the exported graph)
                h, c = self.cell.step(xp[:, t:t + 1, j:j + 1].reshape(b, -1), h, c)
            outs.append(h)
        hs = torch.stack(outs, dim=1)  # [B, L, hidden]
        dee, grip, aee, aobj = self.decode(hs)
        return {"dee": dee, "grip_logits": grip, "aux_ee": aee, "aux_obj": aobj}, h, c

    def aux_to_world(self, a):
        return a * self.aux_scale + self.aux_centre

    def zero_state(self, b, device=None):
        z = torch.zeros(b, self.cfg.hidden, device=device)
        return z, z.clone()


def transfer_weights(src: dict, src_variant: str, dst: GeecoNet) -> tuple[dict, list[str]]:
    """``dst``'s state dict with every weight that a ``src_variant`` network of the same size has
    in common with it taken from ``src``: the same-named tensors of the same shape (encoders,
    LSTM recurrence and bias, decoder, heads, aux frame) and the LSTM input columns of the state
    blocks both variants share (e.g. GEECO-F -> GEECO-D keeps everything but psi_DYN and its
    columns). Returns the state dict and the names of the tensors left as ``dst`` initialised
    them (a block only ``dst`` has keeps its fresh input columns)."""
    out = dst.state_dict()
    fresh = []
    ih = "cell.ih.weight"
    for name, t in out.items():
        if name == ih:
            continue
        if name in src and src[name].shape == t.shape:
            out[name] = src[name].clone()
        else:
            fresh.append(name)
    ce = dst.enc_channels
    theirs, ours = state_columns(src_variant, ce), state_columns(dst.cfg.variant, ce)
    w = out[ih].clone()
    if src[ih].shape[0] != w.shape[0] or src[ih].shape[1] != sum(len(c) for c in theirs.values()):
        raise ValueError(f"{ih}: {tuple(src[ih].shape)} is not a {src_variant} LSTM input of "
                         f"{ce}-channel encoders and hidden {dst.cfg.hidden}")
    for block, cols in ours.items():
        if block in theirs:
            w[:, cols] = src[ih][:, theirs[block]]
        else:
            fresh.append(f"{ih}[{block}]")
    out[ih] = w
    return out, fresh


FIRST_CONV = ".layers.0.conv.weight"  # each encoder's conv1, e.g. enc_obs.layers.0.conv.weight


def lift_unshuffle(src: dict, factor: int) -> dict:
    """A state dict of an ``unshuffle`` 1 network as one of ``unshuffle`` = ``factor`` at
    ``factor`` times its resolution that computes the same function of the block-averaged image:
    each conv1 weight of input channel c is spread, divided by factor^2, over the factor^2
    channels that space-to-depth makes of c (conv1 is linear, so conv1'(unshuffle(x)) =
    conv1(avgpool(x)); padding stays zero in both). Everything else is shared unchanged."""
    out = {}
    for name, t in src.items():
        if name.endswith(FIRST_CONV) and factor > 1:
            t = t.repeat_interleave(factor * factor, dim=1) / (factor * factor)
        out[name] = t.clone()
    return out


def build(cfg: NetConfig | dict | None = None, **kw) -> GeecoNet:
    if isinstance(cfg, dict):
        cfg = NetConfig.from_dict(cfg)
    cfg = cfg or NetConfig()
    for k_, v_ in kw.items():
        setattr(cfg, k_, v_)
    return GeecoNet(cfg)


def loss_fn(out, tgt, lam: float):
    """MSE(dee) + CE(grip) + lam * (MSE(aux_ee) + MSE(aux_obj)), means over windows (and xyz).

    ``tgt``: dee [B,L,3], grip [B,L] (class g + 1), aux_ee / aux_obj [B,L,3] normalised;
    optional ``mask`` [B,L] (1 = count this window).
    """
    mask = tgt.get("mask")
    if mask is None:
        l_dee = F.mse_loss(out["dee"], tgt["dee"])
        l_grip = F.cross_entropy(out["grip_logits"].reshape(-1, 3), tgt["grip"].reshape(-1))
        l_ee = F.mse_loss(out["aux_ee"], tgt["aux_ee"])
        l_obj = F.mse_loss(out["aux_obj"], tgt["aux_obj"])
    else:
        m = mask.reshape(-1).float()
        n = m.sum().clamp_min(1.0)
        sq = lambda a, b_: ((a - b_) ** 2).mean(-1).reshape(-1)
        l_dee = (sq(out["dee"], tgt["dee"]) * m).sum() / n
        ce = F.cross_entropy(out["grip_logits"].reshape(-1, 3), tgt["grip"].reshape(-1), reduction="none")
        l_grip = (ce * m).sum() / n
        l_ee = (sq(out["aux_ee"], tgt["aux_ee"]) * m).sum() / n
        l_obj = (sq(out["aux_obj"], tgt["aux_obj"]) * m).sum() / n
    total = l_dee + l_grip + lam * (l_ee + l_obj)
    return total, {"dee": l_dee.detach(), "grip": l_grip.detach(), "aux_ee": l_ee.detach(),
                   "aux_obj": l_obj.detach()}


def count_params(m: nn.Module) -> int:
    return sum(p.numel() for p in m.parameters())
