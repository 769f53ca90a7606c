"""Running observation and reward normalisation (SPEC section 2).

Statistics are updated on every environment step; the replay store keeps raw
values, and the trainer re-normalises the whole store with today's statistics
once per iteration, as the reference code did.

torch is imported by the methods that take tensors, not by the module: the background evaluator's process
normalises NumPy arrays only (``normalize_array``) and starts without torch, about a second sooner and
some 200 MB smaller.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium.wrappers.utils import RunningMeanStd

if TYPE_CHECKING:
    from torch import Tensor

__all__ = ["ObservationNormalizer", "RewardScaler", "normalize_array"]

EPS = 1e-8


def normalize_array(obs: np.ndarray, mean: np.ndarray, inv_std: np.ndarray, clip: float) -> np.ndarray:
    """``clip((obs - mean) / std, -clip, clip)`` in float32, from ``ObservationNormalizer.scale()``."""
    return np.clip((obs.astype(np.float32, copy=False) - mean) * inv_std, -clip, clip)


def _update_one(rms: RunningMeanStd, x: np.ndarray) -> None:
    """``rms.update(x[None])`` for a single sample, without the batch moments (same result)."""
    count = rms.count + 1.0
    delta = x - rms.mean
    rms.mean = rms.mean + delta / count
    rms.var = (rms.var * rms.count + delta * delta * (rms.count / count)) / count
    rms.count = count


def _rms_state(rms: RunningMeanStd) -> dict[str, Any]:
    return {"mean": np.array(rms.mean, copy=True), "var": np.array(rms.var, copy=True), "count": float(rms.count)}


def _rms_load(rms: RunningMeanStd, state: dict[str, Any]) -> None:
    rms.mean = np.array(state["mean"], dtype=np.float64, copy=True)
    rms.var = np.array(state["var"], dtype=np.float64, copy=True)
    rms.count = float(state["count"])


class ObservationNormalizer:
    """``clip((o - mean) / sqrt(var + 1e-8), -clip, clip)`` with running statistics."""

    def __init__(self, shape: tuple[int, ...], clip: float = 10.0, enabled: bool = True) -> None:
        self.rms = RunningMeanStd(shape=shape)
        self.clip = clip
        self.enabled = enabled

    def update(self, obs: np.ndarray) -> None:
        """Add a batch ``[E, obs_dim]`` of raw observations to the statistics."""
        if not self.enabled:
            return
        if obs.shape[0] == 1:  # the common single-environment case, on every step
            _update_one(self.rms, obs[0])
        else:
            self.rms.update(obs)

    def scale(self) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, 1/std)`` as float32 arrays, for fast normalisation."""
        if not self.enabled:
            shape = self.rms.mean.shape
            return np.zeros(shape, np.float32), np.ones(shape, np.float32)
        return self.rms.mean.astype(np.float32), (1.0 / np.sqrt(self.rms.var + EPS)).astype(np.float32)

    def normalize_np(self, obs: np.ndarray) -> np.ndarray:
        return normalize_array(obs, *self.scale(), self.clip)

    def normalize_torch(self, obs: Tensor) -> Tensor:
        import torch

        mean, inv_std = self.scale()
        mean_t = torch.as_tensor(mean, device=obs.device)
        inv_t = torch.as_tensor(inv_std, device=obs.device)
        return torch.clamp((obs - mean_t) * inv_t, -self.clip, self.clip)

    def normalize_into(self, obs: Tensor, out: Tensor) -> Tensor:
        """``normalize_torch(obs)`` written into ``out`` (a view of the replay table), without temporaries."""
        import torch

        mean, inv_std = self.scale()
        torch.sub(obs, torch.as_tensor(mean, device=out.device), out=out)
        out.mul_(torch.as_tensor(inv_std, device=out.device))
        return out.clamp_(-self.clip, self.clip)

    def state_dict(self) -> dict[str, Any]:
        return _rms_state(self.rms)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _rms_load(self.rms, state)


class RewardScaler:
    """Divides rewards by ``sqrt(var(running discounted return) + 1e-8)`` and clips; no mean removed."""

    def __init__(self, num_envs: int, gamma: float, clip: float = 10.0, enabled: bool = True) -> None:
        self.rms = RunningMeanStd(shape=())
        self.returns = np.zeros(num_envs, dtype=np.float64)
        self.gamma = gamma
        self.clip = clip
        self.enabled = enabled

    def update(self, rewards: np.ndarray, episode_ends: np.ndarray) -> None:
        """Advance the discounted return of each environment and update its variance."""
        if not self.enabled:
            return
        self.returns = self.returns * self.gamma + rewards
        if len(self.returns) == 1:
            _update_one(self.rms, self.returns[0])
        else:
            self.rms.update(self.returns)
        self.returns[episode_ends] = 0.0

    def inv_std(self) -> float:
        return 1.0 / float(np.sqrt(self.rms.var + EPS)) if self.enabled else 1.0

    def scale_torch(self, rewards: Tensor) -> Tensor:
        if not self.enabled:
            return rewards
        import torch

        return torch.clamp(rewards * self.inv_std(), -self.clip, self.clip)

    def state_dict(self) -> dict[str, Any]:
        return {**_rms_state(self.rms), "returns": self.returns.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        _rms_load(self.rms, state)
        if len(state["returns"]) == len(self.returns):
            self.returns = np.array(state["returns"], dtype=np.float64)
