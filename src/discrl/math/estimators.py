"""Advantage estimators: GAE and GAE with V-trace (SPEC section 4, paper eq. (7)).

Time is the first axis; any trailing batch axes (for example one column per
environment) are carried along. All functions are pure and differentiable-free.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["gae", "gae_v", "reverse_linear_scan"]


def reverse_linear_scan(deltas: Tensor, decay: Tensor) -> Tensor:
    """Solve ``x_t = deltas_t + decay_t * x_{t+1}`` backwards in time, with ``x_T = 0``.

    Computed with a parallel (Hillis-Steele) doubling scan: ``ceil(log2 T)``
    vectorised passes instead of a Python loop over ``T`` steps. ``decay`` must be
    finite; its last row is ignored (there is no ``x_T``).
    """
    if deltas.shape != decay.shape:
        raise ValueError(f"deltas {tuple(deltas.shape)} and decay {tuple(decay.shape)} differ")
    x = deltas.clone()
    a = decay.clone()
    a[-1] = 0.0
    horizon = x.shape[0]
    shift = 1
    while shift < horizon:
        # x_t <- x_t + a_t * x_{t+shift};  a_t <- a_t * a_{t+shift}  (zero beyond the end)
        x[:-shift] = x[:-shift] + a[:-shift] * x[shift:]
        a[:-shift] = a[:-shift] * a[shift:]
        a[-shift:] = 0.0
        shift *= 2
    return x


def gae_v(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    episode_ends: Tensor,
    rho: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """GAE with V-trace (GAE-V), paper eq. (7).

    With ``c_t = min(1, rho_t)`` and ``delta_t = r_t + gamma * next_values_t - values_t``::

        A_{T-1} = delta_{T-1}
        A_t     = delta_t + gamma * lam * (1 - end_t) * c_{t+1} * A_{t+1}
        target_t = values_t + c_t * A_t          (the V-trace target, c = lam * min(1, rho))

    ``next_values[t]`` is ``V(s_{t+1})``, already zero where step ``t`` terminated;
    ``episode_ends[t]`` is true where an episode ended at step ``t`` (terminated or
    truncated) and cuts the trace; ``rho[t]`` is the joint IS weight pi/mu.
    Returns ``(advantages, value_targets)``, each shaped like ``rewards``.
    """
    c = torch.clamp(rho.to(values.dtype), max=1.0)
    deltas = rewards + gamma * next_values - values
    not_end = 1.0 - episode_ends.to(values.dtype)
    c_next = torch.cat([c[1:], torch.zeros_like(c[:1])], dim=0)
    advantages = reverse_linear_scan(deltas, gamma * lam * not_end * c_next)
    return advantages, values + c * advantages


def gae(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    episode_ends: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """Generalised advantage estimation: ``gae_v`` with ``rho = 1``.

    ``A_t = delta_t + gamma * lam * (1 - end_t) * A_{t+1}``; ``target_t = values_t + A_t``.
    """
    return gae_v(rewards, values, next_values, episode_ends, torch.ones_like(values), gamma, lam)
