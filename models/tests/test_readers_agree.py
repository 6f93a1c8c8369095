"""The two dataset readers agree: every broken dataset that this package's loader refuses or
skips, `hil_sim verify` (the Rust reader) refuses or reports bad too, and the other way round.

Needs `target/debug/hil_sim`, which the README's test command builds before pytest runs
(GEECO_BIN_DIR picks another folder).
"""
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from geeco_models import synth
from geeco_models.data import DemoDataset, load_meta

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
HIL_SIM = os.path.join(os.environ.get("GEECO_BIN_DIR", os.path.join(REPO, "target", "debug")),
                       "hil_sim")


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("clean"))
    synth.write_dataset(root, n_episodes=4, res=16, steps=20, seed=5)
    return root


def copy(clean, tmp_path, name):
    root = str(tmp_path / name)
    shutil.copytree(clean, root)
    with open(os.path.join(root, "meta.json")) as f:
        return root, json.load(f)


def store_meta(root, meta):
    with open(os.path.join(root, "meta.json"), "w") as f:
        json.dump(meta, f)


def rust_verify(root):
    assert os.path.exists(HIL_SIM), f"{HIL_SIM} missing: build it with `cargo build` first"
    r = subprocess.run([HIL_SIM, "verify", root], capture_output=True, text=True, timeout=120)
    return r.returncode, r.stdout + r.stderr


def python_skipped(root):
    """Indices the Python loader skips (it raises for a dataset it refuses whole)."""
    ds = DemoDataset(root, split=None, precompute="no")
    return sorted(i for i, _ in ds.skipped)


def test_a_clean_dataset_passes_both(clean):
    rc, out = rust_verify(clean)
    assert rc == 0, out
    assert python_skipped(clean) == []


@pytest.mark.parametrize("name,change,header", [
    ("nan_joint", lambda t: t["joints"].__setitem__((3, 2), np.nan), None),
    ("grip_class_7", lambda t: t["grip_class"].__setitem__(5, 7), None),
    ("nan_finger", lambda t: t["finger"].__setitem__((0, 0), np.inf), None),
    ("other_scenario", lambda t: None,
     {"geeco_episode": json.dumps({"scenario": "goal2cube2-push", "seed": 1})}),
])
def test_a_bad_episode_is_bad_for_both(clean, tmp_path, name, change, header):
    root, meta = copy(clean, tmp_path, name)
    synth.rewrite_episode(root, meta, 1, change, header)
    rc, out = rust_verify(root)
    assert rc == 1 and "episode 1:" in out and "3 of 4 episodes verified" in out, out
    assert python_skipped(root) == [1]


@pytest.mark.parametrize("name,edit", [
    ("listed_twice", lambda m: m["episodes"].append(dict(m["episodes"][0]))),
    ("another_episodes_file", lambda m: m["episodes"][1].update(file=m["episodes"][0]["file"])),
    ("outside_the_folder", lambda m: m["episodes"][1].update(file="../../etc/hostname")),
])
def test_a_bad_index_is_refused_by_both(clean, tmp_path, name, edit):
    root, meta = copy(clean, tmp_path, name)
    edit(meta)
    store_meta(root, meta)
    rc, out = rust_verify(root)
    assert rc == 1 and "meta.json" in out, out
    with pytest.raises(ValueError, match="meta.json"):
        load_meta(root)


def test_an_empty_dataset_is_refused_by_both(clean, tmp_path):
    root, meta = copy(clean, tmp_path, "empty")
    meta["episodes"] = []
    store_meta(root, meta)
    rc, out = rust_verify(root)
    assert rc == 1 and "no episodes" in out, out
    with pytest.raises(ValueError, match="no readable episode"):
        DemoDataset(root, split=None)
