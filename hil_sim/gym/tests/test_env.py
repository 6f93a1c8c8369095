"""geeco_gym against gymnasium's checker and against hil_sim itself.

Run from the repository root (after `maturin develop --release` in hil_sim/gym):

    .venv/bin/python -m pytest hil_sim/gym/tests -q

The frame comparison runs the `hil_sim` binary (HIL_SIM, else target/release/hil_sim, else
target/debug/hil_sim); it is skipped, saying so, when none is built.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import geeco_gym

ROOT = Path(__file__).resolve().parents[3]
# Trials per scenario for the expert's rate: about 0.2-0.4 s each on one core.
EXPERT_TRIALS = int(os.environ.get("GEECO_GYM_EXPERT_TRIALS", "25"))
# `hil_sim expert --episodes 200 --seed 0` (RESULTS.md, "The scripted expert"): place / push.
EXPERT_RATE = {"goal2cube2-pick": (200, 200), "goal2cube2-push": (199, 200)}


def wilson95(k: int, n: int) -> tuple[float, float]:
    """95 % Wilson score interval, as hil_sim's metrics::wilson95."""
    z = 1.959963984540054
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (0.0 if k == 0 else max(centre - half, 0.0), 1.0 if k == n else min(centre + half, 1.0))


def hil_sim_binary() -> Path | None:
    for candidate in (os.environ.get("HIL_SIM"), ROOT / "target/release/hil_sim", ROOT / "target/debug/hil_sim"):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    return None


def test_registers_every_scenario():
    ids = {i for i in gymnasium.registry if i.startswith("geeco/")}
    assert {"geeco/Goal2Cube2Pick-v0", "geeco/Goal2Cube2Push-v0", "geeco/Goal1Cube1-v0",
            "geeco/FgClutter-v0", "geeco/BgPrisma-v0", "geeco/NutOnCone-v0",
            "geeco/BallInCup-v0"} <= ids
    assert gymnasium.spec("geeco/Goal2Cube2Pick-v0").max_episode_steps == 200


@pytest.mark.parametrize("env_id", ["geeco/Goal2Cube2Pick-v0", "geeco/Goal2Cube2Push-v0"])
def test_check_env(env_id):
    env = gymnasium.make(env_id, res=64, render_mode="rgb_array")
    try:
        check_env(env.unwrapped)
        obs, _ = env.reset(seed=3)
        assert np.array_equal(env.render(), obs["image"])
    finally:
        env.close()


def test_spaces_and_resolutions():
    for res in (64, 128):
        env = gymnasium.make("geeco/Goal2Cube2Push-v0", res=res)
        obs, info = env.reset(seed=1)
        assert obs["image"].shape == obs["goal_image"].shape == (res, res, 3)
        assert obs["image"].dtype == np.uint8 and obs["joints"].dtype == np.float32
        assert obs in env.observation_space
        assert env.action_space == gymnasium.spaces.Box(-1, 1, (4,), np.float32)
        assert set(info) >= {"reach", "pick", "place", "push", "is_success", "episode_seed"}
        env.close()
    with pytest.raises(ValueError):
        gymnasium.make("geeco/Goal2Cube2Push-v0", res=100)


def test_the_workspace_view_shows_the_same_episode_closer():
    frames = {}
    for view in ("paper", "workspace"):
        env = gymnasium.make("geeco/Goal2Cube2Push-v0", res=64, view=view)
        obs, info = env.reset(options={"split": "test", "dataset_seed": 7, "index": 0})
        assert env.unwrapped.view == view
        frames[view] = (obs["image"], obs["goal_image"], info["episode_seed"])
        env.close()
    (pi, pg, ps), (wi, wg, ws) = frames["paper"], frames["workspace"]
    assert ps == ws and not np.array_equal(pi, wi) and not np.array_equal(pg, wg)
    with pytest.raises(ValueError, match="unknown view 'zoom'; one of: paper, workspace"):
        gymnasium.make("geeco/Goal2Cube2Push-v0", view="zoom")


def test_gripper_mapping():
    g = geeco_gym.gripper_command
    assert [g(-1), g(-0.5), g(-0.49), g(0), g(0.49), g(0.5), g(1)] == [-1, -1, 0, 0, 0, 1, 1]


def test_seeding_follows_eval_split_any():
    env = gymnasium.make("geeco/Goal2Cube2Pick-v0", res=64).unwrapped
    _, a0 = env.reset(seed=11)
    _, a1 = env.reset()
    _, b0 = env.reset(options={"split": "any", "dataset_seed": 11, "index": 0})
    _, b1 = env.reset(options={"split": "any", "dataset_seed": 11, "index": 1})
    assert a0["episode_seed"] == b0["episode_seed"] and a1["episode_seed"] == b1["episode_seed"]
    assert a0["episode_seed"] != a1["episode_seed"]
    _, t = env.reset(options={"split": "test", "dataset_seed": 7, "index": 0})
    # hil_sim eval/trials.rs test: the first test trial of seed 7 is dataset episode 12
    # (layout group 3, the first test group, four tasks per layout).
    assert (t["dataset_index"], t["layout_group"], t["split"]) == (12, 3, "test")
    env.close()


