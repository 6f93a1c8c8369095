"""models/scripts/label_audit.py: its statistics on episodes whose labels are known."""

import hashlib
import importlib.util
import json
import os

import numpy as np
import pytest
from safetensors.numpy import save

SCRIPT = os.path.join(os.path.dirname(__file__), "..", "scripts", "label_audit.py")
spec = importlib.util.spec_from_file_location("label_audit", SCRIPT)
audit = importlib.util.module_from_spec(spec)
spec.loader.exec_module(audit)

Z = audit.TABLE_Z + audit.CUBE_HALF  # a cube's centre resting on the table


def episode(obj, ee, cmd, executed):
    n = len(obj)
    goal = np.tile([1.4, 0.5, audit.TABLE_Z], (n, 1))
    return {k: np.asarray(v, np.float32) for k, v in
            dict(obj=obj, ee=ee, goal=goal, cmd=cmd, executed=executed).items()}


def test_a_close_that_lifts_the_cube_but_is_labelled_open_is_counted():
    # Near the cube on the table, the policy closes (executed -1) and the cube is lifted two
    # steps later; the label said open at the close.
    obj = [[1.2, 0.8, Z]] * 3 + [[1.2, 0.8, Z + 0.05]] * 2
    ee = [[1.2, 0.8, Z + 0.01]] * 3 + [[1.2, 0.8, Z + 0.05]] * 2
    cmd = [[0, 0, -0.1, 1]] * 3 + [[0, 0, 0.1, -1]] * 2
    executed = [[0, 0, -0.1, -1]] * 5
    rows = dict(audit.pick([episode(obj, ee, cmd, executed)]))
    assert rows["gripper label within 3 cm of the cube on the table"] == "0.0 / 0.0 / 100.0"
    closes = rows["executed closes near the cube: lifted within 15 steps / label also close"]
    assert closes == "100.0 % / 0.0 % of 3"
    assert rows["gripper label carrying (close / no-op / open %)"] == "100.0 / 0.0 / 0.0"


def test_push_rises_and_opposite_moves_are_counted(tmp_path, capsys):
    # At pushing height behind the cube: the label rises and points back on half the steps.
    n = 4
    obj = [[1.2, 0.5, Z]] * n  # already on the goal: a successful episode
    ee = [[1.1, 0.5, Z]] * n
    cmd = [[0.5, 0, 0.5, -1], [-0.5, 0, 0.5, -1], [0.5, 0, 0, -1], [0.5, 0, 0, -1]]
    executed = [[0.5, 0, 0, -1]] * n
    d = tmp_path / "push"
    ep = episode(obj, ee, cmd, executed)
    ep["goal"][:] = [1.2, 0.5, audit.TABLE_Z]
    write_dataset(d, "goal2cube2-push", ep)
    assert audit.main([str(d)]) == 0
    out = capsys.readouterr().out
    assert "label rises / executed rises: 50.0 % / 0.0 %" in out
    assert "median cosine / share < 0: 1.00 / 25.0 %" in out


def write_dataset(d, scenario, ep, res=4):
    """One on-policy episode in the recorder's format, so label_audit's verifying reader takes it."""
    n = len(ep["obj"])
    full = dict(ep, rgb=np.zeros((n, res, res, 3), np.uint8), joints=np.zeros((n, 7), np.float32),
                grip_class=np.zeros(n, np.int64), finger=np.zeros((n, 2), np.float32),
                target=np.zeros((res, res, 3), np.uint8))
    raw = save(full)
    (d / "episodes").mkdir(parents=True)
    (d / "episodes" / "ep_000000.safetensors").write_bytes(raw)
    entry = {"index": 0, "file": "episodes/ep_000000.safetensors", "bytes": len(raw),
             "sha256": hashlib.sha256(raw).hexdigest()}
    (d / "meta.json").write_text(json.dumps({"format": "geeco-demos", "version": 1,
                                             "scenario": scenario, "res": res, "steps": n,
                                             "on_policy": {}, "episodes": [entry]}))


def test_a_corrupt_episode_is_refused_by_name(tmp_path):
    n = 2
    d = tmp_path / "bad"
    write_dataset(d, "goal2cube2-push", episode([[1.2, 0.5, Z]] * n, [[1.1, 0.5, Z]] * n,
                                                [[0.5, 0, 0, -1]] * n, [[0.5, 0, 0, -1]] * n))
    f = d / "episodes" / "ep_000000.safetensors"
    f.write_bytes(f.read_bytes()[:-1] + b"x")
    with pytest.raises(SystemExit, match=r"ep_000000\.safetensors: sha256"):
        audit.main([str(d)])
