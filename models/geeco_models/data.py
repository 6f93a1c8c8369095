"""Loader for the recorder's demonstration format (docs/contracts.md §1).

Reading
-------
``DemoDataset(dir, split)`` reads ``meta.json``, and for every episode of the split reads the file
once, checks its size against ``bytes`` and its SHA-256 against ``sha256``, parses it as
safetensors and checks tensor names, dtypes and shapes. An episode that fails any check is
reported (``logging.warning`` and ``dataset.skipped``) and skipped, never read silently.
``finished_only`` also leaves out (``dataset.unfinished``) every episode whose expert still moves
the end effector at its last step: its last frame, the training target, shows a task not yet
ended, where every evaluation target shows a finished one (``train --finished-only``). An
on-policy episode carries the target it was given and is always kept.

All episodes of a split are concatenated into flat arrays indexed by a global step index
(``start[e] + t``): uint8 frames as [N, 3, R, R] (transposed once from the file's HWC), joints,
commands and labels. Per episode and once, the dynamic images the variant needs are precomputed
with the vectorised numpy code of ``dynimg`` (``dyn`` = rho of the left-padded K-buffer at every
step, ``diff`` = rho(I_t, I_T) with I_T the episode's last frame), as float32 so that training sees
bit-for-bit the function the runtime computes. When they would not fit the memory budget
(``precompute="auto"``), they are computed per batch from the uint8 frames with the batched torch
version instead (same function, tested equal).

Windows
-------
The window of step t (t = 0 .. T-1) of an episode is what the runtime sees before its t-th
command: the K = 4 buffer holds frames max(0, t-3) .. t (left-padded with copies of the first
frame), joints likewise; obs = I_t; the target image is the demonstration's last frame
I_T = I_{T-1}; labels are the expert's command at t (dee clipped to [-1, 1] as the simulator clips
it; grip class g + 1: 0 close, 1 no-op, 2 open), and ee / obj positions at t (normalised, see
nets.AUX_CENTRE). Unlike the paper's windows (which start at t = K-1), the first K-1 padded
windows are included, because the controller has to act at those steps too.

Sequences for the LSTM: streams of consecutive windows with the state carried
--------------------------------------------------------------------------------
``StreamBatcher`` keeps B streams. Each stream walks through one episode window after window; a
training batch is the next ``seq_len`` windows of every stream ([B, L]); the LSTM state (h, c) at
the end of a batch is detached and carried into the next batch of the same stream; when a stream
reaches the end of its episode it takes the next episode of the (per-epoch shuffled,
DistributedSampler-sharded) order and its state is zeroed (``reset`` flag) at that window. Why:

* the runtime runs the LSTM from a zero state at the start of a task and carries it over every
  step of the episode, so the state the network sees in training has the same distribution as at
  run time (training each window from a zero state would not);
* whole-episode BPTT (B x 100 windows per step) costs 100x more per gradient step; on these 2 CPU
  cores that is ~20 s per step. Chunks keep the paper's batch of 32 windows per step (B = 32,
  L = 1) with 32 different episodes in every batch, and ``--seq-len`` raises the truncated-BPTT
  length where compute allows (L = T with aligned streams is whole-episode training);
* the streams start at random offsets of their first episode (their state warmed up by a no-grad
  pass over the preceding windows, see train.py) so that a batch mixes all phases of the task.

Validation runs whole episodes from a zero state (as the runtime does), in time chunks with the
state carried.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import dataclass

import numpy as np

from . import dynimg
from .nets import AUX_CENTRE, AUX_SCALE, N_JOINTS

log = logging.getLogger("geeco_models.data")

SPEC = {  # name -> (dtype, trailing shape given R)
    "rgb": (np.uint8, lambda r: (r, r, 3)),
    "joints": (np.float32, lambda r: (N_JOINTS,)),
    "cmd": (np.float32, lambda r: (4,)),
    "grip_class": (np.int64, lambda r: ()),
    "ee": (np.float32, lambda r: (3,)),
    "obj": (np.float32, lambda r: (3,)),
    "goal": (np.float32, lambda r: (3,)),
    "finger": (np.float32, lambda r: (2,)),
}

NEEDS = {"geeco-f": ("dyn", "diff"), "geeco-d": ("diff",), "geeco-r": (), "e2evmc": ()}


#: Frames per second of a recording whose meta.json has no ``fps`` (written before the key
#: existed; every recording so far is one frame per 40 ms control step).
DEFAULT_FPS = 25


class CorruptEpisode(Exception):
    pass


def meta_fps(meta: dict) -> int:
    """The dataset's frame rate: ``meta.json``'s ``fps``, 25 where an older file has none."""
    return int(meta.get("fps", DEFAULT_FPS))


def load_meta(root: str) -> dict:
    with open(os.path.join(root, "meta.json")) as f:
        meta = json.load(f)
    if meta.get("format") != "geeco-demos":
        raise ValueError(f"{root}/meta.json: format {meta.get('format')!r} is not 'geeco-demos'")
    if int(meta.get("version", 0)) != 1:
        raise ValueError(f"{root}/meta.json: unsupported version {meta.get('version')!r}")
    steps = meta.get("steps")
    if not isinstance(steps, int) or steps < 2:
        raise ValueError(f"{root}/meta.json: steps is {steps!r}, expected the episode length "
                         "(an integer >= 2)")
    # Each episode once, at the one file name its index has (the rules of hil_sim's reader):
    # no entry may point at another episode's file or outside the folder.
    seen = set()
    for e in meta.get("episodes", []):
        if e["index"] in seen:
            raise ValueError(f"{root}/meta.json: episode {e['index']} is listed twice")
        seen.add(e["index"])
        want = f"episodes/ep_{e['index']:06d}.safetensors"
        if e["file"] != want:
            raise ValueError(f"{root}/meta.json: episode {e['index']} names the file "
                             f"{e['file']!r}, expected {want!r}")
    return meta


def as_roots(root) -> list[str]:
    """One dataset folder or several, as a list."""
    return [os.fspath(root)] if isinstance(root, (str, os.PathLike)) else [os.fspath(r) for r in root]


def view_of(meta: dict) -> str:
    """The camera view a dataset's frames show (``hil_sim record --view``): ``meta.json``'s
    ``view``, absent for the paper's camera."""
    return meta.get("view", "paper")


