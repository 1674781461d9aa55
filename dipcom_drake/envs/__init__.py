"""Gymnasium environments of the four tasks (needs the ``gym`` extra: ``pip install -e .[gym]``).

    import gymnasium as gym
    import dipcom_drake.envs  # registers the ids below

    env = gym.make("dipcom_drake/Peg-v0", render_mode="rgb_array")
    env = gym.make("dipcom_drake/Peg-v0", scenario="my_peg.yaml")  # any scenario file

:class:`dipcom_drake.envs.cell_env.DipcomCellEnv` documents the observation, action, reward and
timeline; :class:`dipcom_drake.envs.policy_adapter.PolicyAdapter` drives an env with a trained
checkpoint as ``evaluate`` does.
"""

from __future__ import annotations

import gymnasium

# Environment id -> task name (an explicit registry).
ENV_IDS = {
    "dipcom_drake/Grinding-v0": "grinding",
    "dipcom_drake/Eraser-v0": "eraser",
    "dipcom_drake/Peg-v0": "peg",
    "dipcom_drake/PegCuboid-v0": "peg_cuboid",
}

ENTRY_POINT = "dipcom_drake.envs.cell_env:DipcomCellEnv"


def register_envs() -> None:
    """Registers the ids of ENV_IDS with Gymnasium (once)."""
    for env_id, task in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs={"task": task},
                               disable_env_checker=False)


register_envs()
