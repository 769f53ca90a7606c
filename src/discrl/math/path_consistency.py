"""Trust-PCL's math (Nachum et al., 2018): the multi-step path consistency with entropy and relative-entropy
regularisation, its loss, and the relative-entropy coefficient chosen for a divergence bound.

For a sub-episode ``s_0, a_0, r_0, ..., s_L`` and a start ``t`` with ``d = min(rollout, L - t)``::

    C_t = -V(s_t) + gamma^d Vbar(s_{t+d})
          + sum_{i<d} gamma^i [r_{t+i} - (tau + lam) log pi(a_{t+i}|s_{t+i}) + lam log pibar(a_{t+i}|s_{t+i})]

where ``pibar`` and ``Vbar`` are the lagged (target) policy and value, and ``Vbar(s_L)`` is 0 where the
episode terminated. Time is the first axis, sub-episodes the second; steps past a sub-episode's
length are padding.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

__all__ = ["discounted_window_sum", "path_consistency", "pcl_loss", "best_relative_entropy_coef"]


def discounted_window_sum(x: Tensor, gamma: float, rollout: int) -> Tensor:
    """``y_t = sum_{i < rollout, t + i < T} gamma^i x_{t+i}`` along the first axis."""
    y = x.clone()
    for i in range(1, min(rollout, x.shape[0])):
        y[:-i] = y[:-i] + gamma**i * x[i:]
    return y


def path_consistency(rewards: Tensor, log_probs: Tensor, target_log_probs: Tensor, values: Tensor,
                     target_values: Tensor, final_values: Tensor, lengths: Tensor, gamma: float, rollout: int,
                     tau: float, lam: float) -> Tensor:
    """``C_t`` of every start ``t`` of each sub-episode, ``[T, B]`` (0 on padding).

    ``rewards``, ``log_probs`` (``log pi``), ``target_log_probs`` (``log pibar``), ``values`` (``V``) and
    ``target_values`` (``Vbar``) are ``[T, B]``; ``final_values`` ``[B]`` is ``Vbar(s_L)`` (0 where the
    episode terminated); ``lengths`` ``[B]`` the number of steps ``L`` of each."""
    horizon = rewards.shape[0]
    steps = torch.arange(horizon, device=rewards.device)[:, None]
    valid = (steps < lengths[None, :]).to(rewards.dtype)
    per_step = valid * (rewards - (tau + lam) * log_probs + lam * target_log_probs)
    window = discounted_window_sum(per_step, gamma, rollout)
    end = torch.minimum(steps + rollout, lengths[None, :])  # t + d
    padded = torch.cat([target_values * valid, torch.zeros_like(target_values[:1])], dim=0)
    padded = padded.scatter(0, lengths[None, :].long(), final_values[None, :])  # row L holds Vbar(s_L)
    boot = padded.gather(0, end.long()) * gamma ** (end - steps).to(rewards.dtype)
    return valid * (-values + boot + window)


def pcl_loss(consistency: Tensor, log_probs: Tensor, values: Tensor, lengths: Tensor, gamma: float, rollout: int,
             clip_adv: float, critic_weight: float) -> Tensor:
    """The reference's surrogate of ``C^2 / 2``: with ``A_t = clip(C_t, +-clip_adv)`` held constant,
    ``mean_b sum_t [-A_t sum_{i<d} gamma^i log pi(a_{t+i}|s_{t+i}) - critic_weight A_t V(s_t)]``,
    whose gradient in ``V(s_t)`` is ``-critic_weight A_t`` (``clip_adv`` 0: no clipping)."""
    steps = torch.arange(consistency.shape[0], device=consistency.device)[:, None]
    valid = (steps < lengths[None, :]).to(consistency.dtype)
    adv = consistency.detach()
    if clip_adv:
        adv = adv.clamp(-clip_adv, clip_adv)
    window_log_probs = discounted_window_sum(valid * log_probs, gamma, rollout)
    per_step = valid * (-adv * window_log_probs - critic_weight * adv * values)
    return per_step.sum(0).mean()


def best_relative_entropy_coef(returns: np.ndarray, lengths: np.ndarray, max_divergence: float,
                               low: float = 0.0, high: float = 1000.0) -> float:
    """The coefficient ``lam`` whose optimal policy ``pi* ~ pibar exp(R / lam)`` over the recent episodes'
    returns ``R`` lies ``max_divergence`` per step (times the mean length) from ``pibar``:
    ``KL(lam) = E_{pi*}[R / lam] - log E[exp(R / lam)]``, found by bisection on ``[low, high]``
    (their midpoint for 8 episodes or fewer)."""
    returns = np.asarray(returns, np.float64)
    if len(returns) <= 8:
        return (low + high) / 2
    desired = max_divergence * float(np.mean(lengths))

    def divergence(lam: float) -> float:
        top = returns.max()
        log_z = top / lam + math.log(np.mean(np.exp((returns - top) / lam)))
        return float(np.mean(np.exp(returns / lam - log_z) * returns / lam) - log_z)

    for _ in range(max(4, 1 + int(math.log((high - low) / 0.1) / math.log(2.0)))):
        mid = (low + high) / 2
        if divergence(mid) > desired:
            low = mid
        else:
            high = mid
    return (low + high) / 2
