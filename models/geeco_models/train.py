"""Training CLI.

    python -m geeco_models.train --data DIR --variant geeco-f --res 64 --lambda 1 --steps N \
        --out RUN_DIR [--device cpu|cuda] [--resume]

    # the same recipe again, from a run's saved config.json (flags given here override it)
    python -m geeco_models.train --config RUN_DIR/config.json --out NEW_RUN_DIR

    # several GPUs / machines, no new code:
    torchrun --nproc_per_node=4 -m geeco_models.train --device cuda ...

One gradient step = the next ``--seq-len`` consecutive windows of each of ``--batch`` streams
(default 32 x 1 = the paper's batch of 32 windows), LSTM state carried between steps of a stream
(see data.py for why). Adam, lr 1e-4. Every ``--val-every`` steps the validation split (whole
episodes from a zero state, at most ``--val-episodes`` of them) is evaluated; the checkpoint with
the lowest validation *action* loss (MSE(dee) + CE(grip), the part of the loss that drives the
robot; the total with lambda is logged too) is kept as ``best.pt``. That is selection by
validation loss only; the shipped models are chosen in closed loop among the kept snapshots by
``models/scripts/select_checkpoint.py`` (hil_sim eval on the validation split), as in the paper.
The learning rate is constant unless ``--lr-decay-from S`` asks for a linear decay from ``--lr``
at step S to ``--lr-final`` at ``--steps``. A resumed run may change --steps and the decay
(config.json keeps the earlier schedules under ``earlier_schedules``); a finished run resumed
with no more --steps is left as it is, its data not loaded.

RUN_DIR holds: config.json (the run's configuration), last.pt (+ streams_r<rank>.pt, for
--resume), best.pt, metrics.jsonl, summary.json; with ``--ema`` also ema_last.pt and
ema_step_N.pt, the moving average of the weights (ema.py). Ctrl-C / SIGTERM write last.pt
before exiting.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import os
import random
import signal
import subprocess
import sys
import time

import numpy as np
import torch

from . import data as D
from .augment import EpisodeShift, shift_images
from .ema import WeightEMA
from .nets import (VARIANTS, NetConfig, build, count_params, grid_res, lift_unshuffle, loss_fn,
                   transfer_weights)

log = logging.getLogger("geeco_models.train")

# the saved data streams index this dataset's episodes
COMPAT_KEYS = ("variant", "res", "unshuffle", "width", "hidden", "k", "lam", "batch", "seq_len",
               "lr", "seed", "clip_dee", "dataset", "shift", "ema", "finished_only")
# what a config from before the key was added ran with
COMPAT_DEFAULTS = {"shift": 0, "ema": 0.0, "finished_only": False}
SCHEDULE_KEYS = ("steps", "lr_decay_from", "lr_final")  # what a resume may change


def git_commit() -> str:
    try:
        r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=os.path.dirname(__file__),
                           capture_output=True, text=True, timeout=10)
        if r.returncode == 0 and r.stdout.strip():
            return r.stdout.strip()
    except Exception:
        pass
    return "unknown"


# Arguments a --config file does not supply: where this run goes and whether it continues.
NOT_FROM_CONFIG = ("config", "out", "resume")
# Settings of one session, not of the recipe: a re-run gets its own.
NOT_SAVED = NOT_FROM_CONFIG + ("max_minutes", "no_progress")
def args_of_config(path: str) -> dict:
    """The training arguments a run's config.json was made with: its ``args`` (written since
    --config exists), or else what older configs hold under argument names. Paths stay as
    they were saved (absolute)."""
    try:
        with open(path) as f:
            cfg = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"--config {path}: cannot read a run's config.json: {e}") from e
    if not isinstance(cfg, dict) or ("args" not in cfg and "variant" not in cfg):
        raise SystemExit(f"--config {path}: not a training run's config.json "
                         "(expected the keys 'args' or 'variant')")
    saved = cfg.get("args") or {k: v for k, v in cfg.items() if k in _ARG_DESTS}
    if isinstance(saved.get("data"), str):
        saved["data"] = [saved["data"]]
    if isinstance(saved.get("channels_last"), bool):  # older configs saved the choice made
        saved["channels_last"] = "yes" if saved["channels_last"] else "no"
    # An older config's null means "not used" (lr_final without decay): the argument's own
    # default stands for it.
    defaults = build_parser().parse_args(["--data", "x", "--steps", "1", "--out", "x"])
    return {k: v for k, v in saved.items() if k in _ARG_DESTS and k not in NOT_SAVED
            and not (v is None and getattr(defaults, k) is not None)}


def parse_args(argv=None):
    p = build_parser()
    first = p.parse_args(argv)
    if first.config:
        # The file gives the defaults; flags on the command line still win.
        p.set_defaults(**args_of_config(first.config))
        first = p.parse_args(argv)
    missing = [f"--{k.replace('_', '-')}" for k in ("data", "steps", "out")
               if getattr(first, k) is None]
    if missing:
        p.error(f"{', '.join(missing)} required (directly or, but for --out, from --config)")
    return first


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m geeco_models.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="CONFIG_JSON",
                   help="re-run a saved recipe: a run's config.json gives every argument but "
                        "--out and --resume; arguments given here override it")
    p.add_argument("--data", nargs="+", metavar="DIR",
                   help="dataset folder (meta.json + episodes/); several folders recorded alike "
                        "(scenario, res, episode length) train as one dataset")
    p.add_argument("--variant", default="geeco-f", choices=VARIANTS)
    p.add_argument("--res", type=int, default=64, help="must equal the dataset's res")
    p.add_argument("--lambda", dest="lam", type=float, default=1.0, help="aux loss weight")
    p.add_argument("--steps", type=int, help="total gradient steps")
    p.add_argument("--out", help="run folder")
    p.add_argument("--device", default="cpu", choices=("cpu", "cuda"))
    p.add_argument("--resume", action="store_true", help="continue from RUN_DIR/last.pt")
    p.add_argument("--batch", type=int, default=32, help="streams (sequences) per step")
    p.add_argument("--seq-len", type=int, default=1,
                   help="consecutive windows per stream per step (truncated-BPTT length)")
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--lr-decay-from", type=int, default=None, metavar="STEP",
                   help="decay the lr linearly from --lr at STEP to --lr-final at --steps")
    p.add_argument("--lr-final", type=float, default=1e-5, help="lr at --steps when decaying")
    p.add_argument("--width", type=float, default=1.0, help="encoder filter multiplier")
    p.add_argument("--unshuffle", type=int, default=1, metavar="F",
                   help="space-to-depth factor before conv1: the encoders run the layers of "
                        "res / F on 3 F^2 channels; --init-from a model at res / F with F 1 "
                        "starts from it exactly (docs/network.md, \"Resolution\")")
    p.add_argument("--hidden", type=int, default=128, help="LSTM / FC size")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-every", type=int, default=1000)
    p.add_argument("--val-episodes", type=int, default=32, help="cap on validation episodes")
    p.add_argument("--ckpt-every", type=int, default=500)
    p.add_argument("--log-every", type=int, default=20)
    p.add_argument("--threads", type=int, default=0,
                   help="torch CPU threads (0: cores / local processes)")
    p.add_argument("--max-train-episodes", type=int, default=None)
    p.add_argument("--max-minutes", type=float, default=None,
                   help="stop (and checkpoint) after this much wall time")
    p.add_argument("--precompute", default="auto", choices=("auto", "yes", "no"),
                   help="precompute dynamic images per episode (numpy) or build them per batch")
    p.add_argument("--no-clip-dee", dest="clip_dee", action="store_false",
                   help="regress the unclipped expert command (default: clipped to [-1, 1])")
    p.add_argument("--channels-last", default="auto", choices=("auto", "yes", "no"),
                   help="channels-last conv weights (auto: on for CPU, where oneDNN is faster)")
    p.add_argument("--amp", default="off", choices=("off", "bf16"),
                   help="bf16 autocast for the forward pass (weights, optimiser and validation "
                        "stay float32); on CPUs with AMX a step is about 2x faster, on CPUs "
                        "without native bf16 (AVX2 only) many times slower: a warning says so")
    p.add_argument("--init-from", default=None, metavar="CKPT",
                   help="start a fresh run from the weights of a checkpoint (.pt) or of an "
                        "exported model (.onnx, e.g. a shipped one) of the same res, width, "
                        "hidden; the optimiser starts anew. From another variant, the weights "
                        "the two share (e.g. GEECO-F -> GEECO-D: all but psi_DYN)")
    p.add_argument("--keep-every", type=int, default=0,
                   help="also keep the weights every N steps as step_N.pt (for closed-loop "
                        "selection with hil_sim eval --split val); 0 = off")
    p.add_argument("--shift", type=int, default=0, metavar="PX",
                   help="random-shift augmentation: translate every image of a training "
                        "episode by up to PX pixels each way, one offset per episode "
                        "(see augment.py); 0 = off")
    p.add_argument("--ema", type=float, default=0.0, metavar="DECAY",
                   help="also keep an exponential moving average of the weights with this "
                        "decay (e.g. 0.999: about the last 1000 steps), saved as ema_last.pt "
                        "and ema_step_N.pt and validated beside the raw weights (see ema.py); "
                        "0 = off")
    p.add_argument("--finished-only", action="store_true",
                   help="leave out every episode whose expert still moves at its last step: "
                        "its last frame, the training target, shows an unfinished task "
                        "(e.g. a leg of `record --push-finish redo-legs` not yet ended)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    return p


_ARG_DESTS = {a.dest for a in build_parser()._actions if a.dest != "help"}


class Dist:
    def __init__(self, device: str):
        self.world = int(os.environ.get("WORLD_SIZE", "1"))
        self.rank = int(os.environ.get("RANK", "0"))
        self.local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(self.world)))
        if device == "cuda":
            if not torch.cuda.is_available():
                raise SystemExit("--device cuda but no CUDA device is available")
            torch.cuda.set_device(self.local_rank)
            self.device = torch.device("cuda", self.local_rank)
        else:
            self.device = torch.device("cpu")
        if self.world > 1:
            import torch.distributed as dist

            dist.init_process_group(backend="nccl" if device == "cuda" else "gloo")
            self.rank = dist.get_rank()

    @property
    def main(self):
        return self.rank == 0

    def barrier(self):
        if self.world > 1:
            import torch.distributed as dist

            dist.barrier()

    def close(self):
        if self.world > 1:
            import torch.distributed as dist

            dist.destroy_process_group()


SIZE_KEYS = ("grid", "width", "hidden", "k")  # grid: the size conv1 sees, res / unshuffle
INIT_KEYS = ("init_from_step", "init_from_dataset", "init_from_variant", "init_fresh")
AUX_KEYS = ("aux_centre", "aux_scale")


def warm_start_weights(path: str, model) -> dict:
    """{model: state_dict for ``model``, step, dataset, variant, fresh} from a checkpoint (.pt)
    or a shipped export (.onnx, rebuilt by export.load_onnx). Refuses a network of another size
    or aux frame. One of another variant gives the weights the two share
    (nets.transfer_weights); ``fresh`` names what keeps this run's initialisation."""
    if path.endswith(".onnx"):
        from .export import load_onnx

        try:
            net, meta = load_onnx(path)
        except ValueError as e:
            raise SystemExit(f"--init-from {e}") from e
        theirs = net.cfg.to_dict()
        init = {"model": net.state_dict(), "step": int(meta.get("geeco.train_steps", 0)),
                "dataset": meta.get("geeco.dataset")}
    else:
        ck = torch.load(path, map_location="cpu", weights_only=False)
        theirs = ck.get("net") or {}
        init = {"model": ck["model"], "step": ck.get("step"),
                "dataset": (ck.get("config") or {}).get("dataset")}
    ours = model.cfg.to_dict()
    theirs = {"unshuffle": 1, **theirs}  # networks saved before unshuffle existed
    for d in (theirs, ours):
        d["grid"] = d["res"] // d["unshuffle"] if d.get("res") else None
    # the aux frame to float32 precision: an .onnx stores it as float32
    same_aux = all(np.allclose(theirs.get(k, np.nan), ours[k], atol=1e-6) for k in AUX_KEYS)
    if any(theirs.get(k) != ours[k] for k in SIZE_KEYS) or not same_aux:
        keys = ("variant", "res", "unshuffle") + SIZE_KEYS + AUX_KEYS
        raise SystemExit(f"--init-from {path}: its network {({k: theirs.get(k) for k in keys})} "
                         f"differs from this run's {({k: ours[k] for k in keys})}")
    init["variant"], init["fresh"] = theirs.get("variant"), []
    if theirs["unshuffle"] != ours["unshuffle"]:
        if theirs["unshuffle"] != 1:
            raise SystemExit(f"--init-from {path}: unshuffle {theirs['unshuffle']} cannot become "
                             f"{ours['unshuffle']}; only a network without unshuffle lifts")
        init["model"] = lift_unshuffle(init["model"], ours["unshuffle"])
    if init["variant"] != ours["variant"]:
        try:
            init["model"], init["fresh"] = transfer_weights(init["model"], init["variant"], model)
        except (KeyError, ValueError) as e:
            raise SystemExit(f"--init-from {path}: its {init['variant']} weights do not carry "
                             f"over to {ours['variant']}: {e}") from e
    return init


