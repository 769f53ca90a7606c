"""Losses, inclusion rules, diagnostics and the trainer's small helpers against plain-loop references.

References are written from SPEC sections 2-4 and 6 in pure Python floats, not from the package code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.distributions import Normal, kl_divergence

from discrl.algorithms import adapt_alpha
from discrl.math.objectives import (
    clipped_dim_fraction,
    clipped_value_loss,
    dim_inclusion_stat,
    disc_policy_loss,
    disc_policy_loss_from_log,
    gaussian_log_prob_per_dim,
    is_loss,
    joint_inclusion_stat,
    kl_loss,
    ppo_policy_loss,
    vanishing_fraction,
)
from discrl.training.update import learning_rate, normalize_advantages

torch.set_num_threads(1)

FAST = settings(max_examples=50, deadline=None, database=None)
DTYPE = torch.float64
TOL = {"rtol": 1e-10, "atol": 1e-12}

sizes_m = st.integers(min_value=1, max_value=64)
sizes_d = st.integers(min_value=1, max_value=17)
seeds = st.integers(min_value=0, max_value=2**31 - 1)
clip_eps = st.sampled_from([0.1, 0.2, 0.4, 0.8])


# ---------------------------------------------------------------------------------------------
# references
# ---------------------------------------------------------------------------------------------


def clip(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


def sign(x: float) -> float:
    return float((x > 0) - (x < 0))


def ref_ppo(ratio: list[float], adv: list[float], eps: float) -> float:
    terms = [min(r * a, clip(r, 1 - eps, 1 + eps) * a) for r, a in zip(ratio, adv, strict=True)]
    return -sum(terms) / len(terms)


def ref_disc_weights(ratio_per_dim: list[list[float]], adv: list[float], eps: float) -> list[float]:
    weights = []
    for row, a in zip(ratio_per_dim, adv, strict=True):
        kappa = sign(a)
        w = 1.0
        for r in row:
            w *= kappa * min(kappa * r, kappa * clip(r, 1 - eps, 1 + eps))
        weights.append(w)
    return weights


def ref_disc(ratio_per_dim, adv, eps, self_normalize):
    w = ref_disc_weights(ratio_per_dim, adv, eps)
    m = len(w)
    mean_w = sum(w) / m
    terms = [wi * ai for wi, ai in zip(w, adv, strict=True)]
    if self_normalize:
        terms = [t / mean_w for t in terms]
    return -sum(terms) / m


def ref_kl(mean, log_std, old_mean, old_log_std) -> float:
    """mean_t sum_d KL(N(m_mu, s_mu) || N(m_pi, s_pi)), mu = old, pi = new."""
    total = 0.0
    for m_pi_row, l_pi_row, m_mu_row, l_mu_row in zip(mean, log_std, old_mean, old_log_std, strict=True):
        kl = 0.0
        for m_pi, l_pi, m_mu, l_mu in zip(m_pi_row, l_pi_row, m_mu_row, l_mu_row, strict=True):
            s_pi, s_mu = math.exp(l_pi), math.exp(l_mu)
            kl += math.log(s_pi / s_mu) + (s_mu**2 + (m_mu - m_pi) ** 2) / (2 * s_pi**2) - 0.5
        total += kl
    return total / len(mean)


def ref_value_loss(v, v_old, ret, eps) -> float:
    terms = []
    for vi, oi, ri in zip(v, v_old, ret, strict=True):
        clipped = oi + clip(vi - oi, -eps, eps)
        terms.append(max((vi - ri) ** 2, (clipped - ri) ** 2))
    return 0.5 * sum(terms) / len(terms)


def is_clipped(r: float, a: float, eps: float) -> bool:
    return (a > 0 and r > 1 + eps) or (a < 0 and r < 1 - eps)


def make_batch(m: int, d: int, seed: int, spread: float = 0.3):
    g = torch.Generator().manual_seed(seed)
    ratio_per_dim = torch.exp(spread * torch.randn(m, d, generator=g, dtype=DTYPE))
    adv = torch.randn(m, generator=g, dtype=DTYPE)
    return ratio_per_dim, adv


# ---------------------------------------------------------------------------------------------
# ppo_policy_loss
# ---------------------------------------------------------------------------------------------


@FAST
@given(m=sizes_m, seed=seeds, eps=clip_eps)
def test_ppo_policy_loss_matches_loop(m, seed, eps):
    ratio_per_dim, adv = make_batch(m, 1, seed, spread=0.5)
    ratio = ratio_per_dim[:, 0]
    loss = ppo_policy_loss(ratio, adv, eps)
    assert loss.shape == ()
    expected = torch.tensor(ref_ppo(ratio.tolist(), adv.tolist(), eps), dtype=DTYPE)
    torch.testing.assert_close(loss, expected, **TOL)


def test_ppo_policy_loss_hand_values():
    ratio = torch.tensor([1.5, 0.5, 1.5, 0.5, 1.0], dtype=DTYPE)
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0, 2.0], dtype=DTYPE)
    # terms: min(1.5, 1.2)=1.2; min(0.5, 0.8)=0.5; min(-1.5, -1.2)=-1.5; min(-0.5, -0.8)=-0.8; 2.0
    expected = -(1.2 + 0.5 - 1.5 - 0.8 + 2.0) / 5
    torch.testing.assert_close(ppo_policy_loss(ratio, adv, 0.2), torch.tensor(expected, dtype=DTYPE), **TOL)


# ---------------------------------------------------------------------------------------------
# disc_policy_loss
# ---------------------------------------------------------------------------------------------


@FAST
@given(m=sizes_m, d=sizes_d, seed=seeds, eps=clip_eps, self_normalize=st.booleans())
def test_disc_policy_loss_matches_loop(m, d, seed, eps, self_normalize):
    ratio_per_dim, adv = make_batch(m, d, seed)
    loss = disc_policy_loss(ratio_per_dim, adv, eps, self_normalize=self_normalize)
    assert loss.shape == ()
    expected = ref_disc(ratio_per_dim.tolist(), adv.tolist(), eps, self_normalize)
    torch.testing.assert_close(loss, torch.tensor(expected, dtype=DTYPE), **TOL)


def test_disc_policy_loss_default_is_self_normalized():
    ratio_per_dim, adv = make_batch(32, 6, seed=11)
    default = disc_policy_loss(ratio_per_dim, adv, 0.4)
    expected = ref_disc(ratio_per_dim.tolist(), adv.tolist(), 0.4, self_normalize=True)
    torch.testing.assert_close(default, torch.tensor(expected, dtype=DTYPE), **TOL)
    unnormalized = ref_disc(ratio_per_dim.tolist(), adv.tolist(), 0.4, self_normalize=False)
    assert abs(float(default) - unnormalized) > 1e-6


def test_disc_policy_loss_hand_values_negative_advantage_uses_max():
    """A < 0: w = prod_d max(rho_d, clip(rho_d)); A > 0: w = prod_d min(rho_d, clip(rho_d))."""
    ratio = torch.tensor([[1.5, 0.5], [1.5, 0.5]], dtype=DTYPE)
    adv = torch.tensor([1.0, -1.0], dtype=DTYPE)
    # eps = 0.2: A>0: min(1.5,1.2)*min(0.5,0.8) = 0.6; A<0: max(1.5,1.2)*max(0.5,0.8) = 1.2
    loss = disc_policy_loss(ratio, adv, 0.2, self_normalize=False)
    torch.testing.assert_close(loss, torch.tensor(-(0.6 - 1.2) / 2, dtype=DTYPE), **TOL)
    loss_n = disc_policy_loss(ratio, adv, 0.2, self_normalize=True)
    torch.testing.assert_close(loss_n, torch.tensor(-(0.6 - 1.2) / 2 / 0.9, dtype=DTYPE), **TOL)


@FAST
@given(m=sizes_m, seed=seeds, eps=clip_eps)
def test_disc_equals_ppo_for_one_dimension(m, seed, eps):
    ratio_per_dim, adv = make_batch(m, 1, seed, spread=0.6)
    disc = disc_policy_loss(ratio_per_dim, adv, eps, self_normalize=False)
    ppo = ppo_policy_loss(ratio_per_dim[:, 0], adv, eps)
    torch.testing.assert_close(disc, ppo, rtol=1e-12, atol=1e-14)
    # and the gradients agree as well
    r1 = ratio_per_dim.clone().requires_grad_(True)
    r2 = ratio_per_dim[:, 0].clone().requires_grad_(True)
    disc_policy_loss(r1, adv, eps, self_normalize=False).backward()
    ppo_policy_loss(r2, adv, eps).backward()
    torch.testing.assert_close(r1.grad[:, 0], r2.grad, rtol=1e-12, atol=1e-14)


def _grads(ratio_per_dim: torch.Tensor, adv: torch.Tensor, eps: float, self_normalize: bool):
    r_disc = ratio_per_dim.clone().requires_grad_(True)
    disc_policy_loss(r_disc, adv, eps, self_normalize=self_normalize).backward()
    r_ppo = ratio_per_dim.clone().requires_grad_(True)
    ppo_policy_loss(r_ppo.prod(dim=-1), adv, eps).backward()
    return r_disc.grad, r_ppo.grad


@pytest.mark.parametrize("self_normalize", [False, True])
def test_disc_gradient_survives_where_joint_ratio_is_clipped(self_normalize):
    eps = 0.2
    # sample 0: A > 0, joint ratio 1.5 * 1.05 * 0.95 > 1.2 (clipped for PPO), dims 1 and 2 unclipped
    # sample 1: A < 0, joint ratio 0.5 * 1.05 * 0.95 < 0.8 (clipped for PPO), dims 1 and 2 unclipped
    # sample 2: an ordinary unclipped sample, so the batch has some PPO gradient
    ratio = torch.tensor([[1.5, 1.05, 0.95], [0.5, 1.05, 0.95], [1.01, 0.99, 1.02]], dtype=DTYPE)
    adv = torch.tensor([2.0, -1.5, 0.7], dtype=DTYPE)
    assert float(ratio[0].prod()) > 1 + eps and float(ratio[1].prod()) < 1 - eps
    g_disc, g_ppo = _grads(ratio, adv, eps, self_normalize)

    # PPO: exactly zero for the clipped samples, non-zero for the unclipped one
    assert torch.equal(g_ppo[:2], torch.zeros(2, 3, dtype=DTYPE))
    assert bool((g_ppo[2] != 0).all())

    # DISC: the clipped dimension 0 gives no gradient, the other dimensions do
    assert torch.equal(g_disc[:2, 0], torch.zeros(2, dtype=DTYPE))
    assert bool((g_disc[:2, 1:] != 0).all())

    # exact values: d/d rho_{m,d} of -(1/M) * w_m * A_m / s  with s = mean(w) (detached) or 1
    w = ref_disc_weights(ratio.tolist(), adv.tolist(), eps)
    scale = sum(w) / len(w) if self_normalize else 1.0
    m = ratio.shape[0]
    expected = torch.zeros(m, 3, dtype=DTYPE)
    for i in range(2):
        for d in (1, 2):
            expected[i, d] = -(w[i] / float(ratio[i, d])) * float(adv[i]) / (m * scale)
    torch.testing.assert_close(g_disc[:2], expected[:2], **TOL)


@pytest.mark.parametrize("self_normalize", [False, True])
def test_disc_gradient_is_zero_when_every_dimension_is_clipped(self_normalize):
    eps = 0.2
    ratio = torch.tensor([[1.5, 1.3, 1.25], [0.5, 0.7, 0.75], [1.01, 0.99, 1.02]], dtype=DTYPE)
    adv = torch.tensor([2.0, -1.5, 0.7], dtype=DTYPE)
    g_disc, _ = _grads(ratio, adv, eps, self_normalize)
    assert torch.equal(g_disc[:2], torch.zeros(2, 3, dtype=DTYPE))
    assert bool((g_disc[2] != 0).all())


# ---------------------------------------------------------------------------------------------
# is_loss, kl_loss, clipped_value_loss, gaussian_log_prob_per_dim
# ---------------------------------------------------------------------------------------------


@FAST
@given(m=sizes_m, seed=seeds)
def test_is_loss_matches_loop(m, seed):
    g = torch.Generator().manual_seed(seed)
    log_ratio = 0.3 * torch.randn(m, generator=g, dtype=DTYPE)
    expected = 0.5 * sum(x * x for x in log_ratio.tolist()) / m
    torch.testing.assert_close(is_loss(log_ratio), torch.tensor(expected, dtype=DTYPE), **TOL)


def test_is_loss_zero_at_rho_one_and_gradient_is_log_ratio_over_m():
    torch.testing.assert_close(is_loss(torch.zeros(5, dtype=DTYPE)), torch.tensor(0.0, dtype=DTYPE), rtol=0, atol=0)
    x = torch.tensor([0.1, -0.2, 0.3, 0.0], dtype=DTYPE, requires_grad=True)
    is_loss(x).backward()
    torch.testing.assert_close(x.grad, x.detach() / 4, **TOL)


def _gaussians(m: int, d: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    mean = torch.randn(m, d, generator=g, dtype=DTYPE)
    log_std = 0.5 * torch.randn(m, d, generator=g, dtype=DTYPE)
    old_mean = mean + 0.3 * torch.randn(m, d, generator=g, dtype=DTYPE)
    old_log_std = log_std + 0.3 * torch.randn(m, d, generator=g, dtype=DTYPE)
    return mean, log_std, old_mean, old_log_std


@FAST
@given(m=sizes_m, d=sizes_d, seed=seeds)
def test_kl_loss_matches_closed_form_loop(m, d, seed):
    mean, log_std, old_mean, old_log_std = _gaussians(m, d, seed)
    loss = kl_loss(mean, log_std, old_mean, old_log_std)
    expected = ref_kl(mean.tolist(), log_std.tolist(), old_mean.tolist(), old_log_std.tolist())
    torch.testing.assert_close(loss, torch.tensor(expected, dtype=DTYPE), **TOL)


@FAST
@given(m=sizes_m, d=sizes_d, seed=seeds)
def test_kl_loss_matches_torch_distributions_old_to_new(m, d, seed):
    mean, log_std, old_mean, old_log_std = _gaussians(m, d, seed)
    loss = kl_loss(mean, log_std, old_mean, old_log_std)
    old, new = Normal(old_mean, old_log_std.exp()), Normal(mean, log_std.exp())
    expected = kl_divergence(old, new).sum(dim=-1).mean()
    torch.testing.assert_close(loss, expected, **TOL)


def test_kl_loss_direction_is_old_to_new():
    """KL is asymmetric: the loss is KL(mu || pi), not KL(pi || mu)."""
    mean = torch.zeros(1, 1, dtype=DTYPE)
    log_std = torch.zeros(1, 1, dtype=DTYPE)  # pi = N(0, 1)
    old_mean = torch.zeros(1, 1, dtype=DTYPE)
    old_log_std = torch.full((1, 1), math.log(2.0), dtype=DTYPE)  # mu = N(0, 2)
    # KL(N(0,2) || N(0,1)) = log(1/2) + 4/2 - 1/2 = 1.5 - log 2; reverse = log 2 + 1/8 - 1/2
    loss = kl_loss(mean, log_std, old_mean, old_log_std)
    torch.testing.assert_close(loss, torch.tensor(1.5 - math.log(2.0), dtype=DTYPE), **TOL)
    assert abs(float(loss) - (math.log(2.0) - 0.375)) > 0.1
    torch.testing.assert_close(kl_loss(mean, log_std, mean, log_std), torch.tensor(0.0, dtype=DTYPE), rtol=0, atol=0)


@FAST
@given(m=sizes_m, seed=seeds, eps=clip_eps)
def test_clipped_value_loss_matches_loop(m, seed, eps):
    g = torch.Generator().manual_seed(seed)
    v_old = torch.randn(m, generator=g, dtype=DTYPE)
    v = v_old + 0.5 * torch.randn(m, generator=g, dtype=DTYPE)
    ret = torch.randn(m, generator=g, dtype=DTYPE)
    loss = clipped_value_loss(v, v_old, ret, eps)
    expected = ref_value_loss(v.tolist(), v_old.tolist(), ret.tolist(), eps)
    torch.testing.assert_close(loss, torch.tensor(expected, dtype=DTYPE), **TOL)


def test_clipped_value_loss_hand_values():
    v = torch.tensor([1.0, 0.0], dtype=DTYPE)
    v_old = torch.tensor([0.0, 0.0], dtype=DTYPE)
    ret = torch.tensor([1.0, 3.0], dtype=DTYPE)
    # sample 0: (1-1)^2 = 0 vs (0.2-1)^2 = 0.64 -> 0.64; sample 1: 9 vs 9 -> 9
    loss = clipped_value_loss(v, v_old, ret, 0.2)
    torch.testing.assert_close(loss, torch.tensor(0.5 * (0.64 + 9.0) / 2, dtype=DTYPE), **TOL)


@FAST
@given(m=sizes_m, d=sizes_d, seed=seeds)
def test_gaussian_log_prob_per_dim_ratio_matches_normal(m, d, seed):
    """SPEC step 3: log rho_{t,d} from the closed form equals Normal.log_prob differences."""
    mean, log_std, old_mean, old_log_std = _gaussians(m, d, seed)
    g = torch.Generator().manual_seed(seed + 1)
    actions = old_mean + old_log_std.exp() * torch.randn(m, d, generator=g, dtype=DTYPE)
    log_rho = gaussian_log_prob_per_dim(actions, mean, log_std) - gaussian_log_prob_per_dim(
        actions, old_mean, old_log_std
    )
    expected = Normal(mean, log_std.exp()).log_prob(actions) - Normal(old_mean, old_log_std.exp()).log_prob(actions)
    torch.testing.assert_close(log_rho, expected, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------------------------
# inclusion statistics, eqs. (4) and (5)
# ---------------------------------------------------------------------------------------------


def ref_joint_stat(log_ratio_per_dim: list[list[float]]) -> float:
    total = 0.0
    for row in log_ratio_per_dim:
        rho_t = 1.0
        for x in row:
            rho_t *= math.exp(x)
        total += abs(rho_t - 1.0)
    return total / len(log_ratio_per_dim)


def ref_dim_stat(log_ratio_per_dim: list[list[float]]) -> float:
    vals = [abs(math.exp(x) - 1.0) for row in log_ratio_per_dim for x in row]
    return sum(vals) / len(vals)


@FAST
@given(n=sizes_m, d=sizes_d, seed=seeds)
def test_inclusion_stats_match_loops(n, d, seed):
    g = torch.Generator().manual_seed(seed)
    log_rho = 0.1 * torch.randn(n, d, generator=g, dtype=DTYPE)
    joint = joint_inclusion_stat(log_rho)
    dim = dim_inclusion_stat(log_rho)
    assert joint.shape == () and dim.shape == ()
    torch.testing.assert_close(joint, torch.tensor(ref_joint_stat(log_rho.tolist()), dtype=DTYPE), **TOL)
    torch.testing.assert_close(dim, torch.tensor(ref_dim_stat(log_rho.tolist()), dtype=DTYPE), **TOL)


def test_inclusion_dim_rule_passes_where_joint_rule_fails():
    """High D, small per-dimension deviations: eq. (5) keeps the batch at eps_b = 0.1, eq. (4) drops it."""
    eps_b = 0.1
    n, d = 2048, 17
    signs = torch.where(torch.arange(n) % 2 == 0, 1.0, -1.0).to(DTYPE)
    log_rho = 0.05 * signs[:, None] * torch.ones(n, d, dtype=DTYPE)  # |rho_{t,d} - 1| ~ 0.05
    dim = float(dim_inclusion_stat(log_rho))
    joint = float(joint_inclusion_stat(log_rho))
    expected_dim = (math.expm1(0.05) + -math.expm1(-0.05)) / 2
    expected_joint = (math.expm1(0.85) + -math.expm1(-0.85)) / 2
    assert math.isclose(dim, expected_dim, rel_tol=1e-12)
    assert math.isclose(joint, expected_joint, rel_tol=1e-12)
    assert dim <= eps_b  # eq. (5): included
    assert joint > eps_b  # eq. (4): excluded

    # the same with random small deviations
    g = torch.Generator().manual_seed(0)
    log_rho = 0.06 * torch.randn(n, d, generator=g, dtype=DTYPE)
    assert float(dim_inclusion_stat(log_rho)) <= eps_b
    assert float(joint_inclusion_stat(log_rho)) > eps_b


def test_inclusion_stats_zero_on_policy():
    zeros = torch.zeros(8, 5, dtype=DTYPE)
    assert float(joint_inclusion_stat(zeros)) == 0.0
    assert float(dim_inclusion_stat(zeros)) == 0.0


# ---------------------------------------------------------------------------------------------
# vanishing_fraction, clipped_dim_fraction (SPEC section 6)
# ---------------------------------------------------------------------------------------------


def _diag_batch(m: int, d: int, seed: int):
    ratio_per_dim, adv = make_batch(m, d, seed, spread=0.3)
    # a few exact zero advantages: never counted as clipped
    adv = torch.where(torch.arange(m) % 7 == 3, torch.zeros_like(adv), adv)
    return ratio_per_dim, adv


@FAST
@given(m=sizes_m, d=sizes_d, seed=seeds, eps=clip_eps)
def test_vanishing_fraction_matches_loop(m, d, seed, eps):
    ratio_per_dim, adv = _diag_batch(m, d, seed)
    rows, advs = ratio_per_dim.tolist(), adv.tolist()
    joint_count = 0
    dim_count = 0
    for row, a in zip(rows, advs, strict=True):
        joint = 1.0
        for r in row:
            joint *= r
        joint_count += is_clipped(joint, a, eps)
        dim_count += all(is_clipped(r, a, eps) for r in row)
    got_joint = vanishing_fraction(ratio_per_dim, adv, eps, dimension_wise=False)
    got_dim = vanishing_fraction(ratio_per_dim, adv, eps, dimension_wise=True)
    assert float(got_joint) == pytest.approx(joint_count / m, abs=1e-7)
    assert float(got_dim) == pytest.approx(dim_count / m, abs=1e-7)


@FAST
@given(m=sizes_m, d=sizes_d, seed=seeds, eps=clip_eps)
def test_clipped_dim_fraction_matches_loop(m, d, seed, eps):
    ratio_per_dim, adv = _diag_batch(m, d, seed)
    count = sum(is_clipped(r, a, eps) for row, a in zip(ratio_per_dim.tolist(), adv.tolist(), strict=True) for r in row)
    got = clipped_dim_fraction(ratio_per_dim, adv, eps)
    assert float(got) == pytest.approx(count / (m * d), abs=1e-7)


def test_vanishing_fraction_hand_values():
    eps = 0.2
    ratio = torch.tensor(
        [
            [1.5, 1.05, 0.95],  # A>0: joint clipped, one dim clipped
            [1.5, 1.3, 1.25],  # A>0: joint clipped, all dims clipped
            [0.5, 0.7, 0.75],  # A<0: joint clipped, all dims clipped
            [1.5, 1.3, 1.25],  # A<0: nothing clipped
            [1.5, 1.3, 1.25],  # A=0: nothing clipped
        ],
        dtype=DTYPE,
    )
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0, 0.0], dtype=DTYPE)
    assert float(vanishing_fraction(ratio, adv, eps, dimension_wise=False)) == pytest.approx(3 / 5)
    assert float(vanishing_fraction(ratio, adv, eps, dimension_wise=True)) == pytest.approx(2 / 5)
    assert float(clipped_dim_fraction(ratio, adv, eps)) == pytest.approx(7 / 15)


# rows at the clip bounds (exact in binary with eps = 0.25), beyond them and inside: A > 0, then A < 0
BOUNDS_EPS = 0.25
BOUNDS_RATIO = [[1.25, 1.0], [1.25, 1.25], [1.5, 1.0], [1.5, 1.5], [1.0, 1.0],
                [0.75, 1.0], [0.75, 0.75], [0.5, 1.0], [0.5, 0.5], [1.0, 1.0]]
BOUNDS_ADV = [1.0] * 5 + [-1.0] * 5


def _zero_gradient_rows(loss_of_ratio) -> torch.Tensor:  # noqa: ANN001
    """Which samples get no policy gradient at all, by autograd (a mean loss: one row's gradient is its own)."""
    ratio = torch.tensor(BOUNDS_RATIO, dtype=DTYPE, requires_grad=True)
    loss_of_ratio(ratio, torch.tensor(BOUNDS_ADV, dtype=DTYPE)).backward()
    return (ratio.grad == 0).all(dim=-1)


def test_vanishing_fraction_counts_the_samples_without_gradient_also_exactly_at_the_clip_bounds():
    """A ratio exactly at 1 +- eps still passes the gradient (torch.clamp's bounds are inside): not vanishing."""
    ratio, adv = torch.tensor(BOUNDS_RATIO, dtype=DTYPE), torch.tensor(BOUNDS_ADV, dtype=DTYPE)
    joint = _zero_gradient_rows(lambda r, a: ppo_policy_loss(r.prod(dim=-1), a, BOUNDS_EPS))
    dim_wise = _zero_gradient_rows(lambda r, a: disc_policy_loss(r, a, BOUNDS_EPS, self_normalize=False))
    assert joint.tolist() == [False, True, True, True, False, False, True, True, True, False]
    assert dim_wise.tolist() == [False, False, False, True, False, False, False, False, True, False]
    assert float(vanishing_fraction(ratio, adv, BOUNDS_EPS, dimension_wise=False)) == pytest.approx(
        float(joint.double().mean()), abs=1e-7)
    assert float(vanishing_fraction(ratio, adv, BOUNDS_EPS, dimension_wise=True)) == pytest.approx(
        float(dim_wise.double().mean()), abs=1e-7)
    # pairs: clipped only strictly beyond a bound (1.5 with A > 0, 0.5 with A < 0)
    assert float(clipped_dim_fraction(ratio, adv, BOUNDS_EPS)) == pytest.approx(6 / 20, abs=1e-7)


def test_disc_loss_from_log_ratios_has_the_linear_product_s_gradient_exactly_at_the_clip_bounds():
    """On a bound, the linear form's clamp passes the gradient, so the log form must not count it clipped."""
    adv = torch.tensor(BOUNDS_ADV, dtype=DTYPE)
    ratio = torch.tensor(BOUNDS_RATIO, dtype=DTYPE, requires_grad=True)
    disc_policy_loss(ratio, adv, BOUNDS_EPS, self_normalize=False).backward()
    # the bounds through log1p, as the log form takes them (log(0.75) may differ from log1p(-0.25) in the last bit)
    exact = {1.25: math.log1p(BOUNDS_EPS), 0.75: math.log1p(-BOUNDS_EPS)}
    log_ratio = torch.tensor([[exact.get(r, math.log(r)) for r in row] for row in BOUNDS_RATIO], dtype=DTYPE,
                             requires_grad=True)
    disc_policy_loss_from_log(log_ratio, adv, BOUNDS_EPS, self_normalize=False).backward()
    # d/d log(rho) = rho * d/d rho
    torch.testing.assert_close(log_ratio.grad, ratio.grad * ratio.detach(), **TOL)
    assert (log_ratio.grad[[0, 1, 5, 6]] != 0).all()  # the rows with a dimension on a bound


def test_disc_loss_from_log_ratios_default_is_self_normalized_as_the_linear_one():
    ratio_per_dim, adv = make_batch(32, 6, seed=11)
    default = disc_policy_loss_from_log(torch.log(ratio_per_dim), adv, 0.4)
    expected = ref_disc(ratio_per_dim.tolist(), adv.tolist(), 0.4, self_normalize=True)
    torch.testing.assert_close(default, torch.tensor(expected, dtype=DTYPE), **TOL)
    assert abs(float(default) - ref_disc(ratio_per_dim.tolist(), adv.tolist(), 0.4, self_normalize=False)) > 1e-6


# ---------------------------------------------------------------------------------------------
# trainer helpers: adapt_alpha, learning_rate, normalize_advantages
# ---------------------------------------------------------------------------------------------

LOW, HIGH = 2.0**-10, 64.0


@pytest.mark.parametrize("j_targ", [0.001, 0.002, 0.005, 0.0001])
def test_adapt_alpha_rules(j_targ):
    assert adapt_alpha(1.0, 1.6 * j_targ, j_targ, LOW, HIGH) == 2.0
    assert adapt_alpha(1.0, 10.0 * j_targ, j_targ, LOW, HIGH) == 2.0
    assert adapt_alpha(1.0, j_targ / 1.6, j_targ, LOW, HIGH) == 0.5
    assert adapt_alpha(1.0, 0.0, j_targ, LOW, HIGH) == 0.5
    for j in (j_targ, 1.4 * j_targ, j_targ / 1.4, 1.5 * j_targ, j_targ / 1.5):
        assert adapt_alpha(1.0, j, j_targ, LOW, HIGH) == 1.0
    assert adapt_alpha(0.25, 1.0, j_targ, LOW, HIGH) == 0.5


def test_adapt_alpha_saturates():
    alpha = 1.0
    for _ in range(20):
        alpha = adapt_alpha(alpha, 1.0, 0.001, LOW, HIGH)
    assert alpha == 64.0
    assert adapt_alpha(48.0, 1.0, 0.001, LOW, HIGH) == 64.0
    alpha = 1.0
    for _ in range(30):
        alpha = adapt_alpha(alpha, 0.0, 0.001, LOW, HIGH)
    assert alpha == 2.0**-10
    assert adapt_alpha(1.5 * 2.0**-10, 0.0, 0.001, LOW, HIGH) == 2.0**-10
    # from the floor, one doubling step moves back up
    assert adapt_alpha(2.0**-10, 1.0, 0.001, LOW, HIGH) == 2.0**-9
    assert isinstance(adapt_alpha(1.0, 1.0, 0.001, LOW, HIGH), float)


def test_learning_rate_schedule():
    lr, lr_min, total = 3e-4, 1e-4, 488
    assert learning_rate(0, total, lr, lr_min) == lr
    for k in range(total + 1):
        assert learning_rate(k, total, lr, lr_min) == max(lr_min, lr * (1 - k / total))
    # linear part: k = K/4 -> 0.75 lr; the floor is reached at k >= K*(1 - lr_min/lr) and held
    assert learning_rate(122, total, lr, lr_min) == pytest.approx(0.75 * lr, rel=1e-12)
    k_floor = math.ceil(total * (1 - lr_min / lr))
    assert learning_rate(k_floor - 2, total, lr, lr_min) > lr_min
    assert all(learning_rate(k, total, lr, lr_min) == lr_min for k in range(k_floor + 1, total + 1))
    assert learning_rate(total, total, lr, lr_min) == lr_min
    values = [learning_rate(k, total, lr, lr_min) for k in range(total + 1)]
    assert all(a >= b for a, b in zip(values, values[1:], strict=False))


@FAST
@given(m=st.integers(min_value=2, max_value=256), seed=seeds)
def test_normalize_advantages_with_unit_c_is_standard(m, seed):
    g = torch.Generator().manual_seed(seed)
    adv = 3.0 * torch.randn(m, generator=g, dtype=DTYPE) + 1.0
    out = normalize_advantages(adv, torch.ones(m, dtype=DTYPE))
    a = adv.numpy()
    expected = (a - a.mean()) / (a.std(ddof=0) + 1e-8)
    torch.testing.assert_close(out, torch.from_numpy(expected), **TOL)
    torch.testing.assert_close(out, (adv - adv.mean()) / (adv.std(correction=0) + 1e-8), **TOL)


@FAST
@given(m=st.integers(min_value=2, max_value=256), seed=seeds)
def test_normalize_advantages_matches_spec_step5(m, seed):
    g = torch.Generator().manual_seed(seed)
    adv = 2.0 * torch.randn(m, generator=g, dtype=DTYPE)
    rho = torch.exp(0.5 * torch.randn(m, generator=g, dtype=DTYPE))
    c = torch.clamp(rho, max=1.0)
    out = normalize_advantages(adv, c)
    a, cn = adv.numpy(), c.numpy()
    expected = (a - np.sum(cn * a) / np.sum(cn)) / (np.std(cn * a) + 1e-8)
    torch.testing.assert_close(out, torch.from_numpy(expected), **TOL)


@FAST
@given(m=sizes_m, d=sizes_d, seed=seeds, eps=clip_eps, self_norm=st.booleans())
def test_disc_loss_from_log_ratios_equals_the_linear_product(m, d, seed, eps, self_norm) -> None:
    gen = torch.Generator().manual_seed(seed)
    log_ratio = (torch.randn(m, d, generator=gen, dtype=DTYPE) * 0.4).requires_grad_()
    adv = torch.randn(m, generator=gen, dtype=DTYPE)
    adv[torch.rand(m, generator=gen) < 0.1] = 0.0  # kappa = 0 samples too
    linear = disc_policy_loss(log_ratio.exp(), adv, eps, self_normalize=self_norm)
    (g_linear,) = torch.autograd.grad(linear, log_ratio)
    logged = disc_policy_loss_from_log(log_ratio, adv, eps, self_normalize=self_norm)
    (g_logged,) = torch.autograd.grad(logged, log_ratio)
    # With every advantage 0 the self-normalised loss is 0/0 in both spellings: NaN alike, elsewhere finite.
    torch.testing.assert_close(logged, linear, rtol=1e-9, atol=1e-12, equal_nan=True)
    torch.testing.assert_close(g_logged, g_linear, rtol=1e-9, atol=1e-12, equal_nan=True)
    if bool((adv != 0).any()) or not self_norm:
        assert torch.isfinite(logged) and torch.isfinite(g_logged).all()
