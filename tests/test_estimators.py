"""GAE, GAE-V and the reverse linear scan against plain-loop references (SPEC section 4).

The references below are written from the SPEC equations, in pure Python floats:

    delta_t = r_t + gamma * next_values_t - values_t,  c_t = min(1, rho_t)
    A_{T-1} = delta_{T-1};  A_t = delta_t + gamma * lam * (1 - end_t) * c_{t+1} * A_{t+1}
    target_t = values_t + c_t * A_t           (gae: rho = 1, target = values + A)
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from discrl.math.estimators import gae, gae_v, reverse_linear_scan

torch.set_num_threads(1)

FAST = settings(max_examples=50, deadline=None, database=None)
DTYPE = torch.float64
TRAILING_SHAPES = [(), (1,), (3,), (2, 3)]


# ---------------------------------------------------------------------------------------------
# references (pure Python, one column at a time)
# ---------------------------------------------------------------------------------------------


def _columns(x: torch.Tensor) -> list[list]:
    """``[T, *batch]`` -> list of per-column Python lists of length ``T``."""
    flat = x.reshape(x.shape[0], -1)
    return [flat[:, j].tolist() for j in range(flat.shape[1])]


def _from_columns(cols: list[list[float]], like: torch.Tensor) -> torch.Tensor:
    out = torch.tensor(cols, dtype=DTYPE).T if cols else torch.empty(like.shape[0], 0, dtype=DTYPE)
    return out.reshape(like.shape)


def ref_gae_v_recursive(r, v, nv, ends, rho, gamma, lam):
    """The SPEC recursion, one column of Python floats."""
    horizon = len(r)
    c = [min(1.0, x) for x in rho]
    delta = [r[t] + gamma * nv[t] - v[t] for t in range(horizon)]
    adv = [0.0] * horizon
    adv[horizon - 1] = delta[horizon - 1]
    for t in range(horizon - 2, -1, -1):
        not_end = 0.0 if ends[t] else 1.0
        adv[t] = delta[t] + gamma * lam * not_end * c[t + 1] * adv[t + 1]
    target = [v[t] + c[t] * adv[t] for t in range(horizon)]
    return adv, target


def ref_gae_explicit(r, v, nv, ends, gamma, lam):
    """Paper's GAE as an explicit sum: A_t = sum_{l=t}^{end} (gamma lam)^{l-t} delta_l, cut at episode ends."""
    horizon = len(r)
    delta = [r[t] + gamma * nv[t] - v[t] for t in range(horizon)]
    adv = []
    for t in range(horizon):
        total = 0.0
        for k in range(t, horizon):
            total += (gamma * lam) ** (k - t) * delta[k]
            if ends[k]:
                break
        adv.append(total)
    return adv, [v[t] + adv[t] for t in range(horizon)]


def ref_vtrace_target_explicit(r, v, nv, ends, rho, gamma, lam):
    """V-trace target (paper eq. 6, Espeholt et al.) as an explicit double sum.

    v_t = V_t + sum_{l>=t} gamma^{l-t} (prod_{i=t}^{l-1} c_i) * rho_bar_l * delta_l
    with c_i = lam * min(1, rho_i), rho_bar_l = min(1, rho_l), and the trace cut at episode ends
    (no term beyond the first l >= t with end_l). Expanding the SPEC recursion gives the same:
    min(1, rho_t) * prod_{i=t+1}^{l} lam * min(1, rho_i) = lam^{l-t} prod_{i=t}^{l} min(1, rho_i).
    """
    horizon = len(r)
    delta = [r[t] + gamma * nv[t] - v[t] for t in range(horizon)]
    targets = []
    for t in range(horizon):
        total = 0.0
        for k in range(t, horizon):
            trace = 1.0
            for i in range(t, k):
                trace *= lam * min(1.0, rho[i])
            total += gamma ** (k - t) * trace * min(1.0, rho[k]) * delta[k]
            if ends[k]:
                break
        targets.append(v[t] + total)
    return targets


