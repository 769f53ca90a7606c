"""Phase 1: sampling N steps per environment with the current policy (SPEC section 3, step 1).

The policy acts through its NumPy copy (``NumpyActor``): per step, a forward pass of a 2x64
network costs less in NumPy than torch's dispatch. Every step updates the observation and
reward statistics; the batch keeps the raw observations, rewards and Gaussian samples and each
step's own behaviour policy, so the recomputation can renormalise and reweight them later.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from discrl.math.normalization import ObservationNormalizer, RewardScaler
from discrl.math.numpy_actor import NumpyActor
from discrl.math.replay import Batch
from discrl.training.envs import EnvFailure
from discrl.training.samplers import EnvColumns, EnvPoolColumns

__all__ = ["Rollout", "collect", "check_finite"]


@dataclass
class Rollout:
    """What sampling carries from one iteration to the next: the environments, where they stand."""

    env: EnvColumns | EnvPoolColumns
    obs: np.ndarray  # [E, obs_dim], the raw observation the next step acts on
    episode_return: np.ndarray  # [E], each running episode's undiscounted return so far

    @classmethod
    def start(cls, env: EnvColumns | EnvPoolColumns, seed: int) -> Rollout:
        """Fresh episodes in every environment."""
        obs = env.reset(seed=seed)
        return cls(env, obs, np.zeros(len(obs)))

    def state_dict(self) -> dict[str, Any] | None:
        """Where the episodes stand, to go on exactly (``None``: the simulator cannot be saved)."""
        if self.env.unsaveable_reason() is not None:
            return None
        return {"obs": self.obs.copy(), "episode_return": self.episode_return.copy(), "envs": self.env.state_dict()}

    @classmethod
    def resume(cls, env: EnvColumns | EnvPoolColumns, seed: int, state: dict[str, Any]) -> Rollout:
        """The episodes of ``state_dict`` in fresh environments (reset first, which readies their wrappers)."""
        env.reset(seed=seed)
        env.load_state_dict(state["envs"])
        return cls(env, np.array(state["obs"], np.float32), np.array(state["episode_return"], np.float64))


def check_finite(obs: np.ndarray, rewards: np.ndarray, last_obs: np.ndarray, final_obs: list[np.ndarray]) -> None:
    """Raise ``EnvFailure`` naming the first non-finite observation or reward of a batch ``[N, E, ...]``."""
    for name, values in (("observation", obs), ("reward", rewards)):
        bad = ~np.isfinite(values)
        if bad.any():
            where = np.argwhere(bad)[0]
            value = values[tuple(where)]
            dims = f", dimension {where[2]}" if len(where) > 2 else ""
            raise EnvFailure(f"non-finite {name} {value} at step {where[0]} of the batch, environment {where[1]}{dims}")
    if not np.isfinite(last_obs).all() or not all(np.isfinite(o).all() for o in final_obs):
        raise EnvFailure("non-finite observation after the batch's last step or at an episode's end")


def _to_batch(
    buffers: tuple[np.ndarray, ...], log_std: np.ndarray, trunc_index: list[int], trunc_obs: list[np.ndarray],
    last_obs: np.ndarray, device: torch.device,
) -> Batch:
    obs, actions, rewards, terminated, truncated, mean = buffers
    n, e, d = actions.shape
    return Batch(
        obs=torch.from_numpy(obs).to(device),
        actions=torch.from_numpy(actions).to(device),
        rewards=torch.from_numpy(rewards).to(device),
        terminated=torch.from_numpy(terminated).to(device),
        truncated=torch.from_numpy(truncated).to(device),
        mu_mean=torch.from_numpy(mean).to(device),
        mu_log_std=torch.from_numpy(np.broadcast_to(log_std, (n, e, d)).copy()).to(device),
        trunc_index=torch.tensor(trunc_index, dtype=torch.long, device=device),
        trunc_obs=torch.from_numpy(np.asarray(trunc_obs, np.float32).reshape(-1, obs.shape[-1])).to(device),
        last_next_obs=torch.from_numpy(np.asarray(last_obs, np.float32)).to(device),
    )


def collect(
    rollout: Rollout,
    actor: NumpyActor,
    obs_norm: ObservationNormalizer,
    reward_scaler: RewardScaler,
    rng: np.random.Generator,
    n_steps: int,
    clip_actions: bool,
    device: torch.device,
) -> tuple[Batch, list[float]]:
    """Run ``actor`` for ``n_steps`` in every environment; the raw batch and the finished episodes' returns.

    All steps' Gaussian noise is drawn first, in one call. With ``clip_actions`` the environment
    gets the sample clipped to its bounds; the batch stores the sample itself.
    """
    env, obs = rollout.env, rollout.obs
    e, d, obs_dim = len(obs), len(actor.log_std), obs.shape[-1]
    noise = rng.standard_normal((n_steps, e, d), dtype=np.float32)
    obs_buf = np.empty((n_steps, e, obs_dim), np.float32)
    act_buf = np.empty((n_steps, e, d), np.float32)
    mean_buf = np.empty((n_steps, e, d), np.float32)
    rew_buf = np.empty((n_steps, e), np.float32)
    term_buf = np.empty((n_steps, e), bool)
    trunc_buf = np.empty((n_steps, e), bool)
    trunc_index: list[int] = []  # flat t * E + e of each truncated step, with its final observation
    trunc_obs: list[np.ndarray] = []
    returns: list[float] = []
    for t in range(n_steps):
        obs_norm.update(obs)
        mean = actor.mean(obs_norm.normalize_np(obs))
        action = mean + actor.std * noise[t]
        env_action = np.clip(action, env.low, env.high) if clip_actions else action
        try:
            next_obs, reward, terminated, truncated, final_obs = env.step(env_action)
        except EnvFailure as exc:  # what the environment returned does not fit its spaces
            raise EnvFailure(f"step {t} of the batch: {exc}") from exc.__cause__
        except Exception as exc:  # the environment's own error, with where it happened
            raise EnvFailure(f"step {t} of the batch: the environment raised {type(exc).__name__}: {exc}") from exc
        ended = terminated | truncated
        reward_scaler.update(reward, ended)
        obs_buf[t], act_buf[t], mean_buf[t] = obs, action, mean
        rew_buf[t], term_buf[t], trunc_buf[t] = reward, terminated, truncated & ~terminated
        rollout.episode_return += reward
        if ended.any():
            for i in np.flatnonzero(ended):
                returns.append(float(rollout.episode_return[i]))
                rollout.episode_return[i] = 0.0
                if truncated[i] and not terminated[i]:  # the final observation, for V's bootstrap
                    trunc_index.append(t * e + int(i))
                    trunc_obs.append(final_obs[int(i)])
        obs = next_obs
    rollout.obs = obs
    check_finite(obs_buf, rew_buf, obs, trunc_obs)
    buffers = (obs_buf, act_buf, rew_buf, term_buf, trunc_buf, mean_buf)
    batch = _to_batch(buffers, actor.log_std, trunc_index, trunc_obs, obs, device)
    return batch, returns
