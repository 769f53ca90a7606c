"""Trust-PCL's path consistency, its loss and its relative-entropy coefficient against plain loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from discrl.math.path_consistency import (
    best_relative_entropy_coef,
    discounted_window_sum,
    path_consistency,
    pcl_loss,
)

GAMMA, TAU, LAM = 0.9, 0.05, 0.3


def _episodes(horizon: int = 6, lengths: tuple[int, ...] = (6, 4, 1)) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    shape = (horizon, len(lengths))
    return {name: torch.randn(shape, generator=g, dtype=torch.float64)
            for name in ("rewards", "log_probs", "target_log_probs", "values", "target_values")} | {
        "final_values": torch.randn(len(lengths), generator=g, dtype=torch.float64),
        "lengths": torch.tensor(lengths)}


def _loop_consistency(e: dict[str, torch.Tensor], b: int, t: int, rollout: int) -> float:
    """C_t of sub-episode b, one term at a time."""
    length = int(e["lengths"][b])
    d = min(rollout, length - t)
    total = -float(e["values"][t, b])
    for i in range(d):
        total += GAMMA**i * (float(e["rewards"][t + i, b]) - (TAU + LAM) * float(e["log_probs"][t + i, b])
                             + LAM * float(e["target_log_probs"][t + i, b]))
    last = float(e["final_values"][b]) if t + d == length else float(e["target_values"][t + d, b])
    return total + GAMMA**d * last


@pytest.mark.parametrize("rollout", [1, 3, 10])
def test_the_path_consistency_is_the_loop_over_each_sub_episode(rollout: int) -> None:
    e = _episodes()
    c = path_consistency(**e, gamma=GAMMA, rollout=rollout, tau=TAU, lam=LAM)
    for b, length in enumerate(e["lengths"].tolist()):
        for t in range(6):
            expected = _loop_consistency(e, b, t, rollout) if t < length else 0.0
            assert float(c[t, b]) == pytest.approx(expected, abs=1e-12), (b, t)


def test_the_window_sum_stops_at_the_end() -> None:
    x = torch.arange(1.0, 5.0)[:, None]
    assert discounted_window_sum(x, 0.5, 2)[:, 0].tolist() == [1 + 0.5 * 2, 2 + 0.5 * 3, 3 + 0.5 * 4, 4]


def test_the_loss_s_gradients_are_the_clipped_consistency_s() -> None:
    """d loss / d V(s_t) = -w A_t; d loss / d log pi(a_k) = -sum over the windows holding k of gamma^(k-t) A_t."""
    e, rollout, clip = _episodes(), 3, 0.5
    log_probs = e["log_probs"].clone().requires_grad_(True)
    values = e["values"].clone().requires_grad_(True)
    c = path_consistency(e["rewards"], log_probs, e["target_log_probs"], values, e["target_values"],
                         e["final_values"], e["lengths"], GAMMA, rollout, TAU, LAM)
    pcl_loss(c, log_probs, values, e["lengths"], GAMMA, rollout, clip, critic_weight=2.0).backward()
    adv = c.detach().clamp(-clip, clip)
    batch = len(e["lengths"])
    for b, length in enumerate(e["lengths"].tolist()):
        for k in range(6):
            want_v = -2.0 * float(adv[k, b]) / batch if k < length else 0.0
            want_p = -sum(GAMMA ** (k - t) * float(adv[t, b]) for t in range(max(0, k - rollout + 1), k + 1)
                          ) / batch if k < length else 0.0
            assert float(values.grad[k, b]) == pytest.approx(want_v, abs=1e-12)
            assert float(log_probs.grad[k, b]) == pytest.approx(want_p, abs=1e-12)


def test_the_relative_entropy_coefficient_meets_the_divergence_bound() -> None:
    rng = np.random.default_rng(0)
    returns, lengths = rng.normal(100.0, 30.0, 20), np.full(20, 50)
    lam = best_relative_entropy_coef(returns, lengths, max_divergence=0.001)
    top = returns.max()
    log_z = top / lam + math.log(np.mean(np.exp((returns - top) / lam)))
    kl = np.mean(np.exp(returns / lam - log_z) * returns / lam) - log_z
    assert kl == pytest.approx(0.001 * 50, rel=0.05)  # the bisection's resolution
    assert best_relative_entropy_coef(returns[:8], lengths[:8], 0.001) == 500.0  # too few episodes: the middle
    assert best_relative_entropy_coef(returns, lengths, 0.01) < lam  # a looser bound: a weaker pull
