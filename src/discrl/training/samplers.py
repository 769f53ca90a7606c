"""The training environments as columns of a batch: ``num_envs`` Gymnasium environments stepped in turn
(``EnvColumns``), or EnvPool's vectorised ones (``EnvPoolColumns``); ``make_sampler`` picks by the setting."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from discrl.training.env_state import env_state, restore_env_state, unsaveable_reason
from discrl.training.envs import EnvFailure, check_envpool, make_env

__all__ = ["EnvColumns", "EnvPoolColumns", "make_sampler"]


class EnvColumns:
    """``num_envs`` environments stepped in turn, each a column of the time-major store.

    The semantics of ``SyncVectorEnv`` with same-step autoreset, without its per-step
    bookkeeping of infos (a sizeable part of a cheap MuJoCo step):
    ``step`` returns the reset observation for a finished episode and its final
    observation in ``final_obs[i]``.
    """

    def __init__(self, env_id: str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None) -> None:
        self.envs = [make_env(env_id, env_kwargs) for _ in range(num_envs)]
        space = self.envs[0].action_space
        assert isinstance(space, spaces.Box)
        self.low, self.high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.obs_dim = int(self.envs[0].observation_space.shape[0])  # type: ignore[index]

    def reset(self, seed: int) -> np.ndarray:
        for i, env in enumerate(self.envs):
            env.action_space.seed(seed + i)
        return np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)]).astype(np.float32)

    def unsaveable_reason(self) -> str | None:
        return unsaveable_reason(self.envs[0])

    def state_dict(self) -> list[dict[str, Any]]:
        """Each environment's ``env_state``; only when ``unsaveable_reason()`` is ``None``."""
        return [env_state(env) for env in self.envs]

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue where ``state_dict`` was taken (after a ``reset``, which readies the wrappers)."""
        if len(states) != len(self.envs):
            raise ValueError(f"{len(states)} environment states for {len(self.envs)} environments")
        for env, state in zip(self.envs, states):
            restore_env_state(env, state)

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
            try:
                rewards[i], terminated[i], truncated[i] = r, term, trunc
            except (TypeError, ValueError) as exc:  # not what the spaces promised
                raise EnvFailure(f"environment {i} returned a reward of shape {np.shape(r)}, where a reward is one "
                                 f"number ({exc})") from exc
            if term or trunc:
                final_obs[i] = np.asarray(o, np.float32)
                o, _ = env.reset()
            try:
                obs[i] = o
            except (TypeError, ValueError) as exc:
                raise EnvFailure(f"environment {i} returned an observation of shape {np.shape(o)}, where its "
                                 f"observation_space has shape ({self.obs_dim},) ({exc})") from exc
        return obs, rewards, terminated, truncated, final_obs

    def close(self) -> None:
        for env in self.envs:
            env.close()


class EnvPoolColumns:
    """``num_envs`` environments stepped together by EnvPool's C++ thread pool (optional sampler).

    The interface and the same-step autoreset of ``EnvColumns``: EnvPool resets a finished
    environment on the *next* step, so a finished one is reset at once (``reset(env_id)``)
    and ``final_obs[i]`` keeps its last observation. EnvPool ships its own MuJoCo build and
    seeds its own reset noise, so runs match Gymnasium's in distribution, not bit for bit.
    """

    def __init__(self, env_id: str, num_envs: int) -> None:
        check_envpool(env_id)
        reference = make_env(env_id)  # the Gymnasium task: action bounds, observation size, time limit
        space = reference.action_space
        assert isinstance(space, spaces.Box)
        self.env_id, self.num_envs = env_id, num_envs
        self.low, self.high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.obs_dim = int(reference.observation_space.shape[0])  # type: ignore[index]
        self.max_episode_steps = reference.spec.max_episode_steps if reference.spec else None
        reference.close()
        self.pool: Any = None

    def unsaveable_reason(self) -> str | None:
        return "EnvPool's environments cannot be saved"

    def state_dict(self) -> list[dict[str, Any]]:
        raise NotImplementedError(self.unsaveable_reason())

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        raise NotImplementedError(self.unsaveable_reason())

    def reset(self, seed: int) -> np.ndarray:
        import envpool

        if self.pool is not None:
            self.pool.close()
        kwargs = {"max_episode_steps": self.max_episode_steps} if self.max_episode_steps else {}
        self.pool = envpool.make_gymnasium(self.env_id, num_envs=self.num_envs, seed=seed, **kwargs)
        obs, _ = self.pool.reset()
        return np.asarray(obs, np.float32)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        assert self.pool is not None, "reset first"
        obs, rewards, terminated, truncated, _ = self.pool.step(np.asarray(actions, np.float64))
        obs = np.asarray(obs, np.float32)
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        final_obs: dict[int, np.ndarray] = {}
        ended = np.flatnonzero(terminated | truncated)
        if len(ended):
            for i in ended:
                final_obs[int(i)] = obs[i].copy()
            reset_obs, info = self.pool.reset(ended.astype(np.int32))
            obs[np.asarray(info["env_id"])] = reset_obs
        return obs, np.asarray(rewards, np.float64), terminated, truncated, final_obs

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool = None


def make_sampler(
    sampler: str, env_id: str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None
) -> EnvColumns | EnvPoolColumns:
    """The training environments: ``"gymnasium"`` (``EnvColumns``) or ``"envpool"`` (no ``env_kwargs``)."""
    return EnvPoolColumns(env_id, num_envs) if sampler == "envpool" else EnvColumns(env_id, num_envs, env_kwargs)