def _finished(summary_path: str) -> bool:
    """Whether a run's summary.json says it ran to its --steps (a run killed before writing it,
    or interrupted, is not finished: resuming it writes the summary)."""
    try:
        with open(summary_path) as f:
            s = json.load(f)
    except (OSError, ValueError):
        return False
    return not s.get("interrupted", True) and s.get("step", 0) >= s.get("steps_target", math.inf)


def data_paths(data: list[str]) -> str | list[str]:
    """The --data folders as absolute paths: one as a string (as configs have always held it),
    several as a list."""
    paths = [os.path.abspath(d) for d in data]
    return paths[0] if len(paths) == 1 else paths


def cpu_has_native_bf16(cpuinfo: str = "/proc/cpuinfo") -> bool | None:
    """Whether the CPU computes bf16 natively (AVX512-BF16 or AMX-BF16), from its flags; None
    where /proc/cpuinfo is missing. Without either, oneDNN emulates bf16: on a 2-vCPU AVX2 EPYC
    a conv stack's step measured 12x slower under bf16 autocast than in float32."""
    try:
        with open(cpuinfo) as f:
            flags = next((line.split(":", 1)[1].split() for line in f
                          if line.startswith("flags")), [])
    except OSError:
        return None
    return "avx512_bf16" in flags or "amx_bf16" in flags