def load_metas(roots) -> list[dict]:
    """meta.json of each folder, checked to be recorded alike (scenario, resolution, episode
    length, camera view), so that their episodes can train one network as one dataset."""
    roots = as_roots(roots)
    if not roots:
        raise ValueError("no dataset folder given")
    metas = [load_meta(r) for r in roots]

    def alike(m):
        return {"scenario": m.get("scenario"), "res": m.get("res"), "steps": m.get("steps"),
                "view": view_of(m)}

    for r, m in zip(roots[1:], metas[1:]):
        if alike(m) != alike(metas[0]):
            raise ValueError(f"{r}/meta.json: {alike(m)} differs from "
                             f"{roots[0]}/meta.json: {alike(metas[0])}; "
                             "only folders recorded alike train together")
    return metas


def dataset_id(root, meta: dict | None = None) -> str:
    """Short identifier of a dataset: folder name, scenario, res, episodes, hash of meta.json;
    for several folders, their identifiers joined by '+'."""
    roots = as_roots(root)
    if len(roots) > 1:
        return "+".join(dataset_id(r) for r in roots)
    root = roots[0]
    meta = meta or load_meta(root)
    with open(os.path.join(root, "meta.json"), "rb") as f:
        h = hashlib.sha256(f.read()).hexdigest()[:12]
    return (f"{os.path.basename(os.path.normpath(root))}:{meta.get('scenario', '?')}:"
            f"r{meta.get('res', '?')}:n{len(meta.get('episodes', []))}:{h}")


def header_scenario(raw: bytes) -> str | None:
    """The scenario an episode file's header names, if any (``geeco_episode`` JSON, or an older
    file's ``scenario`` key)."""
    try:
        n = int.from_bytes(raw[:8], "little")
        meta = json.loads(raw[8:8 + n]).get("__metadata__") or {}
        if "geeco_episode" in meta:
            return json.loads(meta["geeco_episode"]).get("scenario")
        return meta.get("scenario")
    except (ValueError, AttributeError):
        return None  # a broken header fails the tensor checks with its own reason