def ref_vtrace_target_explicit_alt(r, v, nv, ends, rho, gamma, lam):
    """Same target in the form V_t + sum_l gamma^{l-t} (prod_{i=t+1}^{l} lam min(1, rho_i)) min(1, rho_t) delta_l."""
    horizon = len(r)
    delta = [r[t] + gamma * nv[t] - v[t] for t in range(horizon)]
    targets = []
    for t in range(horizon):
        total = 0.0
        for k in range(t, horizon):
            trace = 1.0
            for i in range(t + 1, k + 1):
                trace *= lam * min(1.0, rho[i])
            total += gamma ** (k - t) * trace * min(1.0, rho[t]) * delta[k]
            if ends[k]:
                break
        targets.append(v[t] + total)
    return targets


def ref_scan(deltas, decay):
    """x_t = deltas_t + decay_t * x_{t+1}, x_T = 0 (decay's last entry unused)."""
    horizon = len(deltas)
    x = [0.0] * horizon
    nxt = 0.0
    for t in range(horizon - 1, -1, -1):
        x[t] = deltas[t] + (decay[t] * nxt if t < horizon - 1 else 0.0)
        nxt = x[t]
    return x


# ---------------------------------------------------------------------------------------------
# random inputs
# ---------------------------------------------------------------------------------------------


def make_inputs(horizon: int, trailing: tuple[int, ...], seed: int, end_prob: float = 0.2):
    g = torch.Generator().manual_seed(seed)
    shape = (horizon, *trailing)
    rewards = torch.randn(shape, generator=g, dtype=DTYPE)
    values = torch.randn(shape, generator=g, dtype=DTYPE)
    next_values = torch.randn(shape, generator=g, dtype=DTYPE)
    ends = torch.rand(shape, generator=g, dtype=DTYPE) < end_prob
    # terminated steps have next_values = 0 (the caller's job); mimic that on half of the ends
    terminated = ends & (torch.rand(shape, generator=g, dtype=DTYPE) < 0.5)
    next_values = torch.where(terminated, torch.zeros_like(next_values), next_values)
    # rho around 1, some above and some below 1
    rho = torch.exp(0.5 * torch.randn(shape, generator=g, dtype=DTYPE))
    return rewards, values, next_values, ends, rho


def run_reference_columns(fn, *tensors):
    cols = [_columns(x) for x in tensors]
    return [fn(*args) for args in zip(*cols, strict=True)]


horizons = st.integers(min_value=1, max_value=40)
trailing_shapes = st.sampled_from(TRAILING_SHAPES)
seeds = st.integers(min_value=0, max_value=2**31 - 1)
gammas = st.sampled_from([0.99, 0.9, 0.5, 1.0])
lams = st.sampled_from([0.95, 0.8, 0.0, 1.0])


# ---------------------------------------------------------------------------------------------
# gae_v
# ---------------------------------------------------------------------------------------------


