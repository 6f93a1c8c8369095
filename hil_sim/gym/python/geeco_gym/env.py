"""The gymnasium environment: one hil_sim scenario, its camera and its metrics."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _native

#: Commands per evaluation episode (``hil_sim eval --steps`` default): the time limit.
EVAL_STEPS: int = _native.EVAL_STEPS
#: Metres of end-effector (mocap) motion per action unit (control.rs ``ACTION_SCALE``).
ACTION_SCALE: float = _native.ACTION_SCALE
#: Seconds per step (25 Hz).
CONTROL_DT: float = _native.CONTROL_DT

_SPLITS = ("train", "val", "test", "any")
_OPTION_KEYS = {"split", "dataset_seed", "index"}


def gripper_command(g: float) -> int:
    """The control interface's gripper command for action value ``g`` (the 4th component).

    ``g <= -0.5`` -> -1, close: the finger targets move 5 mm inwards from where the fingers are;
    ``-0.5 < g < 0.5`` -> 0, no-op: the finger targets stay where the fingers are;
    ``g >= 0.5`` -> +1, open: the finger targets move 5 cm outwards (clamped to the travel).

    So -1, 0 and 1 (the dataset's ``cmd[3]``, and the expert's) map to themselves.
    """
    g = float(g)
    if g != g:
        raise ValueError("gripper action is NaN")
    if g >= 0.5:
        return 1
    if g <= -0.5:
        return -1
    return 0


class GeecoEnv(gymnasium.Env):
    """A hil_sim scenario as a goal-conditioned gymnasium environment.

    Every episode is set up and stepped by hil_sim's own code, the code ``hil_sim eval`` serves
    episodes with (``hil_sim/gym/src/lib.rs``): the same episode seeds, the same target image,
    the same control interface, physics, camera and metrics.

    Observation (``Dict``):

    - ``image``: ``Box(0, 255, (res, res, 3), uint8)``, the external camera's frame of the
      current state, RGB, row 0 = top;
    - ``goal_image``: same space, the episode's target image, the one eval sends the controller:
      the last frame (step 99 of 100) of the scripted expert's demonstration of this episode;
    - ``joints``: ``Box(-inf, inf, (7,), float32)``, the arm's joint angles (rad),
      shoulder_pan .. wrist_roll.

    Action: ``Box(-1, 1, (4,), float32)``, ``(dx, dy, dz, g)`` as in the control interface
    (``hil_sim/src/control.rs``, docs/scene.md): the end-effector target moves to the gripper's
    current position plus ``ACTION_SCALE`` = 0.05 m per unit of ``(dx, dy, dz)`` (each clipped to
    [-1, 1]), orientation held pointing down; ``g`` is the gripper command,
    ``g <= -0.5`` close (-1), ``-0.5 < g < 0.5`` no-op (0), ``g >= 0.5`` open (+1)
    (:func:`gripper_command`). One step is 40 ms of simulated time (20 physics substeps).

    Reward: 1.0 when the task succeeds on the current state, else 0.0 (sparse). Success is
    hil_sim's place / push metric (``metrics.rs``): the task object is within 5 cm
    (horizontally) of the task goal; eval judges it on the last state of a 200-step episode.
    ``terminated`` is set on the first successful state (unless ``terminate_on_success=False``);
    ``truncated`` after ``max_steps`` commands (200, eval's default episode length; through
    ``gymnasium.make`` the registered ``max_episode_steps`` of 200 applies too, so pass both
    for longer episodes).
    Note the place metric is horizontal only: a pick-and-place episode can succeed while the
    object is still carried over its goal. With ``terminate_on_success=False`` an episode runs
    the full ``max_steps``, and the final ``info`` is exactly eval's result for the episode.

    ``info`` (reset and step): the metrics so far, as hil_sim computes them on every state from
    the reset on: ``reach``, ``pick``, ``place`` (pick-and-place scenarios), ``push`` (pushing),
    ``is_success`` (place or push on the current state), ``final_obj_goal_dist`` (m),
    ``min_ee_obj_dist`` (m), ``evaluations``, ``steps``; and which episode this is:
    ``episode_seed``, ``task_object``, ``task_goal``, ``split``, ``dataset_seed``, ``trial``,
    ``dataset_index``, ``layout_group`` (the last two ``None`` for split ``any``).

    ``view``: the camera view, ``"paper"`` (the paper's camera) or ``"workspace"`` (the same
    camera narrowed onto the spawn area; a model trained on it says so in ``geeco.view``).

    Which episode :meth:`reset` starts:

    - ``options={"split": "test", "dataset_seed": 7, "index": k}``: trial ``k`` (0-based) of
      ``hil_sim eval --split test --seed 7``, i.e. a held-out episode of the dataset
      ``hil_sim record --seed 7`` writes (split ``train``, ``val``, ``test`` or ``any``; defaults
      ``"test"``, 0, 0 as eval's);
    - ``seed=s`` alone: trial 0 of ``hil_sim eval --split any --seed s`` (a random layout and
      task from ``s``), and each later ``reset()`` without seed or options the next trial of that
      sequence; without any seed the sequence's seed is drawn from ``self.np_random``.

    :meth:`expert_action` gives the scripted expert's command for the current state
    (``Expert::relabel``, the relabelling expert of DAgger collection).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": round(1.0 / CONTROL_DT)}

    def __init__(
        self,
        scenario: str = "goal2cube2-pick",
        res: int = 64,
        render_mode: str | None = None,
        max_steps: int = EVAL_STEPS,
        terminate_on_success: bool = True,
        view: str = "paper",
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} not in {self.metadata['render_modes']}")
        supported = _native.supported_res()
        if res not in supported:
            raise ValueError(f"res {res} not supported; one of {supported}")
        self._native = _native.NativeEnv(scenario, int(res), view)
        self.scenario = self._native.scenario
        self.view = self._native.view
        self.skill = self._native.skill
        self.res = int(res)
        self.render_mode = render_mode
        self.max_steps = int(max_steps)
        self.terminate_on_success = bool(terminate_on_success)

        image = spaces.Box(0, 255, (self.res, self.res, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {
                "image": image,
                "goal_image": spaces.Box(0, 255, (self.res, self.res, 3), np.uint8),
                "joints": spaces.Box(-np.inf, np.inf, (7,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)

        # The `--split any` sequence that seedless resets walk: [seed, next trial].
        self._sequence: list[int] | None = None
        self._episode: dict[str, Any] = {}
        self._frame: np.ndarray | None = None
        self._goal: np.ndarray | None = None

    # --- gymnasium API -------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - _OPTION_KEYS
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)}; known: {sorted(_OPTION_KEYS)}")
        if options:
            split = options.get("split", "test")
            if split not in _SPLITS:
                raise ValueError(f"split {split!r} not in {_SPLITS}")
            dataset_seed = int(options.get("dataset_seed", 0))
            index = int(options.get("index", 0))
        else:
            if seed is not None:
                self._sequence = [int(seed), 0]
            elif self._sequence is None:
                self._sequence = [int(self.np_random.integers(2**63)), 0]
            split, (dataset_seed, index) = "any", self._sequence
            self._sequence[1] += 1
        if dataset_seed < 0 or index < 0:
            raise ValueError("dataset_seed and index must be non-negative")
        episode_seed, obj, goal, dataset_index, group = self._core.reset(split, dataset_seed, index)
        self._episode = {
            "episode_seed": episode_seed,
            "task_object": obj,
            "task_goal": goal,
            "split": split,
            "dataset_seed": dataset_seed,
            "trial": index,
            "dataset_index": dataset_index,
            "layout_group": group,
        }
        self._goal = self._image(self._core.goal_image())
        return self._observe(), self._info()

    def step(self, action):
        a = np.asarray(action, dtype=np.float32).reshape(4)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"non-finite action {a}")
        # float32 like the controller's Command; the control interface clips and scales it.
        self._core.step([float(x) for x in a[:3]], gripper_command(a[3]))
        obs, info = self._observe(), self._info()
        success = info["is_success"]
        terminated = bool(success and self.terminate_on_success)
        truncated = bool(not terminated and info["steps"] >= self.max_steps)
        return obs, 1.0 if success else 0.0, terminated, truncated, info

    def render(self):
        """The camera frame of the current state (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            if self.render_mode is None:
                gymnasium.logger.warn(
                    "render() called without a render_mode; make the env with render_mode='rgb_array'"
                )
            return None
        if self._frame is None:
            return self._image(self._core.frame())
        return self._frame.copy()

    def close(self):
        self._native = None

    # --- extras ----------------------------------------------------------------------------

    def expert_action(self) -> np.ndarray:
        """The scripted expert's command for the current state, in the action space.

        hil_sim's relabelling expert (``Expert::relabel``): the expert's phase is re-derived
        from the current ground truth, so the command is right from any state, the expert's own
        or a policy's. ``(dx, dy, dz)`` is the expert's proportional command clipped to [-1, 1]
        (the control interface clips it the same way, so the motion is unchanged); ``g`` is its
        gripper command, -1 (close), 0 (no-op) or +1 (open).
        """
        delta, grip = self._core.expert_action()
        return np.array([*np.clip(delta, -1.0, 1.0), grip], dtype=np.float32)

    def truth(self) -> dict[str, np.ndarray | None]:
        """Ground truth of the current state (world frame, m): for analysis, not for a policy.
        ``other`` is the centre of the scene's other task object, None where it has one only."""
        ee, obj, goal, finger, other = self._core.truth()
        return {"ee": np.array(ee), "obj": np.array(obj), "goal": np.array(goal),
                "finger": np.array(finger), "other": None if other is None else np.array(other)}

    # --- internals ---------------------------------------------------------------------------

    @property
    def _core(self):
        if self._native is None:
            raise RuntimeError("the environment is closed")
        return self._native

    def _image(self, data: bytes) -> np.ndarray:
        return np.frombuffer(data, np.uint8).reshape(self.res, self.res, 3).copy()

    def _observe(self) -> dict[str, np.ndarray]:
        self._frame = self._image(self._core.frame())
        return {
            "image": self._frame.copy(),
            "goal_image": self._goal.copy(),
            "joints": np.array(self._core.joints(), dtype=np.float32),
        }

    def _info(self) -> dict[str, Any]:
        reach, pick, goal, final_dist, min_dist, evaluations = self._core.metrics()
        return {
            "reach": reach,
            "pick": pick,
            "place": self.skill == "pick_place" and goal,
            "push": self.skill == "push" and goal,
            "is_success": goal,
            "final_obj_goal_dist": final_dist,
            "min_ee_obj_dist": min_dist,
            "evaluations": evaluations,
            "steps": self._core.steps(),
            **self._episode,
        }
