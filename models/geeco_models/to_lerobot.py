"""Export a recorded demonstration dataset (docs/contracts.md §1) as a LeRobot v3.0 dataset.

    python -m geeco_models.to_lerobot --data DIR --out OUT [--repo-id NAME] [--overwrite]

Every episode is read with this package's verifying reader (``data.read_episode``: size,
SHA-256, tensor names, dtypes, shapes and values); an episode that fails is reported and left
out, never converted. The result is written through ``lerobot-dataset``'s own writer
(``LeRobotDataset.create`` / ``add_frame`` / ``save_episode`` / ``finalize``), so the layout is
LeRobot's by construction::

    OUT/meta/info.json                                 codebase_version "v3.0", features, splits
    OUT/meta/stats.json                                per-feature statistics
    OUT/meta/tasks.parquet                             one natural-language task per task_index
    OUT/meta/episodes/chunk-000/file-000.parquet       one row per episode (length, tasks, offsets)
    OUT/data/chunk-000/file-000.parquet                one row per frame
    OUT/videos/observation.images.camera/chunk-000/file-000.mp4
    OUT/videos/observation.images.goal/chunk-000/file-000.mp4
    OUT/meta/geeco.json                                this exporter's: the recording's
                                                       settings, each episode's source

Frame t of an episode is the state before its t-th command, as in the source:

==============================  =======  ==========  ============================================
key                             dtype    shape       source
==============================  =======  ==========  ============================================
observation.images.camera       video    (R, R, 3)   ``rgb[t]``
observation.images.goal         video    (R, R, 3)   the episode's target image I_T, the same at
                                                     every frame (see below)
observation.state               float32  (7,)        ``joints[t]``, the seven arm joints
action                          float32  (4,)        ``cmd[t]``: the label (dx, dy, dz, g), the
                                                     expert's clean command, before clipping
executed_action                 float32  (4,)        ``executed[t]``, only when every episode has
                                                     it (noisy or on-policy recordings)
truth.ee / truth.object /       float32  (3,)        ground truth at t (``ee``, ``obj``, ``goal``),
truth.goal                                           metres, world frame
truth.fingers                   float32  (2,)        ``finger[t]``
timestamp, frame_index, episode_index, index, task_index: LeRobot's own columns
==============================  =======  ==========  ============================================

The goal image. LeRobot v3.0 has no per-episode image field, and its policies take their inputs
per frame, so the goal image is a second camera stream that shows the target image at every
frame of the episode (about the size of the camera stream: LeRobot's encoder puts a key frame
every second frame). The target image is the one the trainer uses: an on-policy episode's stored
``target``, else the demonstration's last frame.

Names. The ground truth is privileged: it is stored under ``truth.*`` and the executed command
under ``executed_action``, names that LeRobot's policy factory does not take as inputs or outputs
(it takes ``observation.*`` and ``action*``), so a policy trained on the export by default sees
what the GEECO controller sees: camera, goal image and joints, and predicts the label.

Splits. The recorder cycles layout groups over train, train, val, test. Episodes are written
split by split (train, then val, then test; in source order within each), so each split is one
range of episode indices and ``info.json`` says ``"splits": {"train": "0:a", "val": "a:b",
"test": "b:c"}``. ``meta/geeco.json`` carries every setting of the source ``meta.json`` (noise,
on-policy source, backdrop, push finish, ...) and maps every LeRobot episode to its source
episode (index, layout seed, task, split, success).

Video: h264 (yuv420p) by default, which PyAV writes and torchcodec / PyAV decode; ``--vcodec
libsvtav1`` gives LeRobot's default AV1, both at LeRobot's settings (crf 30, a key frame every
second frame). Video is lossy: decoded frames differ from the source by about 5.5 grey levels
(mean absolute difference) at 64 px, 11 at 16 px.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import sys

from .data import CorruptEpisode, load_meta, meta_fps, read_episode

log = logging.getLogger("geeco_models.to_lerobot")

#: The seven arm joints of ``observation.state``, in proprioception order
#: (hil_sim/src/geometry.rs, ``ARM_JOINTS``).
ARM_JOINTS = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
)

#: The command axes of ``action`` (docs/contracts.md §1): 0.05 m of mocap motion per unit on
#: dx, dy, dz (clipped to [-1, 1] by the simulator), g in {-1 close, 0 no-op, 1 open}.
ACTION_NAMES = ("dx", "dy", "dz", "gripper")

#: Task objects and goals of each scenario (docs/scene.md; colours: geometry.rs OBJECT_RGB,
#: GOAL_RGB): object i has OBJECT_COLOURS[i], goal j GOAL_COLOURS[j].
OBJECT_COLOURS = ("red", "yellow")
GOAL_COLOURS = ("blue", "green")
_PICK = "pick up the {o} cube and place it on the {g} pad"
TASK_TEMPLATES = {
    "goal1cube1": _PICK,
    "goal2cube2-pick": _PICK,
    "fg-clutter": _PICK,
    "bg-prisma": _PICK,
    "goal2cube2-push": "push the {o} cube onto the {g} pad",
    "nut-on-cone": "pick up the {o} nut and drop it over the {g} cone",
    "ball-in-cup": "pick up the {o} ball and drop it into the {g} cup",
}

ROBOT_TYPE = "fetch"
SPLIT_ORDER = ("train", "val", "test")
VCODECS = ("h264", "hevc", "libsvtav1")
#: How to install what the export needs (models/pyproject.toml, group ``lerobot``).
INSTALL = "pip install --no-deps lerobot-dataset==0.4.4 && pip install -e 'models[lerobot]'"


def _colour(names: tuple[str, ...], i: int) -> str:
    return names[i] if 0 <= i < len(names) else f"#{i}"


def task_string(scenario: str, task: dict) -> str:
    """The instruction for ``task`` ({"object": i, "goal": j}) in ``scenario``, e.g.
    "push the red cube onto the blue pad"."""
    o, g = int(task["object"]), int(task["goal"])
    template = TASK_TEMPLATES.get(scenario)
    if template is None:  # a scenario this table does not know (e.g. synthetic test data)
        return f"move object {o} onto goal {g}"
    return template.format(o=_colour(OBJECT_COLOURS, o), g=_colour(GOAL_COLOURS, g))


def features(res: int, executed: bool) -> dict:
    """The LeRobot feature spec of an export at ``res`` px (LeRobot adds timestamp,
    frame_index, episode_index, index and task_index itself)."""
    image = {"dtype": "video", "shape": (res, res, 3), "names": ["height", "width", "channels"]}

    def vec(names):
        return {"dtype": "float32", "shape": (len(names),), "names": list(names)}

    out = {
        "observation.images.camera": dict(image),
        "observation.images.goal": dict(image),
        "observation.state": vec(ARM_JOINTS),
        "action": vec(ACTION_NAMES),
    }
    if executed:
        out["executed_action"] = vec(ACTION_NAMES)
    out.update({
        "truth.ee": vec(("x", "y", "z")),
        "truth.object": vec(("x", "y", "z")),
        "truth.goal": vec(("x", "y", "z")),
        "truth.fingers": vec(("left", "right")),
    })
    return out


def _split_ranges(counts: dict[str, int]) -> dict[str, str]:
    out, start = {}, 0
    for name in SPLIT_ORDER:
        n = counts.get(name, 0)
        if n:
            out[name] = f"{start}:{start + n}"
            start += n
    return out


def _quiet_libav() -> None:
    """FFmpeg's messages down to errors: LeRobot's encoder hands logging back to FFmpeg's own
    callback, which prints every encoder's statistics at INFO to the terminal."""
    try:
        import av

        av.logging.set_level(av.logging.ERROR)
        av.logging.set_libav_level(av.logging.ERROR)
    except (ImportError, AttributeError):
        pass