@pytest.mark.parametrize("scenario,objects", [("goal2cube2-push", 2), ("goal1cube1", 1)])
def test_truth_names_the_other_object_where_there_is_one(scenario, objects):
    env = geeco_gym.GeecoEnv(scenario, res=64)
    env.reset(options={"split": "test", "dataset_seed": 7, "index": 0})
    t = env.truth()
    if objects == 2:
        assert t["other"].shape == (3,)
        assert np.linalg.norm(t["other"][:2] - t["obj"][:2]) > 0.05  # another cube
    else:
        assert t["other"] is None
    env.close()


def test_success_terminates_with_reward():
    env = gymnasium.make("geeco/Goal2Cube2Push-v0", res=64)
    env.reset(options={"split": "test", "dataset_seed": 7, "index": 0})
    rewards, terminated, truncated = [], False, False
    while not (terminated or truncated):
        _, r, terminated, truncated, info = env.step(env.unwrapped.expert_action())
        rewards.append(r)
    assert terminated and not truncated and info["push"] and info["is_success"]
    assert rewards[-1] == 1.0 and sum(rewards) == 1.0
    env.close()


@pytest.mark.parametrize("scenario", ["goal2cube2-pick", "goal2cube2-push"])
def test_expert_through_the_env_matches_hil_sim_expert(scenario):
    """The relabelling expert drives EXPERT_TRIALS held-out test episodes (dataset seed 7) for
    the full 200 steps, judged on the last state as eval judges; its rate's 95 % Wilson
    interval must overlap that of `hil_sim expert` (RESULTS.md)."""
    env = geeco_gym.GeecoEnv(scenario, res=64, terminate_on_success=False)
    goal_key = "push" if env.skill == "push" else "place"
    successes = 0
    for k in range(EXPERT_TRIALS):
        env.reset(options={"split": "test", "dataset_seed": 7, "index": k})
        truncated = False
        while not truncated:
            _, _, _, truncated, info = env.step(env.expert_action())
        assert info["evaluations"] == 201
        successes += info[goal_key]
    env.close()
    lo, hi = wilson95(successes, EXPERT_TRIALS)
    ref_lo, ref_hi = wilson95(*EXPERT_RATE[scenario])
    print(f"{scenario}: expert through the env {successes}/{EXPERT_TRIALS} "
          f"[{100 * lo:.1f}, {100 * hi:.1f}] %, hil_sim expert [{100 * ref_lo:.1f}, {100 * ref_hi:.1f}] %")
    assert lo <= ref_hi and ref_lo <= hi


def test_first_frame_and_goal_match_hil_sim_record(tmp_path):
    """reset() of test trial 0 (dataset seed 7) against `hil_sim record --seed 7`, whose
    episode 12 is that trial: the first stored frame and joints are the reset state, and the
    last stored frame (step 99 of 100, no noise) is eval's target image."""
    binary = hil_sim_binary()
    if binary is None:
        pytest.skip("no hil_sim binary built (cargo build --release -p hil_sim, or set HIL_SIM)")
    from safetensors.numpy import load_file

    scenario, res, index = "goal2cube2-pick", 64, 12
    subprocess.run(
        [str(binary), "record", "--scenario", scenario, "--episodes", str(index + 1), "--res", str(res),
         "--seed", "7", "--out", str(tmp_path), "--quiet"],
        check=True, capture_output=True, cwd=ROOT,
    )
    entry = next(e for e in json.loads((tmp_path / "meta.json").read_text())["episodes"] if e["index"] == index)
    rec = load_file(str(tmp_path / entry["file"]))

    env = gymnasium.make("geeco/Goal2Cube2Pick-v0", res=res)
    obs, info = env.reset(options={"split": "test", "dataset_seed": 7, "index": 0})
    env.close()
    assert (info["dataset_index"], entry["split"]) == (index, "test")
    # The recorder kept its first attempt (the expert succeeded), which is the one eval serves.
    assert entry["seed"] == info["episode_seed"]
    assert (entry["task"]["object"], entry["task"]["goal"]) == (info["task_object"], info["task_goal"])
    assert np.array_equal(obs["image"], rec["rgb"][0])
    assert np.array_equal(obs["joints"], rec["joints"][0])
    assert np.array_equal(obs["goal_image"], rec["rgb"][-1])
