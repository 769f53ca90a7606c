"""K-FAC (discrl.math.kfac) against explicit Fishers of a tiny linear layer, computed sample by sample."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch
from torch import nn

from discrl.math.kfac import KFAC, eigen, kronecker_factors, precondition, trust_region_scale


@pytest.fixture(autouse=True)
def float64() -> Iterator[None]:
    """These tests compare against explicit inverses: in float64, and only within them."""
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(before)


def col_vec(m: torch.Tensor) -> torch.Tensor:
    """``vec``: the columns of ``m`` stacked."""
    return m.T.reshape(-1)


def _layer_and_batch(batch: int = 7, seed: int = 0) -> tuple[nn.Linear, torch.Tensor, torch.Tensor]:
    torch.manual_seed(seed)
    layer = nn.Linear(3, 2).double()
    return layer, torch.randn(batch, 3, dtype=torch.float64), torch.randn(batch, 2, dtype=torch.float64)


def _per_sample_grads(layer: nn.Linear, x: torch.Tensor, y: torch.Tensor) -> list[torch.Tensor]:
    """``[dW | db]`` of ``-log N(y_i; W x_i + b, I)`` for each sample alone."""
    out = []
    for xi, yi in zip(x, y):
        layer.zero_grad()
        (0.5 * ((layer(xi) - yi) ** 2).sum()).backward()
        out.append(torch.cat([layer.weight.grad, layer.bias.grad[:, None]], dim=1).clone())
    return out


def test_the_factors_are_the_means_of_the_outer_products_of_inputs_and_output_gradients() -> None:
    layer, x, y = _layer_and_batch()
    g = layer(x).detach() - y  # the per-sample gradient of 0.5 |s - y|^2 at the outputs
    a, gg = kronecker_factors(x, g)
    a_loop = sum(torch.outer(torch.cat([xi, torch.ones(1)]), torch.cat([xi, torch.ones(1)])) for xi in x) / len(x)
    g_loop = sum(torch.outer(gi, gi) for gi in g) / len(x)
    assert torch.allclose(a, a_loop) and torch.allclose(gg, g_loop)
    # for one sample the factors' Kronecker product is the layer's exact Fisher, vec(dV) vec(dV)^T
    one = _per_sample_grads(layer, x[:1], y[:1])[0]
    a1, g1 = kronecker_factors(x[:1], g[:1])
    assert torch.allclose(torch.kron(a1, g1), torch.outer(col_vec(one), col_vec(one)))


@pytest.mark.parametrize("damping", [1e-3, 0.1])
def test_the_preconditioned_gradient_is_the_damped_kronecker_block_solved_explicitly(damping: float) -> None:
    layer, x, y = _layer_and_batch()
    g = layer(x).detach() - y
    a, gg = kronecker_factors(x, g)
    v = torch.randn(2, 4, dtype=torch.float64)
    explicit = torch.linalg.solve(torch.kron(a, gg) + damping * torch.eye(8), col_vec(v))
    assert torch.allclose(col_vec(precondition(v, eigen(a), eigen(gg), damping)), explicit, atol=1e-10)


def test_the_trust_region_scales_the_step_to_the_kl_bound() -> None:
    u, g = [torch.tensor([2.0, 1.0])], [torch.tensor([1.0, 2.0])]  # u . g = 4
    assert trust_region_scale(u, g, lr=0.5, kl_clip=10.0) == 1.0  # vFv = 1 within the bound
    assert trust_region_scale(u, g, lr=0.5, kl_clip=0.25) == pytest.approx(0.5)  # sqrt(0.25 / 1)


def test_the_optimiser_s_step_is_the_explicit_natural_gradient_within_the_trust_region() -> None:
    """KFAC on one linear layer: its factors from the captured pass, and its first K-FAC step
    ``-lr (1 - m) eta (A (x) G + damping I)^-1 g`` with ``eta`` from the explicit quadratic KL."""
    layer, x, y = _layer_and_batch(batch=5)
    lr, momentum, damping, kl_clip = 0.3, 0.9, 0.05, 1e-4
    kfac = KFAC(layer, momentum, kl_clip, damping, stats_decay=0.5, inverse_every=1, cold_iter=0)
    with kfac.capture():
        s = layer(x)
    kfac.update_stats((0.5 * ((s - y) ** 2).sum(-1)).mean())  # a mean: the optimiser scales by the batch
    per_sample = _per_sample_grads(layer, x, y)
    g_out = s.detach() - y
    a, gg = kronecker_factors(x, g_out)
    assert torch.allclose(kfac.factors[0][0], a) and torch.allclose(kfac.factors[0][1], gg)
    layer.zero_grad()
    (0.5 * ((layer(x) - y) ** 2).sum(-1)).mean().backward()
    grad = torch.cat([layer.weight.grad, layer.bias.grad[:, None]], dim=1)
    assert torch.allclose(grad, sum(per_sample) / len(per_sample))
    natural = torch.linalg.solve(torch.kron(a, gg) + damping * torch.eye(8), col_vec(grad))
    eta = min(1.0, (kl_clip / (lr * lr * float(natural @ col_vec(grad)))) ** 0.5)
    assert eta < 1.0  # the bound binds here
    before = torch.cat([layer.weight, layer.bias[:, None]], dim=1).detach().clone()
    assert kfac.step(lr) == pytest.approx(eta)
    after = torch.cat([layer.weight, layer.bias[:, None]], dim=1).detach()
    assert torch.allclose(col_vec(after - before), -lr * (1 - momentum) * eta * natural, atol=1e-10)


def test_the_running_factors_decay_and_a_cold_step_is_momentum_sgd() -> None:
    layer, x, y = _layer_and_batch(batch=4)
    kfac = KFAC(layer, momentum=0.9, kl_clip=1.0, damping=0.1, stats_decay=0.75, inverse_every=2, cold_iter=1)
    firsts = []
    for xb, yb in ((x[:2], y[:2]), (x[2:], y[2:])):
        with kfac.capture():
            s = layer(xb)
        kfac.update_stats((0.5 * ((s - yb) ** 2).sum(-1)).mean())
        firsts.append(kronecker_factors(xb, s.detach() - yb))
    assert torch.allclose(kfac.factors[0][0], 0.75 * firsts[0][0] + 0.25 * firsts[1][0])
    assert torch.allclose(kfac.factors[0][1], 0.75 * firsts[0][1] + 0.25 * firsts[1][1])
    layer.zero_grad()
    (layer(x) ** 2).sum().backward()
    before, grad = layer.weight.detach().clone(), layer.weight.grad.clone()
    assert kfac.step(0.5) == 1.0 and kfac.eigens[0] is None  # cold: no preconditioning yet
    assert torch.allclose(layer.weight.detach() - before, -0.5 * 0.1 * grad)
