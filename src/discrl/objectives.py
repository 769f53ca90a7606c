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

    ``-0.5 * z^2 - log sigma`` with ``z = (a - m) / sigma``. The constant cancels in every ratio.
    Gradient in closed form: ``d/dm = z / sigma``, ``d/d log sigma = z^2 - 1``.
    """
    return _LogProbPerDim.apply(actions, mean, log_std)


def ppo_policy_loss(ratio: Tensor, advantages: Tensor, clip_eps: float) -> Tensor:
    """Joint-clip PPO loss, eq. (1): ``-mean(min(rho * A, clip(rho, 1-eps, 1+eps) * A))``.

    ``ratio`` and ``advantages`` have shape ``[M]``. Gradient in closed form:
    ``d/d rho = -A / M`` where the unclipped term is the minimum, 0 where the clipped one is.
    """
    if advantages.requires_grad:
        return _ppo_policy_loss(ratio, advantages, clip_eps)
    return _PPOPolicyLoss.apply(ratio, advantages, clip_eps)


def _ppo_policy_loss(ratio: Tensor, advantages: Tensor, clip_eps: float) -> Tensor:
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
    and the min/max masks, which cost a quarter of a DISC gradient step (docs/performance.md).
    Gradient in closed form: ``d/d log rho_d = -w A / (M mean(w))`` (``-w A / M`` without
    self-normalisation) where dimension ``d`` is not clipped, 0 where it is.
    """
    if advantages.requires_grad:
        return _disc_policy_loss_from_log(log_ratio_per_dim, advantages, clip_eps, self_normalize)[0]
    return _DISCPolicyLoss.apply(log_ratio_per_dim, advantages, clip_eps, self_normalize)


def _disc_policy_loss_from_log(
    log_ratio_per_dim: Tensor, advantages: Tensor, clip_eps: float, self_normalize: bool
) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
    """The loss, the clipped mask, ``w A`` and the normaliser ``mean(w)`` (``None`` without self-normalisation)."""
    positive = advantages > 0
    low, high = math.log1p(-clip_eps), math.log1p(clip_eps)
    bound = (low + (high - low) * positive.to(log_ratio_per_dim.dtype)).unsqueeze(-1)
    clipped = torch.where(positive.unsqueeze(-1), log_ratio_per_dim > bound, log_ratio_per_dim < bound)
    weights = torch.exp(torch.where(clipped, bound, log_ratio_per_dim).sum(dim=-1)) * (advantages != 0)
    objective = weights * advantages
    norm = weights.mean().detach() if self_normalize else None
    if norm is not None:
        objective = objective / norm
    return -objective.mean(), clipped, weights * advantages, norm


def is_loss(log_ratio: Tensor) -> Tensor:
    """IS-weight penalty ``J_IS = 0.5 * mean(log(rho_t)^2)`` on the joint log-ratio ``[M]``.

    Gradient in closed form: ``log(rho_t) / M``.
    """
    return _ISLoss.apply(log_ratio)


def kl_loss(mean: Tensor, log_std: Tensor, old_mean: Tensor, old_log_std: Tensor) -> Tensor:
    """``mean_t KL(mu || pi)`` for diagonal Gaussians (mu = old, pi = new), summed over dimensions.

    ``KL = sum_d log(s_pi / s_mu) + (s_mu^2 + (m_mu - m_pi)^2) / (2 s_pi^2) - 1/2``.
    """
    var_ratio = torch.exp(2.0 * (old_log_std - log_std))
    mean_term = ((old_mean - mean) * torch.exp(-log_std)) ** 2
    kl = (log_std - old_log_std) + 0.5 * (var_ratio + mean_term) - 0.5
    return kl.sum(dim=-1).mean()


def clipped_value_loss(values: Tensor, old_values: Tensor, targets: Tensor, clip_eps: float) -> Tensor:
    """``0.5 * mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))``.

    Gradient in closed form: ``(V - R) / M`` where the first square is the larger, ``(V_c - R) / M``
    where the second is and ``V - V_old`` is inside the clip range, halves of both on ties (as
    autograd's ``max``).
    """
    if old_values.requires_grad or targets.requires_grad:
        return _clipped_value_loss(values, old_values, targets, clip_eps)[0]
    return _ClippedValueLoss.apply(values, old_values, targets, clip_eps)


