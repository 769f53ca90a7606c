"""discrl.analysis.aggregate against values worked out by hand and against rliable's definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from discrl.analysis.aggregate import (
    iqm,
    iqm_with_ci,
    normalise,
    performance_profile,
    probability_of_improvement,
    probability_of_improvement_with_ci,
    sample_std,
)


def test_sample_std_uses_n_minus_one_and_is_undefined_for_one_seed() -> None:
    assert sample_std([1.0, 3.0]) == pytest.approx(math.sqrt(2.0))  # population std would say 1.0
    assert math.isnan(sample_std([5.0]))


def test_iqm_is_the_mean_of_the_middle_half_and_ignores_an_outlier() -> None:
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)  # (3 + 4 + 5 + 6) / 4
    assert iqm([1, 2, 3, 4, 100, 5, 6, 7]) == pytest.approx(4.5)
    scores = np.random.default_rng(0).normal(size=(5, 7))  # rliable: trim_mean(scores, 0.25, axis=None)
    pooled = np.sort(scores.ravel())[8:-8]  # 35 values: int(0.25 * 35) = 8 cut from each side
    assert iqm(scores) == pytest.approx(pooled.mean())


def test_probability_of_improvement_by_hand() -> None:
    assert probability_of_improvement({"a": [3, 4]}, {"a": [1, 2]}) == 1.0
    assert probability_of_improvement({"a": [1, 2]}, {"a": [1, 2]}) == 0.5  # (0.5 + 0 + 1 + 0.5) / 4
    assert probability_of_improvement({"a": [1, 2]}, {"a": [3, 4]}) == 0.0
    # averaged over tasks; a task only one algorithm has is left out
    assert probability_of_improvement({"a": [3], "b": [0], "c": [9]}, {"a": [1], "b": [1]}) == 0.5


def test_the_bootstrap_interval_holds_the_true_value_and_shrinks_with_more_seeds() -> None:
    rng = np.random.default_rng(1)
    widths = []
    for seeds in (5, 40):
        scores = {task: rng.normal(1.0, 0.2, seeds) for task in ("a", "b", "c")}
        value, low, high = iqm_with_ci(scores, resamples=1000)
        assert low <= 1.0 <= high and low <= value <= high  # the IQM of a normal law is its mean
        widths.append(high - low)
    assert widths[1] < 0.7 * widths[0]  # about sqrt(5 / 40) of it in the long run


def test_improvement_interval_and_constructed_extremes() -> None:
    better = {"a": np.array([2.0, 2.1, 2.2]), "b": np.array([3.0, 3.1, 3.2])}
    worse = {"a": np.array([1.0, 1.1, 1.2]), "b": np.array([1.0, 1.1, 1.2])}
    assert probability_of_improvement_with_ci(better, worse, resamples=500) == (1.0, 1.0, 1.0)
    value, low, high = probability_of_improvement_with_ci(worse, worse, resamples=500)
    assert value == 0.5 and low < 0.5 < high


def test_normalise_and_performance_profile() -> None:
    scores = normalise({"Hopper-v5": [1000, 2000], "Ant-v5": [3000, 4000], "Other": [1]},
                       {"Hopper-v5": 2000.0, "Ant-v5": 2000.0})
    assert set(scores) == {"Hopper-v5", "Ant-v5"}
    assert performance_profile(scores, [0.0, 1.0, 1.75]).tolist() == [1.0, 0.5, 0.25]  # 0.5, 1.0, 1.5, 2.0
