"""models/scripts/closed_loop_trace.py: a policy in the gym beside the relabelling expert.

Runs the tiny 64 px GEECO-F test model (tests/data) for a few steps: the trace holds one
policy and one expert command per step, the deadband holds every small move, and the summary
names the trial's outcome.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import gymnasium
import numpy as np
import onnxruntime as ort
import pytest

import geeco_gym  # noqa: F401  (registers the ids)

ROOT = Path(__file__).resolve().parents[3]
MODEL = ROOT / "tests" / "data" / "tiny64_geeco-f.onnx"


def load_trace():
    spec = importlib.util.spec_from_file_location(
        "closed_loop_trace", ROOT / "models" / "scripts" / "closed_loop_trace.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def trace():
    return load_trace()


def env(steps):
    return gymnasium.make("geeco/Goal2Cube2Push-v0", res=64, max_steps=steps,
                          max_episode_steps=steps, terminate_on_success=False)


def test_one_policy_and_one_expert_command_per_step(trace):
    sess = ort.InferenceSession(str(MODEL), providers=["CPUExecutionProvider"])
    r = trace.run_trial(sess, env(4), "val", 7, 0, 4)
    assert r["policy"].shape == r["expert"].shape == (4, 4)
    assert r["ee"].shape == r["obj"].shape == r["goal"].shape == r["other"].shape == (4, 3)
    assert np.all(np.isfinite(r["other"]))  # a two-cube scene: the other cube is traced
    assert np.all(np.abs(r["policy"][:, :3]) <= 1.0)
    # The expert's first command of a push task heads for the cube: it moves.
    assert np.abs(r["expert"][0, :3]).max() > 0.1
    line = trace.summarise(0, r)
    assert line.startswith("trial   0: ") and ("success" in line or "FAIL" in line)


def test_a_deadband_above_every_move_holds_the_arm(trace):
    sess = ort.InferenceSession(str(MODEL), providers=["CPUExecutionProvider"])
    free = trace.run_trial(sess, env(3), "val", 7, 0, 3)
    held = trace.run_trial(sess, env(3), "val", 7, 0, 3,
                           deadband=float(np.abs(free["policy"][:, :3]).max()) + 1e-3)
    assert np.all(held["policy"][:, :3] == 0.0)
    # The gripper command is the policy's all the same (the first step sees the same inputs).
    assert held["policy"][0, 3] == free["policy"][0, 3]


def test_the_script_traces_with_the_models_own_deadband(tmp_path, trace, monkeypatch):
    import shutil
    import sys

    sys.path.insert(0, str(ROOT / "models"))
    from geeco_models.export import set_deadband

    model = tmp_path / "held.onnx"
    shutil.copyfile(MODEL, model)
    set_deadband(str(model), 0.99)  # above any move the tiny model makes
    out = tmp_path / "trace.npz"
    monkeypatch.setattr(sys, "argv", ["closed_loop_trace.py", "--onnx", str(model), "--trials", "0",
                                      "--steps", "3", "--out", str(out)])
    trace.main()
    assert np.all(np.load(out)["0_policy"][:, :3] == 0.0)
