"""models/scripts/label_audit.py: its statistics on episodes whose labels are known."""

import importlib.util
import json
import os

import numpy as np
from safetensors.numpy import save_file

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
    (d / "episodes").mkdir(parents=True)
    ep = episode(obj, ee, cmd, executed)
    ep["goal"][:] = [1.2, 0.5, audit.TABLE_Z]
    save_file(ep, str(d / "episodes" / "ep_000000.safetensors"))
    (d / "meta.json").write_text(json.dumps({"scenario": "goal2cube2-push", "on_policy": {}}))
    assert audit.main([str(d)]) == 0
    out = capsys.readouterr().out
    assert "label rises / executed rises: 50.0 % / 0.0 %" in out
    assert "median cosine / share < 0: 1.00 / 25.0 %" in out
