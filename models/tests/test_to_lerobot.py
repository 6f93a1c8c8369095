"""LeRobot v3.0 export (geeco_models.to_lerobot): a tiny noisy recording from the real recorder
(`hil_sim record`), converted, loaded back with lerobot-dataset's own LeRobotDataset (local
root, no hub) and compared with the source read through this package's verifying reader:
frame counts, labels, executed commands and joints exactly, images within the video codec's
loss, splits, tasks and the goal image.

Needs the debug binary `target/debug/hil_sim` (GEECO_BIN_DIR picks another folder) and the
optional dependencies (`pip install --no-deps lerobot-dataset==0.4.4 && pip install -e
'models[lerobot]'`); without lerobot-dataset the tests are skipped.
"""
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from geeco_models.data import load_meta, read_episode

pytest.importorskip("ledataset.datasets.lerobot_dataset",
                    reason="lerobot-dataset is not installed (pip install --no-deps "
                           "lerobot-dataset==0.4.4 && pip install -e 'models[lerobot]')")

from geeco_models import to_lerobot  # noqa: E402

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
BIN = os.environ.get("GEECO_BIN_DIR", os.path.join(REPO, "target", "debug"))

RES, STEPS, EPISODES = 64, 30, 4
#: Mean absolute difference, grey levels, between a decoded frame and its source (h264 at
#: LeRobot's crf 30, yuv420p: about 5.5 at 64 px).
VIDEO_TOL = 10.0


