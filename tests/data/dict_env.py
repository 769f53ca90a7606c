"""A task whose observation is a Dict: Pendulum-v1 with its observation split into named parts.

``--env dict_env:DictPendulum-v0`` (with this folder on ``PYTHONPATH``) registers it on import.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class DictObservation(gym.ObservationWrapper):
    """Pendulum's (cos, sin, angular velocity) as {"angle": (cos, sin), "velocity": (w,)}."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.observation_space = spaces.Dict({
            "angle": spaces.Box(-1.0, 1.0, (2,), np.float32),
            "velocity": spaces.Box(-8.0, 8.0, (1,), np.float32),
        })

    def observation(self, observation: np.ndarray) -> dict[str, np.ndarray]:
        return {"angle": observation[:2].astype(np.float32), "velocity": observation[2:].astype(np.float32)}


def _make(**kwargs: object) -> gym.Env:
    return DictObservation(gym.make("Pendulum-v1", **kwargs))


if "DictPendulum-v0" not in gym.registry:
    gym.register("DictPendulum-v0", entry_point=_make, max_episode_steps=200)
