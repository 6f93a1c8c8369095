"""End to end: `hil_sim collect` (DAgger collection through the real geeco daemon, with the tiny
64 px test model) writes a dataset that this package's loader reads, with the stored target
image as I_T and the relabelling expert's commands as labels.

Needs the debug binaries `target/debug/hil_sim` and `target/debug/geeco`, which the README's test
command builds (`cargo test --workspace`) before it runs pytest; GEECO_BIN_DIR picks another
folder.
"""
import json
import os
import subprocess

import numpy as np

from geeco_models.data import DemoDataset, read_episode

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
BIN = os.environ.get("GEECO_BIN_DIR", os.path.join(REPO, "target", "debug"))


def test_collected_on_policy_episodes_load_with_their_own_target_image(tmp_path):
    hil_sim, geeco = os.path.join(BIN, "hil_sim"), os.path.join(BIN, "geeco")
    for b in (hil_sim, geeco):
        assert os.path.exists(b), f"{b} missing: build it with `cargo build --workspace` first"
    out = tmp_path / "onpolicy"
    run = subprocess.run(
        [hil_sim, "collect", "--model", "tests/data/tiny64_geeco-f.onnx",
         "--scenario", "goal2cube2-push", "--episodes", "2", "--beta", "0.3", "--seed", "7",
         "--steps", "40", "--out", str(out), "--geeco", geeco],
        cwd=REPO, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr

    meta = json.loads((out / "meta.json").read_text())
    assert meta["on_policy"]["beta"] == 0.3
    assert len(meta["episodes"]) == 2 and meta["steps"] == 40  # --steps: the expert data's length

    ds = DemoDataset([str(out)], split="train", variant="geeco-f")
    assert ds.n_episodes == 2 and not ds.skipped and len(ds) == 2 * meta["steps"]
    for i, entry in enumerate(meta["episodes"]):
        raw = read_episode(str(out), entry, ds.res, meta["steps"])
        # I_T is the target image the controller was given, not the episode's last frame.
        np.testing.assert_array_equal(ds.frames[ds.target_of_ep[i]],
                                      raw["target"].transpose(2, 0, 1))
        assert raw["executed"].shape == (meta["steps"], 4)
        # Labels are the expert's commands: gripper class g + 1, g in {-1, 0, 1}.
        np.testing.assert_array_equal(raw["grip_class"], raw["cmd"][:, 3].astype(np.int64) + 1)
    w = ds.window(1, 10)
    np.testing.assert_array_equal(w["target"], ds.frames[ds.target_of_ep[1]] / np.float32(255.0))