def _progress(iterable, total: int, enabled: bool):
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc="episodes", unit="ep")


def convert(data: str, out: str, repo_id: str | None = None, overwrite: bool = False,
            vcodec: str = "h264", progress: bool = True) -> dict:
    """Converts the dataset in ``data`` into a LeRobot v3.0 dataset in ``out``; returns a
    summary (episodes, frames, skipped, splits, the info.json written)."""
    import ledataset.datasets.lerobot_dataset  # noqa: F401  (fail before anything is touched)

    if vcodec not in VCODECS:
        raise ValueError(f"vcodec {vcodec!r}: one of {', '.join(VCODECS)}")
    meta = load_meta(data)
    res, steps, scenario = int(meta["res"]), meta.get("steps"), meta.get("scenario")
    repo_id = repo_id or f"geeco/{os.path.basename(os.path.normpath(data))}"
    if os.path.exists(out):
        if not overwrite:
            raise FileExistsError(f"{out} exists: pass --overwrite to replace it")
        shutil.rmtree(out)

    # Verify everything first: the feature set (executed_action or not) depends on all
    # episodes, and nothing is written for a dataset that has no readable episode.
    order = {name: i for i, name in enumerate(SPLIT_ORDER)}
    entries = sorted(meta["episodes"],
                     key=lambda e: (order.get(e.get("split"), len(order)), e["index"]))
    good, skipped = [], []
    for e in entries:
        try:
            # Read again when converting, so that one episode at a time is in memory.
            t = read_episode(data, e, res, steps, scenario)
            good.append((e, "executed" in t))
        except CorruptEpisode as err:
            log.warning("skipping episode %s: %s", e.get("index"), err)
            skipped.append((e.get("index"), str(err)))
    if not good:
        raise ValueError(f"{data}: no readable episode ({len(skipped)} skipped)")
    has_executed = [x for _, x in good]
    executed = all(has_executed)
    if any(has_executed) and not executed:
        log.warning("only %d of %d episodes store the executed command: executed_action left out",
                    sum(has_executed), len(good))

    import datasets

    bars_were_off = datasets.are_progress_bars_disabled()
    datasets.disable_progress_bars()  # one bar, over episodes: not one per episode's parquet
    try:
        return _write(data, out, repo_id, vcodec, progress, meta, good, skipped, executed)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)  # no half-written dataset left behind
        raise
    finally:
        if not bars_were_off:
            datasets.enable_progress_bars()


