"""Soft Q-learning's math (Haarnoja et al., 2017): the soft value by importance sampling and amortised
Stein variational gradient descent (SVGD) with the adaptive isotropic Gaussian kernel.

The soft value of a state (eq. 10) with ``M`` actions drawn uniformly from ``[-1, 1]^d``:
``V(s) = log E_{a ~ U}[exp Q(s, a) / U(a)] = logsumexp_j Q(s, a_j) - log M + d log 2``.
SVGD (eq. 13) moves each updated particle ``y_i`` along
``phi(y_i) = mean_j [kappa(x_j, y_i) grad_x log p(x_j) + grad_x kappa(x_j, y_i)]`` over the fixed
particles ``x_j``, with ``kappa(x, y) = exp(-|x - y|^2 / h)``, ``h = median(|x - y|^2) / log(K_x)``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["soft_value", "squash_correction", "adaptive_isotropic_gaussian_kernel", "svgd_direction", "EPS"]

EPS = 1e-6  # inside the squashing correction's log


def soft_value(q_values: Tensor, action_dim: int) -> Tensor:
    """``logsumexp_j Q_j - log M + d log 2`` over the last axis (``M`` uniform actions on ``[-1, 1]^d``)."""
    m = q_values.shape[-1]
    return torch.logsumexp(q_values, dim=-1) - math.log(m) + action_dim * math.log(2.0)


def squash_correction(actions: Tensor) -> Tensor:
    """``sum_d log(1 - a_d^2 + EPS)``: the log-density change of a tanh-squashed action."""
    return torch.log(1 - actions**2 + EPS).sum(-1)


def adaptive_isotropic_gaussian_kernel(xs: Tensor, ys: Tensor, h_min: float = 1e-3) -> tuple[Tensor, Tensor]:
    """``kappa [..., Kx, Ky]`` and its gradient in ``xs`` ``[..., Kx, Ky, D]`` for particles ``xs [..., Kx, D]``
    and ``ys [..., Ky, D]``: ``kappa = exp(-|x - y|^2 / h)``, ``grad_x kappa = -2 (x - y) / h kappa``, with
    ``h = max(h_min, median / log Kx)`` held constant, the median the ``(Kx Ky // 2 + 1)``-th largest
    squared distance of each leading index."""
    kx, ky = xs.shape[-2], ys.shape[-2]
    diff = xs.unsqueeze(-2) - ys.unsqueeze(-3)  # [..., Kx, Ky, D]
    dist_sq = (diff**2).sum(-1)
    flat = dist_sq.reshape(*dist_sq.shape[:-2], kx * ky)
    median = torch.topk(flat, kx * ky // 2 + 1, dim=-1).values[..., -1]
    h = torch.clamp(median / math.log(kx), min=h_min).detach()[..., None, None]
    kappa = torch.exp(-dist_sq / h)
    return kappa, -2 * diff / h[..., None] * kappa[..., None]


def svgd_direction(grad_log_p: Tensor, kappa: Tensor, kappa_grad: Tensor) -> Tensor:
    """``phi [..., Ky, D]``: ``mean_j kappa_ji grad log p(x_j) + grad_{x_j} kappa_ji`` from ``grad_log_p``
    ``[..., Kx, D]`` at the fixed particles and the kernel of ``adaptive_isotropic_gaussian_kernel``."""
    return (kappa[..., None] * grad_log_p.unsqueeze(-2) + kappa_grad).mean(-3)