@FAST
@given(horizon=horizons, trailing=trailing_shapes, seed=seeds, gamma=gammas, lam=lams)
def test_gae_v_matches_loop_reference(horizon, trailing, seed, gamma, lam):
    rewards, values, next_values, ends, rho = make_inputs(horizon, trailing, seed)
    adv, target = gae_v(rewards, values, next_values, ends, rho, gamma, lam)
    assert adv.shape == rewards.shape and target.shape == rewards.shape
    outs = run_reference_columns(
        lambda r, v, nv, e, p: ref_gae_v_recursive(r, v, nv, e, p, gamma, lam),
        rewards,
        values,
        next_values,
        ends,
        rho,
    )
    ref_adv = _from_columns([o[0] for o in outs], rewards)
    ref_target = _from_columns([o[1] for o in outs], rewards)
    torch.testing.assert_close(adv, ref_adv, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(target, ref_target, rtol=1e-10, atol=1e-10)


@FAST
@given(horizon=horizons, trailing=trailing_shapes, seed=seeds, gamma=gammas, lam=lams)
def test_gae_v_target_equals_explicit_vtrace_sum(horizon, trailing, seed, gamma, lam):
    rewards, values, next_values, ends, rho = make_inputs(horizon, trailing, seed)
    _, target = gae_v(rewards, values, next_values, ends, rho, gamma, lam)
    for ref_fn in (ref_vtrace_target_explicit, ref_vtrace_target_explicit_alt):
        outs = run_reference_columns(
            lambda r, v, nv, e, p, f=ref_fn: f(r, v, nv, e, p, gamma, lam),
            rewards,
            values,
            next_values,
            ends,
            rho,
        )
        torch.testing.assert_close(target, _from_columns(outs, rewards), rtol=1e-10, atol=1e-10)


@FAST
@given(horizon=horizons, trailing=trailing_shapes, seed=seeds, gamma=gammas, lam=lams)
def test_gae_v_with_rho_one_equals_gae(horizon, trailing, seed, gamma, lam):
    rewards, values, next_values, ends, _ = make_inputs(horizon, trailing, seed)
    adv_v, target_v = gae_v(rewards, values, next_values, ends, torch.ones_like(values), gamma, lam)
    adv, target = gae(rewards, values, next_values, ends, gamma, lam)
    torch.testing.assert_close(adv_v, adv, rtol=0, atol=0)
    torch.testing.assert_close(target_v, target, rtol=0, atol=0)


@FAST
@given(horizon=horizons, trailing=trailing_shapes, seed=seeds, gamma=gammas, lam=lams)
def test_gae_v_rho_above_one_is_truncated_to_gae(horizon, trailing, seed, gamma, lam):
    """c = min(1, rho): any rho >= 1 behaves exactly like rho = 1."""
    rewards, values, next_values, ends, rho = make_inputs(horizon, trailing, seed)
    big = 1.0 + rho  # all > 1
    adv_v, target_v = gae_v(rewards, values, next_values, ends, big, gamma, lam)
    adv, target = gae(rewards, values, next_values, ends, gamma, lam)
    torch.testing.assert_close(adv_v, adv, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(target_v, target, rtol=1e-12, atol=1e-12)


def test_gae_v_hand_computed_small_case():
    gamma, lam = 0.5, 0.5
    rewards = torch.tensor([1.0, 2.0, 3.0], dtype=DTYPE)
    values = torch.tensor([0.0, 0.0, 0.0], dtype=DTYPE)
    next_values = torch.tensor([0.0, 0.0, 0.0], dtype=DTYPE)
    ends = torch.tensor([False, False, False])
    rho = torch.tensor([0.5, 0.5, 2.0], dtype=DTYPE)
    adv, target = gae_v(rewards, values, next_values, ends, rho, gamma, lam)
    # A_2 = 3; A_1 = 2 + 0.25 * min(1, 2) * 3 = 2.75; A_0 = 1 + 0.25 * 0.5 * 2.75 = 1.34375
    torch.testing.assert_close(adv, torch.tensor([1.34375, 2.75, 3.0], dtype=DTYPE), rtol=0, atol=1e-15)
    torch.testing.assert_close(target, torch.tensor([0.671875, 1.375, 3.0], dtype=DTYPE), rtol=0, atol=1e-15)


def test_gae_v_returns_the_dtype_of_the_values_whatever_the_dtype_of_rho():
    """rho comes from the policy (float64 in a test, float32 in training); the targets keep the critic's dtype."""
    rewards = torch.tensor([1.0, 2.0, 3.0])
    values = torch.tensor([0.5, 0.25, 0.0])
    ends = torch.tensor([False, False, True])
    rho = torch.tensor([0.5, 2.0, 0.75], dtype=torch.float64)
    adv, target = gae_v(rewards, values, torch.zeros(3), ends, rho, 0.5, 0.5)
    assert adv.dtype == target.dtype == torch.float32
    adv32, target32 = gae_v(rewards, values, torch.zeros(3), ends, rho.float(), 0.5, 0.5)
    torch.testing.assert_close(target, target32, rtol=0, atol=0)
    torch.testing.assert_close(adv, adv32, rtol=0, atol=0)


def test_gae_v_episode_end_cuts_trace():
    gamma, lam = 0.9, 0.8
    rewards = torch.tensor([1.0, 10.0, 100.0], dtype=DTYPE)
    zeros = torch.zeros(3, dtype=DTYPE)
    rho = torch.ones(3, dtype=DTYPE)
    ends = torch.tensor([True, False, True])
    adv, _ = gae_v(rewards, zeros, zeros, ends, rho, gamma, lam)
    torch.testing.assert_close(adv, torch.tensor([1.0, 10.0 + 0.72 * 100.0, 100.0], dtype=DTYPE), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# gae
# ---------------------------------------------------------------------------------------------


@FAST
@given(horizon=horizons, trailing=trailing_shapes, seed=seeds, gamma=gammas, lam=lams)
def test_gae_matches_loop_reference(horizon, trailing, seed, gamma, lam):
    rewards, values, next_values, ends, _ = make_inputs(horizon, trailing, seed)
    adv, target = gae(rewards, values, next_values, ends, gamma, lam)
    assert adv.shape == rewards.shape and target.shape == rewards.shape
    ones = torch.ones_like(values)
    outs = run_reference_columns(
        lambda r, v, nv, e, p: ref_gae_v_recursive(r, v, nv, e, p, gamma, lam),
        rewards,
        values,
        next_values,
        ends,
        ones,
    )
    torch.testing.assert_close(adv, _from_columns([o[0] for o in outs], rewards), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(target, _from_columns([o[1] for o in outs], rewards), rtol=1e-10, atol=1e-10)
    outs = run_reference_columns(
        lambda r, v, nv, e: ref_gae_explicit(r, v, nv, e, gamma, lam),
        rewards,
        values,
        next_values,
        ends,
    )
    torch.testing.assert_close(adv, _from_columns([o[0] for o in outs], rewards), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(target, _from_columns([o[1] for o in outs], rewards), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(target, values + adv, rtol=0, atol=1e-12)


@pytest.mark.parametrize("trailing", [(4,), (2, 3)])
def test_gae_columns_are_independent(trailing):
    """Each trailing column equals gae run on that column alone (shape [T] input)."""
    rewards, values, next_values, ends, _ = make_inputs(17, trailing, seed=3)
    adv, target = gae(rewards, values, next_values, ends, 0.99, 0.95)
    flat = [x.reshape(17, -1) for x in (rewards, values, next_values, ends, adv, target)]
    for j in range(flat[0].shape[1]):
        a_j, t_j = gae(flat[0][:, j], flat[1][:, j], flat[2][:, j], flat[3][:, j], 0.99, 0.95)
        torch.testing.assert_close(a_j, flat[4][:, j], rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(t_j, flat[5][:, j], rtol=1e-12, atol=1e-12)


def test_gae_known_closed_form_without_ends():
    """Constant delta d over T steps: A_t = d * (1 - x^{T-t}) / (1 - x), x = gamma * lam."""
    horizon, gamma, lam = 9, 0.99, 0.95
    rewards = torch.full((horizon,), 2.0, dtype=DTYPE)
    zeros = torch.zeros(horizon, dtype=DTYPE)
    ends = torch.zeros(horizon, dtype=torch.bool)
    adv, _ = gae(rewards, zeros, zeros, ends, gamma, lam)
    x = gamma * lam
    expected = torch.tensor([2.0 * (1 - x ** (horizon - t)) / (1 - x) for t in range(horizon)], dtype=DTYPE)
    torch.testing.assert_close(adv, expected, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# reverse_linear_scan
# ---------------------------------------------------------------------------------------------


finite = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False, allow_infinity=False)
decays = st.floats(min_value=-1.0, max_value=1.0, allow_nan=False, allow_infinity=False)


@FAST
@given(data=st.data(), horizon=st.sampled_from([1, 2, 3, 5, 7, 8, 9, 15, 16, 17, 31, 33, 63, 100]))
def test_reverse_linear_scan_matches_loop(data, horizon):
    deltas = data.draw(st.lists(finite, min_size=horizon, max_size=horizon))
    decay = data.draw(st.lists(decays, min_size=horizon, max_size=horizon))
    out = reverse_linear_scan(torch.tensor(deltas, dtype=DTYPE), torch.tensor(decay, dtype=DTYPE))
    torch.testing.assert_close(out, torch.tensor(ref_scan(deltas, decay), dtype=DTYPE), rtol=1e-9, atol=1e-9)


@FAST
@given(horizon=st.integers(min_value=1, max_value=70), trailing=trailing_shapes, seed=seeds)
def test_reverse_linear_scan_batched_matches_loop(horizon, trailing, seed):
    g = torch.Generator().manual_seed(seed)
    shape = (horizon, *trailing)
    deltas = torch.randn(shape, generator=g, dtype=DTYPE)
    decay = 2.0 * torch.rand(shape, generator=g, dtype=DTYPE) - 1.0
    deltas_in, decay_in = deltas.clone(), decay.clone()
    out = reverse_linear_scan(deltas, decay)
    assert out.shape == deltas.shape
    ref = [ref_scan(d, a) for d, a in zip(_columns(deltas), _columns(decay), strict=True)]
    torch.testing.assert_close(out, _from_columns(ref, deltas), rtol=1e-10, atol=1e-10)
    # inputs are not modified in place
    torch.testing.assert_close(deltas, deltas_in, rtol=0, atol=0)
    torch.testing.assert_close(decay, decay_in, rtol=0, atol=0)


def test_reverse_linear_scan_ignores_last_decay_row():
    deltas = torch.tensor([1.0, 2.0, 3.0], dtype=DTYPE)
    a = reverse_linear_scan(deltas, torch.tensor([0.5, 0.5, 0.0], dtype=DTYPE))
    b = reverse_linear_scan(deltas, torch.tensor([0.5, 0.5, 1e6], dtype=DTYPE))
    expected = torch.tensor([1.0 + 0.5 * (2.0 + 0.5 * 3.0), 2.0 + 0.5 * 3.0, 3.0], dtype=DTYPE)
    torch.testing.assert_close(a, expected, rtol=0, atol=0)
    torch.testing.assert_close(b, expected, rtol=0, atol=0)


def test_reverse_linear_scan_length_one():
    out = reverse_linear_scan(torch.tensor([4.25], dtype=DTYPE), torch.tensor([7.0], dtype=DTYPE))
    torch.testing.assert_close(out, torch.tensor([4.25], dtype=DTYPE), rtol=0, atol=0)


def test_reverse_linear_scan_rejects_mismatched_shapes_and_names_both():
    with pytest.raises(ValueError, match=r"\(3,\).*\(4,\)"):
        reverse_linear_scan(torch.zeros(3, dtype=DTYPE), torch.zeros(4, dtype=DTYPE))


def test_reverse_linear_scan_geometric_sum_exact():
    horizon = 37
    out = reverse_linear_scan(torch.ones(horizon, dtype=DTYPE), torch.full((horizon,), 0.5, dtype=DTYPE))
    expected = torch.tensor([2.0 - 0.5 ** (horizon - 1 - t) for t in range(horizon)], dtype=DTYPE)
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-14)
    assert math.isclose(float(out[-1]), 1.0, abs_tol=0.0)