def read_episode(root: str, entry: dict, res: int, steps: int | None = None,
                 scenario: str | None = None) -> dict:
    """Read, verify and parse one episode file. Raises CorruptEpisode with the reason."""
    from safetensors.numpy import load as st_load

    path = os.path.join(root, entry["file"])
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise CorruptEpisode(f"cannot read {path}: {e}") from e
    if "bytes" in entry and len(raw) != int(entry["bytes"]):
        raise CorruptEpisode(f"{path}: {len(raw)} bytes, meta.json says {entry['bytes']}")
    if "sha256" in entry:
        digest = hashlib.sha256(raw).hexdigest()
        if digest != entry["sha256"].lower():
            raise CorruptEpisode(f"{path}: sha256 {digest[:16]}... does not match meta.json")
    else:
        raise CorruptEpisode(f"{path}: meta.json entry has no sha256")
    found = header_scenario(raw)
    if scenario is not None and found is not None and found != scenario:
        raise CorruptEpisode(f"{path}: recorded for scenario {found!r}, meta.json says {scenario!r}")
    try:
        tensors = st_load(raw)
    except Exception as e:  # safetensors raises its own error type
        raise CorruptEpisode(f"{path}: not a valid safetensors file: {e}") from e
    t_len = None
    for name, (dt, shape_fn) in SPEC.items():
        if name not in tensors:
            raise CorruptEpisode(f"{path}: tensor {name!r} missing")
        a = tensors[name]
        if a.dtype != dt:
            raise CorruptEpisode(f"{path}: {name} has dtype {a.dtype}, expected {np.dtype(dt)}")
        if t_len is None:
            t_len = a.shape[0]
        if a.shape != (t_len, *shape_fn(res)):
            raise CorruptEpisode(f"{path}: {name} has shape {a.shape}, expected {(t_len, *shape_fn(res))}")
    if t_len < 2:
        raise CorruptEpisode(f"{path}: only {t_len} steps")
    if steps is not None and t_len != steps:
        raise CorruptEpisode(f"{path}: {t_len} steps, meta.json says {steps}")
    # target: on-policy episodes only (hil_sim collect); executed: on-policy episodes and noisy
    # expert recordings (hil_sim record --noise), absent where the label was executed as is.
    optional = {"target": (np.uint8, (res, res, 3)), "executed": (np.float32, (t_len, 4))}
    for name, (dt, shape) in optional.items():
        if name in tensors and (tensors[name].dtype != dt or tensors[name].shape != shape):
            raise CorruptEpisode(f"{path}: {name} is {tensors[name].dtype} {tensors[name].shape}, "
                                 f"expected {np.dtype(dt)} {shape}")
    for name in ("joints", "cmd", "ee", "obj", "goal", "finger"):
        if not np.all(np.isfinite(tensors[name])):
            raise CorruptEpisode(f"{path}: {name} holds NaN or inf")
    if tensors["grip_class"].min() < 0 or tensors["grip_class"].max() > 2:
        raise CorruptEpisode(f"{path}: grip_class outside 0..2")
    return tensors


def available_memory() -> int:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 4 << 30