def lr_at(step: int, base: float, total: int, decay_from: int | None, final: float) -> float:
    """The learning rate for gradient step ``step`` (0-based): ``base`` until ``decay_from``,
    then a straight line to ``final`` at ``total``."""
    if decay_from is None or step < decay_from:
        return base
    frac = min(1.0, (step - decay_from) / max(1, total - decay_from))
    return base + frac * (final - base)


def _atomic_save(obj, path):
    tmp = path + ".tmp"
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _write_json(path, obj):
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


@torch.no_grad()
def evaluate(model, ds: D.DemoDataset, episodes, lam, device, group=8, chunk=25):
    model.eval()
    sums = {"total": 0.0, "action": 0.0, "dee": 0.0, "grip": 0.0, "aux_ee": 0.0, "aux_obj": 0.0,
            "grip_acc": 0.0}
    n = 0.0
    h = c = None
    for g, reset, mask in D.val_chunks(ds, episodes, group, chunk):
        if reset[:, 0].all():
            h, c = model.zero_state(g.shape[0], device)
        inp, tgt = ds.gather(g, device)
        out, h, c = model(inp, h, c, torch.from_numpy(reset).to(device))
        m = torch.from_numpy(mask).to(device)
        tgt["mask"] = m
        total, parts = loss_fn(out, tgt, lam)
        w = float(m.sum())
        acc = ((out["grip_logits"].argmax(-1) == tgt["grip"]).float() * m).sum() / max(w, 1.0)
        sums["total"] += float(total) * w
        sums["action"] += float(parts["dee"] + parts["grip"]) * w
        for k in ("dee", "grip", "aux_ee", "aux_obj"):
            sums[k] += float(parts[k]) * w
        sums["grip_acc"] += float(acc) * w
        n += w
    model.train()
    return {k: v / max(n, 1.0) for k, v in sums.items()}