def _clipped_value_loss(
    values: Tensor, old_values: Tensor, targets: Tensor, clip_eps: float
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The loss and the two squares' roots and values: ``V - R``, ``V_c - R`` and their squares."""
    clipped = old_values + torch.clamp(values - old_values, -clip_eps, clip_eps)
    plain_err, clipped_err = values - targets, clipped - targets
    plain_sq, clipped_sq = plain_err**2, clipped_err**2
    return 0.5 * torch.max(plain_sq, clipped_sq).mean(), plain_err, clipped_err, plain_sq, clipped_sq


# ---------------------------------------------------------------------------------------------
# Closed-form backward passes. Each forward is the plain formula above (the same operations,
# so the same values); each backward replaces the few dozen small autograd nodes of that
# formula by one to three elementwise operations: 0.64-0.92x the time of a Humanoid step's
# losses and network passes together at 64 to 4,096 samples (docs/performance.md). Gradients
# equal autograd's to rounding (tests/test_objectives.py checks them against autograd and
# torch.autograd.gradcheck).
# ---------------------------------------------------------------------------------------------


class _LogProbPerDim(torch.autograd.Function):
    @staticmethod
    def forward(ctx, actions: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:  # noqa: ANN001
        inv_std = torch.exp(-log_std)
        z = (actions - mean) * inv_std
        ctx.save_for_backward(z, inv_std)
        ctx.shapes = (actions.shape, mean.shape, log_std.shape)
        return -0.5 * z**2 - log_std

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # noqa: ANN001
        z, inv_std = ctx.saved_tensors
        actions_shape, mean_shape, log_std_shape = ctx.shapes
        wants_actions, wants_mean, wants_log_std = ctx.needs_input_grad
        d_mean = grad * z * inv_std if wants_actions or wants_mean else None
        return (
            -d_mean.sum_to_size(actions_shape) if wants_actions else None,
            d_mean.sum_to_size(mean_shape) if wants_mean else None,
            (grad * (z * z - 1.0)).sum_to_size(log_std_shape) if wants_log_std else None,
        )


class _PPOPolicyLoss(torch.autograd.Function):
    @staticmethod
    def forward(ctx, ratio: Tensor, advantages: Tensor, clip_eps: float) -> Tensor:  # noqa: ANN001
        clipped = torch.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
        plain, clipped_term = ratio * advantages, clipped * advantages
        inside = (ratio >= 1.0 - clip_eps) & (ratio <= 1.0 + clip_eps)
        # autograd's min: the gradient to the smaller term, half to each on a tie
        share = (plain < clipped_term).to(ratio.dtype) + 0.5 * (plain == clipped_term).to(ratio.dtype)
        share_clipped = (1.0 - share) * inside.to(ratio.dtype)
        ctx.save_for_backward((share + share_clipped) * advantages)
        return -torch.min(plain, clipped_term).mean()

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # noqa: ANN001
        (slope,) = ctx.saved_tensors
        return slope * (-grad / slope.shape[0]), None, None


class _DISCPolicyLoss(torch.autograd.Function):
    @staticmethod
    def forward(  # noqa: ANN001
        ctx, log_ratio_per_dim: Tensor, advantages: Tensor, clip_eps: float, self_normalize: bool
    ) -> Tensor:
        loss, clipped, weighted, norm = _disc_policy_loss_from_log(
            log_ratio_per_dim, advantages, clip_eps, self_normalize
        )
        scale = -weighted.shape[0] * (1.0 if norm is None else norm)
        ctx.save_for_backward(clipped, weighted / scale)
        return loss

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # noqa: ANN001
        clipped, slope = ctx.saved_tensors
        return torch.where(clipped, 0.0, (slope * grad).unsqueeze(-1)), None, None, None


class _ISLoss(torch.autograd.Function):
    @staticmethod
    def forward(ctx, log_ratio: Tensor) -> Tensor:  # noqa: ANN001
        ctx.save_for_backward(log_ratio)
        return 0.5 * (log_ratio**2).mean()

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # noqa: ANN001
        (log_ratio,) = ctx.saved_tensors
        return log_ratio * (grad / log_ratio.numel())


class _ClippedValueLoss(torch.autograd.Function):
    @staticmethod
    def forward(  # noqa: ANN001
        ctx, values: Tensor, old_values: Tensor, targets: Tensor, clip_eps: float
    ) -> Tensor:
        loss, plain_err, clipped_err, plain_sq, clipped_sq = _clipped_value_loss(
            values, old_values, targets, clip_eps
        )
        delta = values - old_values
        inside = ((delta >= -clip_eps) & (delta <= clip_eps)).to(values.dtype)
        tie = 0.5 * (plain_sq == clipped_sq).to(values.dtype)
        slope = plain_err * ((plain_sq > clipped_sq).to(values.dtype) + tie)
        slope = slope + clipped_err * inside * ((plain_sq < clipped_sq).to(values.dtype) + tie)
        ctx.save_for_backward(slope)
        return loss

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor | None, ...]:  # noqa: ANN001
        (slope,) = ctx.saved_tensors
        return slope * (grad / slope.numel()), None, None, None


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