class DemoDataset:
    """All verified episodes of one split, flat arrays + precomputed dynamic images. ``root`` is
    one dataset folder or a list of folders recorded alike (``load_metas``), read in order."""

    def __init__(self, root, split: str | None = "train", variant: str = "geeco-f",
                 k: int = dynimg.K_DEFAULT, precompute="auto", mem_fraction: float = 0.35,
                 max_episodes: int | None = None, clip_dee: bool = True,
                 aux_centre=AUX_CENTRE, aux_scale: float = AUX_SCALE,
                 finished_only: bool = False):
        roots = as_roots(root)
        metas = load_metas(roots)
        self.root = "+".join(roots)
        self.meta = metas[0]
        self.res = int(self.meta["res"])
        self.k = k
        self.variant = variant
        self.split = split
        self.skipped: list[tuple[int, str]] = []
        self.unfinished: list[int] = []  # left out by finished_only
        entries = [(r, e) for r, m in zip(roots, metas) for e in m["episodes"]
                   if split is None or e.get("split") == split]
        if max_episodes is not None:
            entries = entries[:max_episodes]
        steps = self.meta["steps"]
        t0 = time.perf_counter()
        eps = []
        self.entries = []
        # Frames go straight into one array sized for every listed episode (rows of skipped
        # ones are never written, so never take memory), each file's copy freed as it is
        # read: loading holds the frames once, so recordings up to most of the memory train.
        # An on-policy episode (hil_sim collect) carries the target image it was given as a
        # tensor of its own; those images follow the N episode frames, so frame indices of
        # windows stay 0 .. N-1.
        frames = np.empty((len(entries) * (steps + 1), 3, self.res, self.res), np.uint8)
        for r, e in entries:
            try:
                x = read_episode(r, e, self.res, steps, self.meta.get("scenario"))
            except CorruptEpisode as err:
                log.warning("skipping episode %s: %s", e.get("index"), err)
                self.skipped.append((e.get("index"), str(err)))
                continue
            if finished_only and "target" not in x and np.any(x["cmd"][-1, :3] != 0):
                self.unfinished.append(e.get("index"))
                continue
            a = len(eps) * steps
            frames[a:a + steps] = x.pop("rgb").transpose(0, 3, 1, 2)
            eps.append(x)
            self.entries.append(e)
        self.read_s = time.perf_counter() - t0
        if not eps:
            raise ValueError(f"{self.root}: no readable episode in split {split!r} "
                             f"({len(self.skipped)} skipped, {len(self.unfinished)} unfinished "
                             "left out)")
        lens = np.full(len(eps), steps, dtype=np.int64)
        self.lens = lens
        self.start = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        self.n_steps = int(lens.sum())
        # flat arrays
        own_target = [x.get("target") for x in eps]
        extra = [t for t in own_target if t is not None]
        for j, t in enumerate(extra):
            frames[self.n_steps + j] = t.transpose(2, 0, 1)
        self.frames = frames[:self.n_steps + len(extra)]  # [N+E,3,R,R] u8
        self.joints = np.concatenate([x["joints"] for x in eps]).astype(np.float32)
        cmd = np.concatenate([x["cmd"] for x in eps]).astype(np.float32)
        self.cmd = cmd
        dee = cmd[:, :3]
        self.dee = np.clip(dee, -1.0, 1.0) if clip_dee else dee.copy()
        self.grip = np.concatenate([x["grip_class"] for x in eps]).astype(np.int64)
        c = np.asarray(aux_centre, dtype=np.float32)
        s = np.float32(aux_scale)
        self.ee = np.concatenate([x["ee"] for x in eps]).astype(np.float32)
        self.obj = np.concatenate([x["obj"] for x in eps]).astype(np.float32)
        self.aux_ee = (self.ee - c) / s
        self.aux_obj = (self.obj - c) / s
        # window index tables
        ep_of = np.repeat(np.arange(len(eps)), lens)
        t_of = np.arange(self.n_steps) - self.start[ep_of]
        self.ep_of = ep_of
        self.buf_idx = self.start[ep_of][:, None] + np.maximum(
            t_of[:, None] + np.arange(k)[None] - (k - 1), 0)  # [N, K] global frame indices
        target_of_ep = self.start + lens - 1
        n_extra = 0
        for i, t in enumerate(own_target):
            if t is not None:
                target_of_ep[i] = self.n_steps + n_extra
                n_extra += 1
        self.target_of_ep = target_of_ep
        self.target_idx = target_of_ep[ep_of]  # [N]
        # dynamic images
        needs = NEEDS[variant]
        per_img = 3 * self.res * self.res * 4
        need_bytes = len(needs) * self.n_steps * per_img
        if precompute == "auto":
            precompute = need_bytes <= mem_fraction * available_memory()
        self.precomputed = bool(precompute) and bool(needs)
        self.dyn = self.diff = None
        t1 = time.perf_counter()
        if self.precomputed:
            if "dyn" in needs:
                self.dyn = np.empty((self.n_steps, *self.frames.shape[1:]), dtype=np.float32)
            if "diff" in needs:
                self.diff = np.empty((self.n_steps, *self.frames.shape[1:]), dtype=np.float32)
            for i in range(len(eps)):
                a, b = self.start[i], self.start[i] + lens[i]
                f = self.frames[a:b]
                if self.dyn is not None:
                    self.dyn[a:b] = dynimg.episode_dyn_np(f, k)
                if self.diff is not None:
                    self.diff[a:b] = dynimg.episode_diff_np(
                        f, target_u8=self.frames[self.target_of_ep[i]])
        self.precompute_s = time.perf_counter() - t1
        log.info("%s/%s: %d episodes (%d skipped, %d unfinished left out), %d windows, "
                 "read %.2fs, dynimg %.2fs (%s)",
                 self.root, split, len(eps), len(self.skipped), len(self.unfinished),
                 self.n_steps, self.read_s,
                 self.precompute_s, "precomputed" if self.precomputed else "on the fly")

    # ------------------------------------------------------------------------------------------
    @property
    def n_episodes(self) -> int:
        return len(self.lens)

    def __len__(self):  # number of windows
        return self.n_steps

    def gidx(self, ep, t):
        return self.start[np.asarray(ep)] + np.asarray(t)

    def window(self, ep: int, t: int) -> dict:
        """One window as numpy arrays (for inspection and tests)."""
        g = int(self.gidx(ep, t))
        u = lambda x: x.astype(np.float32) / np.float32(255.0)
        bi = self.buf_idx[g]
        frames = u(self.frames[bi])
        w = {
            "obs": u(self.frames[g]),
            "frames": frames,
            "target": u(self.frames[self.target_idx[g]]),
            "joints": self.joints[g],
            "joints_seq": self.joints[bi],
            "dyn": self.dyn[g] if self.dyn is not None else dynimg.dynamic_image_np(frames),
            "diff": self.diff[g] if self.diff is not None else dynimg.dynamic_image_np(
                np.stack([u(self.frames[g]), u(self.frames[self.target_idx[g]])])),
            "dee": self.dee[g], "grip": self.grip[g], "aux_ee": self.aux_ee[g],
            "aux_obj": self.aux_obj[g], "buf_idx": bi - self.start[ep],
        }
        return w

    def gather(self, g: np.ndarray, device=None) -> tuple[dict, dict]:
        """Network inputs and targets of windows with global indices ``g`` (any shape, e.g.
        [B, L]) as torch tensors with g's shape as leading axes."""
        import torch

        g = np.asarray(g)
        lead = g.shape
        flat = g.reshape(-1)
        dev = device or "cpu"
        t = lambda x: torch.from_numpy(np.ascontiguousarray(x)).to(dev)
        u8 = lambda idx: dynimg.u8_to_unit_torch(t(self.frames[idx]))
        inp = {}
        v = self.variant
        if v in ("geeco-f", "geeco-d"):
            obs = u8(flat)
            inp["obs"] = obs
            if v == "geeco-f":
                if self.dyn is not None:
                    inp["dyn"] = t(self.dyn[flat])
                else:
                    inp["dyn"] = dynimg.dynamic_image_torch(u8(self.buf_idx[flat]))
            if self.diff is not None:
                inp["diff"] = t(self.diff[flat])
            else:
                tg = u8(self.target_idx[flat])
                inp["diff"] = dynimg.dynamic_image_torch(torch.stack([obs, tg], dim=1))
            inp["joints"] = t(self.joints[flat])
        else:
            inp["frames"] = u8(self.buf_idx[flat])
            inp["joints_seq"] = t(self.joints[self.buf_idx[flat]])
            if v == "geeco-r":
                inp["target"] = u8(self.target_idx[flat])
        inp = {k_: x.reshape(*lead, *x.shape[1:]) for k_, x in inp.items()}
        tgt = {
            "dee": t(self.dee[flat]).reshape(*lead, 3),
            "grip": t(self.grip[flat]).reshape(*lead),
            "aux_ee": t(self.aux_ee[flat]).reshape(*lead, 3),
            "aux_obj": t(self.aux_obj[flat]).reshape(*lead, 3),
        }
        return inp, tgt