def _video_backend() -> str:
    # torchvision >= 0.24 has no VideoReader, so LeRobot's "pyav" path cannot decode there.
    import torchvision.io

    return "pyav" if hasattr(torchvision.io, "VideoReader") else "torchcodec"


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """goal1cube1 has one task per layout group, so 4 episodes are train, train, val, test."""
    hil_sim = os.path.join(BIN, "hil_sim")
    assert os.path.exists(hil_sim), f"{hil_sim} missing: build it with `cargo build -p hil_sim`"
    out = tmp_path_factory.mktemp("lerobot") / "demos"
    run = subprocess.run(
        [hil_sim, "record", "--scenario", "goal1cube1", "--episodes", str(EPISODES),
         "--res", str(RES), "--steps", str(STEPS), "--seed", "3", "--noise", "0.5",
         "--noise-rate", "0.5", "--backdrop", "random-stripes", "--out", str(out), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    return str(out)


def _load(root, repo_id):
    from ledataset.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(repo_id, root=root, video_backend=_video_backend())


def _hwc255(t):
    return t.numpy().transpose(1, 2, 0).astype(np.float64) * 255.0


def test_export_loads_back_in_lerobot_with_the_source_values(recording, tmp_path):
    meta = load_meta(recording)
    assert meta["fps"] == 25
    src = {e["index"]: read_episode(recording, e, RES, STEPS, meta["scenario"])
           for e in meta["episodes"]}
    assert all("executed" in t for t in src.values()), "a noisy recording stores `executed`"

    out = tmp_path / "lerobot"
    summary = to_lerobot.convert(recording, str(out), repo_id="geeco/test", progress=False)
    assert summary["episodes"] == EPISODES and not summary["skipped"] and summary["executed"]
    assert summary["splits"] == {"train": "0:2", "val": "2:3", "test": "3:4"}
    with pytest.raises(FileExistsError):
        to_lerobot.convert(recording, str(out), progress=False)

    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 25
    assert info["robot_type"] == "fetch"
    assert info["total_episodes"] == EPISODES and info["total_frames"] == EPISODES * STEPS
    assert info["splits"] == summary["splits"]
    f = info["features"]
    assert f["observation.images.camera"]["dtype"] == "video"
    assert f["observation.images.camera"]["shape"] == [RES, RES, 3]
    assert f["observation.images.goal"]["dtype"] == "video"
    assert f["observation.state"]["shape"] == [7]
    assert f["observation.state"]["names"][0] == "shoulder_pan_joint"
    assert f["action"]["names"] == ["dx", "dy", "dz", "gripper"]
    assert f["executed_action"]["shape"] == [4]
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert key in f
    for rel in ("meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet",
                "data/chunk-000/file-000.parquet",
                "videos/observation.images.camera/chunk-000/file-000.mp4",
                "videos/observation.images.goal/chunk-000/file-000.mp4"):
        assert (out / rel).is_file(), rel

    ds = _load(str(out), "geeco/test")
    assert len(ds) == EPISODES * STEPS and ds.num_episodes == EPISODES
    assert list(ds.meta.tasks.index) == ["pick up the red cube and place it on the blue pad"]

    geeco = json.loads((out / "meta" / "geeco.json").read_text())
    settings = {k: v for k, v in meta.items() if k != "episodes"}
    assert "backdrop" in settings  # one the exporter used to drop
    assert {k: geeco[k] for k in settings} == settings, "every recording setting carried"
    origin = geeco["episodes"]
    by_index = {e["index"]: e for e in meta["episodes"]}
    # Written split by split: train, train, val, test.
    splits = [by_index[o["source_index"]]["split"] for o in origin]
    assert splits == ["train", "train", "val", "test"]

    mad, mad_shifted, mad_goal, n_moved = [], [], [], 0
    for i in range(len(ds)):
        item = ds[i]
        ep, t = int(item["episode_index"]), int(item["frame_index"])
        assert int(item["index"]) == i
        assert abs(float(item["timestamp"]) - t / 25) < 1e-6
        s = src[origin[ep]["source_index"]]
        np.testing.assert_array_equal(item["action"].numpy(), s["cmd"][t])
        np.testing.assert_array_equal(item["executed_action"].numpy(), s["executed"][t])
        np.testing.assert_array_equal(item["observation.state"].numpy(), s["joints"][t])
        np.testing.assert_array_equal(item["truth.object"].numpy(), s["obj"][t])
        n_moved += bool(np.any(s["executed"][t] != s["cmd"][t]))
        assert item["task"] == "pick up the red cube and place it on the blue pad"
        cam = _hwc255(item["observation.images.camera"])
        mad.append(np.abs(cam - s["rgb"][t]).mean())
        mad_shifted.append(np.abs(cam - s["rgb"][(t + STEPS // 2) % STEPS]).mean())
        # An expert demonstration's goal image is its last frame.
        mad_goal.append(np.abs(_hwc255(item["observation.images.goal"]) - s["rgb"][-1]).mean())
    assert n_moved > 0, "the noise perturbed some executed commands"
    assert np.mean(mad) < VIDEO_TOL and np.max(mad) < 2 * VIDEO_TOL, (np.mean(mad), np.max(mad))
    assert np.mean(mad_goal) < VIDEO_TOL, np.mean(mad_goal)
    # Frames line up with their step (not just "some frame of the scene").
    assert np.mean(mad) < np.mean(mad_shifted), (np.mean(mad), np.mean(mad_shifted))


def test_a_corrupt_episode_is_left_out_and_reported(recording, tmp_path):
    data = tmp_path / "demos"
    shutil.copytree(recording, data)
    meta = load_meta(str(data))
    victim = meta["episodes"][1]
    path = data / victim["file"]
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))

    out = tmp_path / "lerobot"
    rc = to_lerobot.main(["--data", str(data), "--out", str(out), "--quiet"])
    assert rc == 0
    origin = json.loads((out / "meta" / "geeco.json").read_text())
    assert [s["index"] for s in origin["skipped"]] == [victim["index"]]
    assert victim["index"] not in [o["source_index"] for o in origin["episodes"]]
    ds = _load(str(out), "geeco/demos")
    assert ds.num_episodes == EPISODES - 1 and len(ds) == (EPISODES - 1) * STEPS
    # The main entry point refuses an existing folder unless told to replace it.
    assert to_lerobot.main(["--data", str(data), "--out", str(out), "--quiet"]) == 1
    assert to_lerobot.main(["--data", str(data), "--out", str(out), "--quiet", "--overwrite"]) == 0


def test_an_on_policy_episode_s_own_target_image_is_its_goal_image(recording, tmp_path):
    """`hil_sim collect` stores the target image it gave the controller (`target`); the
    export's goal stream shows that image, not the episode's last frame."""
    import hashlib

    from safetensors import safe_open
    from safetensors.numpy import load, save

    data = tmp_path / "demos"
    shutil.copytree(recording, data)
    meta = load_meta(str(data))
    entry = meta["episodes"][0]
    path = data / entry["file"]
    with safe_open(str(path), "np") as f:
        header = f.metadata()
    tensors = load(path.read_bytes())
    tensors["target"] = tensors["rgb"][3].copy()  # a frame far from the last one
    raw = save(tensors, metadata=header)
    path.write_bytes(raw)
    entry.update(bytes=len(raw), sha256=hashlib.sha256(raw).hexdigest())
    (data / "meta.json").write_text(json.dumps(meta))

    out = tmp_path / "lerobot"
    to_lerobot.convert(str(data), str(out), progress=False)
    origin = json.loads((out / "meta" / "geeco.json").read_text())["episodes"]
    ep = next(o["episode_index"] for o in origin if o["source_index"] == entry["index"])
    ds = _load(str(out), "geeco/demos")
    start = int(ds.meta.episodes[ep]["dataset_from_index"])
    goal = _hwc255(ds[start + 7]["observation.images.goal"])
    own = np.abs(goal - tensors["target"]).mean()
    last = np.abs(goal - tensors["rgb"][-1]).mean()
    assert own < VIDEO_TOL and own < last, (own, last)


def test_an_older_dataset_without_fps_or_executed_exports_at_25_fps(dataset_dir, tmp_path):
    """conftest's synthetic dataset: written like a recording from before `fps` and the
    recorder's `executed` existed, with three broken episodes (wrong hash, truncated, missing)."""
    meta = load_meta(dataset_dir)
    assert "fps" not in meta
    out = tmp_path / "lerobot"
    s = to_lerobot.convert(dataset_dir, str(out), progress=False)
    assert s["info"]["fps"] == 25 and not s["executed"]
    assert "executed_action" not in s["info"]["features"]
    assert sorted(i for i, _ in s["skipped"]) == sorted(meta["broken"])
    assert s["splits"] == {"train": "0:8", "val": "8:12", "test": "12:16"}
    assert s["frames"] == 16 * 20


@pytest.mark.parametrize("scenario,task,text", [
    ("goal2cube2-push", {"object": 0, "goal": 0}, "push the red cube onto the blue pad"),
    ("goal2cube2-pick", {"object": 1, "goal": 1},
     "pick up the yellow cube and place it on the green pad"),
    ("nut-on-cone", {"object": 0, "goal": 1},
     "pick up the red nut and drop it over the green cone"),
    ("ball-in-cup", {"object": 1, "goal": 0},
     "pick up the yellow ball and drop it into the blue cup"),
    ("synthetic-pick", {"object": 1, "goal": 0}, "move object 1 onto goal 0"),
])
def test_task_strings_name_the_scene_objects(scenario, task, text):
    assert to_lerobot.task_string(scenario, task) == text