def _write(data, out, repo_id, vcodec, progress, meta, good, skipped, executed) -> dict:
    from ledataset.datasets.lerobot_dataset import LeRobotDataset
    from ledataset.datasets.utils import write_info

    res, steps, scenario = int(meta["res"]), meta.get("steps"), meta.get("scenario")
    fps = meta_fps(meta)
    ds = LeRobotDataset.create(repo_id=repo_id, fps=fps, features=features(res, executed),
                               root=out, robot_type=ROBOT_TYPE, use_videos=True, vcodec=vcodec)
    sources, counts = [], {}
    for lr_index, (e, _) in enumerate(_progress(good, len(good), progress)):
        t = read_episode(data, e, res, steps, scenario)
        task = task_string(scenario, e["task"])
        target = t["target"] if "target" in t else t["rgb"][-1]
        for i in range(t["rgb"].shape[0]):
            frame = {
                "observation.images.camera": t["rgb"][i],
                "observation.images.goal": target,
                "observation.state": t["joints"][i],
                "action": t["cmd"][i],
                "truth.ee": t["ee"][i],
                "truth.object": t["obj"][i],
                "truth.goal": t["goal"][i],
                "truth.fingers": t["finger"][i],
                "task": task,
            }
            if executed:
                frame["executed_action"] = t["executed"][i]
            ds.add_frame(frame)
        _quiet_libav()
        ds.save_episode(parallel_encoding=False)
        split = e.get("split", "train")
        counts[split] = counts.get(split, 0) + 1
        sources.append({"episode_index": lr_index, "source_index": e["index"],
                        "seed": e.get("seed"), "layout": e.get("layout"), "task": e["task"],
                        "split": split, "success": e.get("success")})
    ds.finalize()

    # LeRobot moves its videos out of temporary files, which are private (0600).
    umask = os.umask(0)
    os.umask(umask)
    for folder, _, files in os.walk(os.path.join(out, "videos")):
        for name in files:
            os.chmod(os.path.join(folder, name), 0o666 & ~umask)

    # LeRobot's writer calls everything "train"; say which episodes are which.
    splits = _split_ranges(counts)
    ds.meta.info["splits"] = splits
    write_info(ds.meta.info, ds.root)
    with open(os.path.join(out, "meta", "geeco.json"), "w") as f:
        # Every setting of the recording (noise, on-policy source, backdrop, push finish, ...),
        # whatever the recorder adds later: what made the data goes with it.
        settings = {k: v for k, v in meta.items() if k != "episodes"}
        json.dump({"source": os.path.abspath(data), **settings, "fps": fps,
                   "skipped": [{"index": i, "reason": r} for i, r in skipped],
                   "episodes": sources}, f, indent=2)
    return {"episodes": len(good), "frames": int(ds.meta.total_frames), "skipped": skipped,
            "splits": splits, "executed": executed, "info": ds.meta.info}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m geeco_models.to_lerobot",
        description="Export a hil_sim demonstration dataset as a LeRobot v3.0 dataset "
                    f"(needs the optional dependencies: {INSTALL}).")
    p.add_argument("--data", required=True, help="dataset folder written by `hil_sim record` "
                   "or `hil_sim collect` (meta.json + episodes/)")
    p.add_argument("--out", required=True, help="LeRobot dataset folder to create")
    p.add_argument("--repo-id", default=None,
                   help="repo_id recorded in the dataset (default: geeco/<DATA folder name>)")
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists")
    p.add_argument("--vcodec", default="h264", choices=VCODECS,
                   help="video codec (default h264; LeRobot's own default is libsvtav1)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        s = convert(a.data, a.out, a.repo_id, a.overwrite, a.vcodec, progress=not a.quiet)
    except ImportError as e:
        print(f"error: {e}; the export needs lerobot-dataset: {INSTALL}", file=sys.stderr)
        return 1
    except (FileExistsError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    split_text = ", ".join(f"{k} {v}" for k, v in s["splits"].items())
    print(f"{a.out}: {s['episodes']} episodes, {s['frames']} frames at {s['info']['fps']} fps "
          f"({split_text}); {len(s['skipped'])} skipped"
          + ("; executed_action included" if s["executed"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
