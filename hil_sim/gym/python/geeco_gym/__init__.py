"""Gymnasium environments over hil_sim, the MuJoCo Fetch simulator of geeco.

Importing the package registers one environment id per hil_sim scenario::

    geeco/Goal1Cube1-v0      geeco/Goal2Cube2Pick-v0  geeco/Goal2Cube2Push-v0
    geeco/FgClutter-v0       geeco/BgPrisma-v0        geeco/NutOnCone-v0
    geeco/BallInCup-v0

e.g. ``gymnasium.make("geeco/Goal2Cube2Pick-v0", res=64)``. See :class:`geeco_gym.env.GeecoEnv`.
"""

import gymnasium

from . import _native
from .env import EVAL_STEPS, GeecoEnv, gripper_command

__all__ = ["GeecoEnv", "ENV_IDS", "EVAL_STEPS", "gripper_command", "env_id"]


def env_id(stem: str) -> str:
    """The registered id of a scenario's CamelCase stem: ``Goal2Cube2Pick`` -> ``geeco/Goal2Cube2Pick-v0``."""
    return f"geeco/{stem}-v0"


#: Registered id -> hil_sim scenario name.
ENV_IDS = {env_id(stem): name for stem, name in _native.scenarios()}

for _id, _name in ENV_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="geeco_gym.env:GeecoEnv",
            kwargs={"scenario": _name},
            max_episode_steps=EVAL_STEPS,
        )
