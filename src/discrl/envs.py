"""Environment construction and checks: Gymnasium tasks with flat Box observations and actions."""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv

__all__ = ["EnvError", "check_env_id", "make_vec_env", "PAPER_TASKS"]

# The paper's tasks in today's versions (SPEC section 5), with the paper's budgets.
PAPER_TASKS: dict[str, int] = {
    "Hopper-v5": 1_000_000,
    "Walker2d-v5": 1_000_000,
    "HalfCheetah-v5": 3_000_000,
    "Ant-v5": 3_000_000,
    "Humanoid-v5": 10_000_000,
    "HumanoidStandup-v5": 10_000_000,
    "BipedalWalker-v3": 3_000_000,
    "BipedalWalkerHardcore-v3": 3_000_000,
}


class EnvError(ValueError):
    """The environment id is unknown or its spaces are not supported."""


def _make(env_id: str) -> gym.Env:
    if env_id == "BipedalWalkerHardcore-v3":
        return gym.make("BipedalWalker-v3", hardcore=True)
    return gym.make(env_id)


def check_env_id(env_id: str) -> tuple[int, int]:
    """Build one instance and check it; return ``(obs_dim, act_dim)`` or raise ``EnvError``."""
    if env_id != "BipedalWalkerHardcore-v3" and env_id not in gym.registry:
        raise EnvError(f"unknown environment id {env_id!r} (not registered with Gymnasium)")
    try:
        env = _make(env_id)
    except Exception as exc:  # a registered id whose dependencies are missing
        raise EnvError(f"cannot build {env_id!r}: {type(exc).__name__}: {exc}") from None
    try:
        act, obs = env.action_space, env.observation_space
        if not isinstance(act, spaces.Box):
            raise EnvError(f"{env_id}: action space {act} is not continuous (need gymnasium.spaces.Box)")
        if len(act.shape) != 1:
            raise EnvError(f"{env_id}: action space must be flat, got shape {act.shape}")
        if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
            raise EnvError(f"{env_id}: observation space {obs} is not a flat Box")
        return int(obs.shape[0]), int(act.shape[0])
    finally:
        env.close()


def make_vec_env(env_id: str, num_envs: int) -> SyncVectorEnv:
    """Synchronous vector env; a finished episode resets in the same step, with ``final_obs`` in infos."""
    fns: list[Callable[[], gym.Env]] = [lambda: _make(env_id) for _ in range(num_envs)]
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)


def action_bounds(env: SyncVectorEnv) -> tuple[np.ndarray, np.ndarray]:
    space = env.single_action_space
    assert isinstance(space, spaces.Box)
    return space.low.astype(np.float32), space.high.astype(np.float32)
