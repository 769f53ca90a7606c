"""Soft Q-learning's math (discrl.math.svgd): the kernel and the SVGD update against a hand computation,
the importance-sampled soft value against its definition."""

from __future__ import annotations

import math

import pytest
import torch

from discrl.math.svgd import adaptive_isotropic_gaussian_kernel, soft_value, squash_correction, svgd_direction


def test_the_kernel_and_its_gradient_by_hand() -> None:
    """Two fixed particles, one updated, in 1-D: squared distances 1 and 4; the median is the (2 // 2 + 1)-th
    largest, 1, so h = 1 / log 2 and kappa = 2^-1, 2^-4."""
    xs, ys = torch.tensor([[0.0], [3.0]], dtype=torch.float64), torch.tensor([[1.0]], dtype=torch.float64)
    kappa, grad = adaptive_isotropic_gaussian_kernel(xs, ys)
    h = 1 / math.log(2)
    assert kappa[:, 0].tolist() == pytest.approx([0.5, 0.0625])
    assert kappa[:, 0].tolist() == pytest.approx([math.exp(-1 / h), math.exp(-4 / h)])
    assert grad[:, 0, 0].tolist() == pytest.approx([-2 * (0 - 1) / h * math.exp(-1 / h),
                                                    -2 * (3 - 1) / h * math.exp(-4 / h)])


def test_the_kernel_s_gradient_is_autograd_s_with_h_held() -> None:
    g = torch.Generator().manual_seed(1)
    xs = torch.randn(3, 4, 2, generator=g, dtype=torch.float64, requires_grad=True)
    ys = torch.randn(3, 5, 2, generator=g, dtype=torch.float64)
    kappa, grad = adaptive_isotropic_gaussian_kernel(xs, ys)
    for b, j, i in ((0, 0, 0), (2, 3, 4), (1, 2, 1)):
        (auto,) = torch.autograd.grad(kappa[b, j, i], xs, retain_graph=True)
        assert torch.allclose(auto[b, j], grad[b, j, i]) and auto[b].abs().sum() == auto[b, j].abs().sum()


def test_the_svgd_direction_is_the_mean_over_fixed_particles_of_the_driving_and_repulsive_terms() -> None:
    g = torch.Generator().manual_seed(2)
    xs, ys = torch.randn(2, 4, 3, generator=g), torch.randn(2, 3, 3, generator=g)
    grad_log_p = torch.randn(2, 4, 3, generator=g)
    kappa, kgrad = adaptive_isotropic_gaussian_kernel(xs, ys)
    phi = svgd_direction(grad_log_p, kappa, kgrad)
    for b in range(2):
        for i in range(3):
            by_hand = sum(kappa[b, j, i] * grad_log_p[b, j] + kgrad[b, j, i] for j in range(4)) / 4
            assert torch.allclose(phi[b, i], by_hand, atol=1e-6)


def test_svgd_moves_particles_towards_a_gaussian_s_mode_and_keeps_them_apart() -> None:
    """Particles of log p = -|x|^2 / 2 move to the mode; the kernel's repulsion keeps them spread."""
    x = torch.linspace(2.0, 3.0, 8)[:, None]
    for _ in range(300):
        kappa, kgrad = adaptive_isotropic_gaussian_kernel(x, x)
        x = x + 0.1 * svgd_direction(-x, kappa, kgrad)
    assert abs(float(x.mean())) < 0.2 and 0.3 < float(x.std()) < 2.0


def test_the_soft_value_is_the_importance_sampled_log_partition() -> None:
    q = torch.tensor([[0.5, -1.0, 2.0, 0.0]], dtype=torch.float64)
    d = 3  # the uniform density on [-1, 1]^3 is 1/8
    expected = math.log(sum(math.exp(v) / (1 / 8) for v in q[0].tolist()) / 4)
    assert float(soft_value(q, d)) == pytest.approx(expected)
    expected_correction = math.log(0.75 + 1e-6) + math.log(1 + 1e-6)
    assert float(squash_correction(torch.tensor([0.5, 0.0]))) == pytest.approx(expected_correction)