@torch.no_grad()
def warmup_streams(model, ds, batcher, h, c, device, shifter: EpisodeShift):
    """Run each stream from a zero state over the windows before its random start offset
    (through its episode's image shift, as the steps that follow will be)."""
    model.eval()
    for b, g in batcher.warmup_prefixes():
        inp, _ = ds.gather(g[None, :], device)
        offs = np.broadcast_to(shifter.off[b], (1, len(g), 2))
        inp = shift_images(inp, offs, shifter.max_px)
        h0, c0 = model.zero_state(1, device)
        _, hb, cb = model(inp, h0, c0)
        h[b] = hb[0]
        c[b] = cb[0]
    model.train()
    batcher.needs_warmup = False
    return h, c


def main(argv=None):
    args = parse_args(argv)
    if args.lr_decay_from is not None and not 0 <= args.lr_decay_from < args.steps:
        raise SystemExit(f"--lr-decay-from {args.lr_decay_from} must lie in [0, --steps {args.steps})")
    if not args.lr_final > 0:
        raise SystemExit(f"--lr-final {args.lr_final} must be > 0")
    if not 0 <= args.shift < args.res // 2:
        raise SystemExit(f"--shift {args.shift} must lie in [0, --res / 2 = {args.res // 2})")
    if not 0 <= args.ema < 1:
        raise SystemExit(f"--ema {args.ema} must lie in [0, 1) (0 = off)")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    dist_ = Dist(args.device)
    dev = dist_.device
    if args.amp == "bf16" and dev.type == "cpu" and cpu_has_native_bf16() is False:
        log.warning("--amp bf16 on a CPU without AVX512-BF16 or AMX-BF16: bf16 is emulated "
                    "and a step is many times slower than float32; --amp off is faster here")
    threads = args.threads or max(1, (os.cpu_count() or 2) // max(1, dist_.local_world))
    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    os.makedirs(args.out, exist_ok=True)
    seed = args.seed + dist_.rank
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)

    cfg_path = os.path.join(args.out, "config.json")
    last_path = os.path.join(args.out, "last.pt")
    best_path = os.path.join(args.out, "best.pt")
    streams_path = os.path.join(args.out, f"streams_r{dist_.rank}.pt")
    resume = args.resume and os.path.exists(last_path)
    ck = torch.load(last_path, map_location=dev, weights_only=False) if resume else None
    if args.resume and not resume and dist_.main:
        log.info("--resume: no %s yet, starting fresh", last_path)

    try:
        meta = D.load_metas(args.data)[0]
    except ValueError as e:
        raise SystemExit(f"--data: {e}") from e
    if int(meta["res"]) != args.res:
        raise SystemExit(f"--res {args.res} but the dataset {args.data[0]} is recorded at {meta['res']} px")
    try:  # refused here, before any episode is loaded, rather than when the network is built
        grid_res(args.res, args.unshuffle)
    except ValueError as e:
        raise SystemExit(f"--unshuffle: {e}") from e
    net_cfg = NetConfig(variant=args.variant, res=args.res, width=args.width, hidden=args.hidden,
                        unshuffle=args.unshuffle)
    # What a resume must share with the run it continues (from meta.json alone: cheap).
    compat = {"variant": args.variant, "res": args.res, "unshuffle": args.unshuffle,
              "width": args.width, "hidden": args.hidden,
              "k": net_cfg.k, "lam": args.lam, "batch": args.batch, "seq_len": args.seq_len,
              "lr": args.lr, "seed": args.seed, "clip_dee": args.clip_dee,
              "dataset": D.dataset_id(args.data), "shift": args.shift, "ema": args.ema,
              "finished_only": args.finished_only}
    old = None
    if resume:
        with open(cfg_path) as f:
            old = json.load(f)
        bad = [k for k in COMPAT_KEYS if old.get(k, COMPAT_DEFAULTS.get(k)) != compat[k]]
        if bad:
            raise SystemExit(f"--resume: {', '.join(bad)} differ from {cfg_path}; use a new --out")
        if ck["step"] >= args.steps and _finished(os.path.join(args.out, "summary.json")):
            # A loop that resumes every stage (dagger.py, the reproduce scripts) lands here for
            # each finished one: loading its data would cost minutes, and writing the summary
            # again would replace the run's measured speed with that of zero steps.
            log.info("--resume: %s is at step %d of --steps %d; nothing to train", last_path,
                     ck["step"], args.steps)
            dist_.close()
            return 0
    precompute = {"auto": "auto", "yes": True, "no": False}[args.precompute]
    ds = D.DemoDataset(args.data, "train", args.variant, precompute=precompute,
                       max_episodes=args.max_train_episodes, clip_dee=args.clip_dee,
                       finished_only=args.finished_only)
    try:
        vds = D.DemoDataset(args.data, "val", args.variant, precompute=precompute,
                            clip_dee=args.clip_dee, max_episodes=args.val_episodes,
                            finished_only=args.finished_only)
    except ValueError as e:
        log.warning("no validation split: %s", e)
        vds = None

    channels_last = {"auto": dev.type == "cpu", "yes": True, "no": False}[args.channels_last]
    init_from = os.path.abspath(args.init_from) if args.init_from else None
    run_cfg = {
        **compat, "steps": args.steps,
        "lr_decay_from": args.lr_decay_from,
        "lr_final": args.lr_final if args.lr_decay_from is not None else None,
        "data": data_paths(args.data),
        "scenario": meta.get("scenario"), "view": D.view_of(meta), "train_episodes": ds.n_episodes,
        "train_windows": len(ds), "val_episodes": vds.n_episodes if vds else 0,
        "skipped_episodes": [list(x) for x in ds.skipped + (vds.skipped if vds else [])],
        "unfinished_left_out": len(ds.unfinished) + (len(vds.unfinished) if vds else 0),
        "net": net_cfg.to_dict(), "device": args.device, "world_size": dist_.world,
        "threads": threads, "torch": torch.__version__, "commit": git_commit(),
        "selection": "lowest validation action loss (MSE dee + CE grip)",
        "aux_frame_training": "normalised: (q_world - aux_centre) / aux_scale",
        "channels_last": channels_last, "amp": args.amp,
        "init_from": init_from,
        # The recipe, paths absolute: `train --config config.json --out NEW` re-runs it.
        "args": {**{k: v for k, v in vars(args).items() if k not in NOT_SAVED},
                 "data": [os.path.abspath(d) for d in args.data], "init_from": init_from},
    }
    if resume:
        run_cfg["resumed_from_steps"] = old.get("steps")
        # a resume may change the schedule (more steps, another decay): keep the earlier ones
        history = list(old.get("earlier_schedules", []))
        if any(old.get(k) != run_cfg.get(k) for k in SCHEDULE_KEYS):
            history.append({**{k: old.get(k) for k in SCHEDULE_KEYS}, "until_step": ck["step"]})
        if history:
            run_cfg["earlier_schedules"] = history
        for k in INIT_KEYS:  # the warm start stays on record
            if k in old:
                run_cfg[k] = old[k]
    if dist_.main:
        _write_json(cfg_path, run_cfg)

    torch.manual_seed(args.seed)  # identical initial weights on every rank
    model = build(net_cfg).to(dev)
    torch.manual_seed(seed)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr)
    batcher = D.StreamBatcher(ds, args.batch, args.seq_len, seed=args.seed, rank=dist_.rank,
                              world=dist_.world)
    shifter = EpisodeShift(args.batch, args.shift, seed=seed)
    h, c = model.zero_state(args.batch, dev)
    step = 0
    best = math.inf
    wall_before = 0.0
    if resume:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["opt"])
        step = ck["step"]
        best = ck.get("best_val", math.inf)
        wall_before = ck.get("wall_s", 0.0)
        if os.path.exists(streams_path):
            st = torch.load(streams_path, map_location=dev, weights_only=False)
            if st.get("step") == step:
                batcher.load_state_dict(st["batcher"])
                if "shift" in st:
                    shifter.load_state_dict(st["shift"])
                h, c = st["h"].to(dev), st["c"].to(dev)
                batcher.needs_warmup = False
                torch.set_rng_state(st["torch_rng"])
        log.info("resumed at step %d (best val %.4f)", step, best)
    if args.init_from and not resume:
        init = warm_start_weights(args.init_from, model)
        model.load_state_dict(init["model"])
        run_cfg["init_from_step"] = init["step"]
        run_cfg["init_from_dataset"] = init["dataset"]
        if init["variant"] != args.variant:
            run_cfg["init_from_variant"] = init["variant"]
            run_cfg["init_fresh"] = init["fresh"]
            log.info("from a %s network; freshly initialised: %s", init["variant"],
                     ", ".join(init["fresh"]) or "nothing")
        if dist_.main:
            _write_json(cfg_path, run_cfg)
        log.info("initialised from %s (step %s)", args.init_from, init["step"])
    if batcher.needs_warmup:
        h, c = warmup_streams(model, ds, batcher, h, c, dev, shifter)
    # the average starts from the weights the run starts from; a resume restores it
    ema = WeightEMA(model, args.ema) if args.ema else None
    if ema is not None and resume:
        ema.load_state_dict(ck["ema_state"])
    # validates the average: a copy, so layout (channels-last) and kernels match the raw model's
    ema_model = copy.deepcopy(model) if ema is not None and dist_.main else None

    train_model = model
    if dist_.world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        train_model = DDP(model, device_ids=[dist_.local_rank] if dev.type == "cuda" else None)

    if dist_.main:
        log.info("%s res %d: %d parameters, state %d; train %d episodes / %d windows, val %d",
                 args.variant, args.res, count_params(model), model.state_size, ds.n_episodes,
                 len(ds), vds.n_episodes if vds else 0)

    metrics = open(os.path.join(args.out, "metrics.jsonl"), "a") if dist_.main else None

    def save_weights(path, weights, **extra):
        _atomic_save({"model": weights, "step": step, "net": net_cfg.to_dict(),
                      "config": run_cfg, **extra}, path)

    def save_last():
        if dist_.main:
            _atomic_save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step,
                          "best_val": best, "net": net_cfg.to_dict(), "config": run_cfg,
                          "wall_s": wall_before + time.time() - t_start,
                          **({"ema_state": ema.state_dict()} if ema is not None else {})}, last_path)
            if ema is not None:
                save_weights(os.path.join(args.out, "ema_last.pt"), ema.state_dict(), ema=args.ema)
        _atomic_save({"step": step, "batcher": batcher.state_dict(), "h": h.cpu(), "c": c.cpu(),
                      "torch_rng": torch.get_rng_state(), "shift": shifter.state_dict()},
                     streams_path)
        dist_.barrier()

    def validate():
        nonlocal best
        if not dist_.main or vds is None:
            return None
        r = evaluate(model, vds, range(vds.n_episodes), args.lam, dev)
        r["step"] = step
        if ema is not None:
            ema_model.load_state_dict(ema.state_dict())
            r["ema_action"] = evaluate(ema_model, vds, range(vds.n_episodes), args.lam, dev)["action"]
        improved = r["action"] < best
        if improved:
            best = r["action"]
            save_weights(best_path, model.state_dict(), val=r)
        metrics.write(json.dumps({"val": r, "best": improved}) + "\n")
        metrics.flush()
        return r

    stop = {"flag": False}

    def on_signal(signum, frame):
        stop["flag"] = True

    old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    bar = None
    if dist_.main and not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=args.steps, initial=step, unit="step", dynamic_ncols=True)
    t_start = time.time()
    t_log = time.perf_counter()
    n_log = 0
    step_times = []
    last_val = None
    model.train()
    try:
        while step < args.steps and not stop["flag"]:
            ts = time.perf_counter()
            chunk = batcher.next()
            inp, tgt = ds.gather(chunk.g, dev)
            inp = shift_images(inp, shifter.offsets(chunk.reset), shifter.max_px)
            reset = torch.from_numpy(chunk.reset).to(dev)
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=args.amp == "bf16"):
                out, h, c = train_model(inp, h, c, reset)
            loss, parts = loss_fn({k: v.float() for k, v in out.items()}, tgt, args.lam)
            lr = lr_at(step, args.lr, args.steps, args.lr_decay_from, args.lr_final)
            for group in opt.param_groups:
                group["lr"] = lr
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), math.inf)
            opt.step()
            if ema is not None:
                ema.update(model)
            h, c = h.detach().float(), c.detach().float()
            step += 1
            step_times.append(time.perf_counter() - ts)
            n_log += chunk.g.size
            if dist_.main and (step % args.log_every == 0 or step == args.steps):
                dt = time.perf_counter() - t_log
                rec = {"step": step, "loss": float(loss.detach()), **{k: float(v) for k, v in parts.items()},
                       "grad_norm": float(grad_norm), "lr": lr,
                       "windows_per_s": n_log * dist_.world / dt,
                       # the run's training seconds so far, earlier invocations included
                       "wall_s": wall_before + time.time() - t_start}
                metrics.write(json.dumps(rec) + "\n")
                metrics.flush()
                t_log, n_log = time.perf_counter(), 0
                if bar is not None:
                    pf = {"loss": f"{float(loss):.4f}", "w/s": f"{rec['windows_per_s']:.0f}"}
                    if last_val:
                        pf["val"] = f"{last_val['action']:.4f}"
                    bar.set_postfix(pf)
            if bar is not None:
                bar.update(1)
            if step % args.val_every == 0 or step == args.steps:
                last_val = validate() or last_val
                dist_.barrier()
            if step % args.ckpt_every == 0:
                save_last()
            if args.keep_every and step % args.keep_every == 0 and dist_.main:
                save_weights(os.path.join(args.out, f"step_{step}.pt"), model.state_dict())
                if ema is not None:
                    save_weights(os.path.join(args.out, f"ema_step_{step}.pt"), ema.state_dict(),
                                 ema=args.ema)
            if args.max_minutes and time.time() - t_start > 60 * args.max_minutes:
                log.info("--max-minutes reached at step %d", step)
                break
    finally:
        for s_, hd in old_handlers.items():
            signal.signal(s_, hd)
        if bar is not None:
            bar.close()
        save_last()
        if dist_.main and vds is None:  # no validation split: the last weights are the selection
            save_weights(best_path, model.state_dict(), val=None)
        if dist_.main:
            st = np.array(step_times[5:] or step_times or [float("nan")])
            summary = {"step": step, "steps_target": args.steps, "interrupted": step < args.steps,
                       "best_val_action": best, "last_val": last_val,
                       "wall_s_total": wall_before + time.time() - t_start,
                       "s_per_step_median": float(np.median(st)),
                       "windows_per_s": float(args.batch * args.seq_len * dist_.world / np.median(st)),
                       "threads": threads, "device": str(dev)}
            _write_json(os.path.join(args.out, "summary.json"), summary)
            metrics.close()
            if stop["flag"]:
                log.info("interrupted at step %d; checkpoint written, continue with --resume", step)
        dist_.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
