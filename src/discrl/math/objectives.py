"""Losses and batch-inclusion rules (SPEC section 4, paper eqs. (1), (2), (4), (5)).

Every loss is a quantity to *minimise*. Shapes: ``M`` samples, ``D`` action
dimensions.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "ppo_policy_loss",
    "disc_policy_loss",
    "disc_policy_loss_from_log",
    "is_loss",
    "kl_loss",
    "clipped_value_loss",
    "gaussian_log_prob_per_dim",
    "joint_inclusion_stat",
    "dim_inclusion_stat",
    "vanishing_fraction",
    "clipped_dim_fraction",
]


def gaussian_log_prob_per_dim(actions: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """Per-dimension log-density of a diagonal Gaussian, without the constant ``-log sqrt(2 pi)``.

    ``-0.5 * ((a - m) / sigma)^2 - log sigma``. The constant cancels in every ratio.
    """
    return -0.5 * ((actions - mean) * torch.exp(-log_std)) ** 2 - log_std


def ppo_policy_loss(ratio: Tensor, advantages: Tensor, clip_eps: float) -> Tensor:
    """Joint-clip PPO loss, eq. (1): ``-mean(min(rho * A, clip(rho, 1-eps, 1+eps) * A))``.

    ``ratio`` and ``advantages`` have shape ``[M]``.
    """
    clipped = torch.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return -torch.min(ratio * advantages, clipped * advantages).mean()


def disc_policy_loss(
    ratio_per_dim: Tensor, advantages: Tensor, clip_eps: float, self_normalize: bool = True
) -> Tensor:
    """Dimension-wise clipped loss, eq. (2) without the IS penalty.

    With ``kappa = sign(A)``: ``w = prod_d kappa * min(kappa * rho_d, kappa * clip(rho_d, 1-eps, 1+eps))``,
    i.e. ``prod_d min(rho_d, clip)`` where ``A > 0`` and ``prod_d max(rho_d, clip)`` where ``A < 0``.
    Loss ``-mean(w * A / stopgrad(mean(w)))`` when ``self_normalize`` (the reference code),
    else ``-mean(w * A)``. ``ratio_per_dim`` is ``[M, D]``, ``advantages`` ``[M]``.
    """
    clipped = torch.clamp(ratio_per_dim, 1.0 - clip_eps, 1.0 + clip_eps)
    positive = (advantages > 0).unsqueeze(-1)
    per_dim = torch.where(positive, torch.min(ratio_per_dim, clipped), torch.max(ratio_per_dim, clipped))
    weights = per_dim.prod(dim=-1) * (advantages != 0)  # kappa = sign(A) = 0 gives w = 0, as the reference
    objective = weights * advantages
    if self_normalize:
        objective = objective / weights.mean().detach()
    return -objective.mean()


def disc_policy_loss_from_log(
    log_ratio_per_dim: Tensor, advantages: Tensor, clip_eps: float, self_normalize: bool = True
) -> Tensor:
    """``disc_policy_loss`` from per-dimension log-ratios: the same value and gradient, faster.

    A clipped factor is the constant ``c = 1+eps`` (``A > 0``, ``rho_d > c``) or ``1-eps``
    (``A < 0``, ``rho_d < c``) and every other factor is ``rho_d`` itself, so
    ``w = exp(sum_d where(clipped_d, log c, log rho_d))``. This skips the product's backward
    and the min/max masks, a large part of a DISC gradient step's cost.
    """
    positive = advantages > 0
    low, high = math.log1p(-clip_eps), math.log1p(clip_eps)
    bound = (low + (high - low) * positive.to(log_ratio_per_dim.dtype)).unsqueeze(-1)
    clipped = torch.where(positive.unsqueeze(-1), log_ratio_per_dim > bound, log_ratio_per_dim < bound)
    weights = torch.exp(torch.where(clipped, bound, log_ratio_per_dim).sum(dim=-1)) * (advantages != 0)
    objective = weights * advantages
    if self_normalize:
        objective = objective / weights.mean().detach()
    return -objective.mean()


def is_loss(log_ratio: Tensor) -> Tensor:
    """IS-weight penalty ``J_IS = 0.5 * mean(log(rho_t)^2)`` on the joint log-ratio ``[M]``."""
    return 0.5 * (log_ratio**2).mean()


def kl_loss(mean: Tensor, log_std: Tensor, old_mean: Tensor, old_log_std: Tensor) -> Tensor:
    """``mean_t KL(mu || pi)`` for diagonal Gaussians (mu = old, pi = new), summed over dimensions.

    ``KL = sum_d log(s_pi / s_mu) + (s_mu^2 + (m_mu - m_pi)^2) / (2 s_pi^2) - 1/2``.
    """
    var_ratio = torch.exp(2.0 * (old_log_std - log_std))
    mean_term = ((old_mean - mean) * torch.exp(-log_std)) ** 2
    kl = (log_std - old_log_std) + 0.5 * (var_ratio + mean_term) - 0.5
    return kl.sum(dim=-1).mean()


def clipped_value_loss(values: Tensor, old_values: Tensor, targets: Tensor, clip_eps: float) -> Tensor:
    """``0.5 * mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))``."""
    clipped = old_values + torch.clamp(values - old_values, -clip_eps, clip_eps)
    return 0.5 * torch.max((values - targets) ** 2, (clipped - targets) ** 2).mean()


def joint_inclusion_stat(log_ratio_per_dim: Tensor) -> Tensor:
    """PPO-AMBER's eq. (4) statistic for one batch: ``mean_t |rho_t - 1|`` (``[N, D]`` in)."""
    return (torch.exp(log_ratio_per_dim.sum(dim=-1)) - 1.0).abs().mean()


def dim_inclusion_stat(log_ratio_per_dim: Tensor) -> Tensor:
    """DISC's eq. (5) statistic for one batch: ``mean_{t,d} |rho_{t,d} - 1|`` (``[N, D]`` in)."""
    return (torch.exp(log_ratio_per_dim) - 1.0).abs().mean()


def _clipped_mask(ratio: Tensor, advantages: Tensor, clip_eps: float) -> Tensor:
    """Where the clip removes the gradient: ``(A > 0 and rho > 1+eps) or (A < 0 and rho < 1-eps)``."""
    adv = advantages.reshape(advantages.shape + (1,) * (ratio.dim() - advantages.dim()))
    return ((adv > 0) & (ratio > 1.0 + clip_eps)) | ((adv < 0) & (ratio < 1.0 - clip_eps))


def vanishing_fraction(
    ratio_per_dim: Tensor, advantages: Tensor, clip_eps: float, dimension_wise: bool
) -> Tensor:
    """Fraction of samples whose policy gradient is exactly zero (SPEC section 6).

    Joint clip: the joint ratio is clipped. Dimension-wise clip: every dimension is.
    """
    if dimension_wise:
        return _clipped_mask(ratio_per_dim, advantages, clip_eps).all(dim=-1).float().mean()
    return _clipped_mask(ratio_per_dim.prod(dim=-1), advantages, clip_eps).float().mean()


def clipped_dim_fraction(ratio_per_dim: Tensor, advantages: Tensor, clip_eps: float) -> Tensor:
    """Fraction of (sample, dimension) pairs clipped in the sense of ``_clipped_mask``."""
    return _clipped_mask(ratio_per_dim, advantages, clip_eps).float().mean()
