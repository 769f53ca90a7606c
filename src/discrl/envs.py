"""Environment construction and checks: Gymnasium tasks with flat Box observations and actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["EnvError", "EnvColumns", "check_env_id", "PAPER_TASKS"]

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


class EnvColumns:
    """``num_envs`` environments stepped in turn, each a column of the time-major store.

    The semantics of ``SyncVectorEnv`` with same-step autoreset, without its per-step
    bookkeeping of infos (measured at about a third of a Hopper step; docs/performance.md):
    ``step`` returns the reset observation for a finished episode and its final
    observation in ``final_obs[i]``.
    """

    def __init__(self, env_id: str, num_envs: int) -> None:
        self.envs = [_make(env_id) for _ in range(num_envs)]
        space = self.envs[0].action_space
        assert isinstance(space, spaces.Box)
        self.low, self.high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.obs_dim = int(self.envs[0].observation_space.shape[0])  # type: ignore[index]

    def reset(self, seed: int) -> np.ndarray:
        for i, env in enumerate(self.envs):
            env.action_space.seed(seed + i)
        return np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)]).astype(np.float32)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        n = len(self.envs)
        obs = np.empty((n, self.obs_dim), np.float32)
        rewards = np.empty(n, np.float64)
        terminated = np.empty(n, bool)
        truncated = np.empty(n, bool)
        final_obs: dict[int, np.ndarray] = {}
        for i, env in enumerate(self.envs):
            o, r, term, trunc, _ = env.step(actions[i])
            rewards[i], terminated[i], truncated[i] = r, term, trunc
            if term or trunc:
                final_obs[i] = np.asarray(o, np.float32)
                o, _ = env.reset()
            obs[i] = o
        return obs, rewards, terminated, truncated, final_obs

    def close(self) -> None:
        for env in self.envs:
            env.close()