class EpisodeIndex:
    """Sized stand-in for a dataset of episode indices, for DistributedSampler."""

    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return i


@dataclass
class Chunk:
    g: np.ndarray  # [B, L] global window indices
    reset: np.ndarray  # [B, L] float32, 1 = first window of an episode


class StreamBatcher:
    """B streams of consecutive windows (see the module docstring)."""

    def __init__(self, ds: DemoDataset, n_streams: int = 32, seq_len: int = 1, seed: int = 0,
                 rank: int = 0, world: int = 1):
        from torch.utils.data import DistributedSampler

        self.ds = ds
        self.b = n_streams
        self.l = seq_len
        self.seed = seed
        self.sampler = DistributedSampler(EpisodeIndex(ds.n_episodes), num_replicas=world,
                                          rank=rank, shuffle=True, seed=seed, drop_last=False)
        self.epoch = 0
        self._order: list[int] = []
        self._ptr = 0
        self._new_epoch()
        rng = np.random.default_rng(seed * 1000 + rank)
        self.ep = np.array([self._next_episode() for _ in range(self.b)], dtype=np.int64)
        self.t = np.array([rng.integers(0, ds.lens[e]) for e in self.ep], dtype=np.int64)
        self.needs_warmup = True  # the trainer warms the states up over windows 0 .. t-1

    def _new_epoch(self):
        self.sampler.set_epoch(self.epoch)
        self._order = list(iter(self.sampler))
        self._ptr = 0

    def _next_episode(self) -> int:
        if self._ptr >= len(self._order):
            self.epoch += 1
            self._new_epoch()
        e = self._order[self._ptr]
        self._ptr += 1
        return e

    def warmup_prefixes(self):
        """[(stream, global indices of windows 0 .. t-1 of its current episode)]"""
        out = []
        for b in range(self.b):
            if self.t[b] > 0:
                s = self.ds.start[self.ep[b]]
                out.append((b, s + np.arange(self.t[b])))
        return out

    def next(self) -> Chunk:
        g = np.empty((self.b, self.l), dtype=np.int64)
        reset = np.zeros((self.b, self.l), dtype=np.float32)
        for b in range(self.b):
            for j in range(self.l):
                if self.t[b] >= self.ds.lens[self.ep[b]]:
                    self.ep[b] = self._next_episode()
                    self.t[b] = 0
                if self.t[b] == 0:
                    reset[b, j] = 1.0
                g[b, j] = self.ds.start[self.ep[b]] + self.t[b]
                self.t[b] += 1
        return Chunk(g, reset)

    def state_dict(self):
        return {"epoch": self.epoch, "order": list(self._order), "ptr": self._ptr,
                "ep": self.ep.tolist(), "t": self.t.tolist(), "b": self.b, "l": self.l,
                "n_episodes": self.ds.n_episodes}

    def load_state_dict(self, s):
        if s["n_episodes"] != self.ds.n_episodes or s["b"] != self.b:
            raise ValueError("stream state does not match this dataset / batch size")
        self.epoch = s["epoch"]
        self._order = list(s["order"])
        self._ptr = s["ptr"]
        self.ep = np.array(s["ep"], dtype=np.int64)
        self.t = np.array(s["t"], dtype=np.int64)
        self.l = s["l"]


def val_chunks(ds: DemoDataset, episodes, group: int = 8, chunk: int = 25):
    """Whole episodes from a zero state: yields (g [G, L], reset [G, L], mask [G, L]) in time
    chunks; the caller carries the state between chunks of the same group."""
    episodes = list(episodes)
    for i in range(0, len(episodes), group):
        eg = np.array(episodes[i:i + group])
        tmax = int(ds.lens[eg].max())
        for t0 in range(0, tmax, chunk):
            t = np.arange(t0, min(t0 + chunk, tmax))[None, :]
            valid = t < ds.lens[eg][:, None]
            tt = np.minimum(t, ds.lens[eg][:, None] - 1)
            g = ds.start[eg][:, None] + tt
            reset = np.zeros(g.shape, dtype=np.float32)
            if t0 == 0:
                reset[:, 0] = 1.0
            yield g, reset, valid.astype(np.float32)


def measure_loader(ds: DemoDataset, n_streams=32, seq_len=1, n_batches=50) -> float:
    """windows/s of StreamBatcher + gather (inputs and targets as torch tensors)."""
    sb = StreamBatcher(ds, n_streams, seq_len)
    t0 = time.perf_counter()
    n = 0
    for _ in range(n_batches):
        ch = sb.next()
        ds.gather(ch.g)
        n += ch.g.size
    return n / (time.perf_counter() - t0)
