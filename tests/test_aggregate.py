"""discrl.analysis.aggregate against values worked out by hand and against rliable's definitions."""

from __future__ import annotations

import math
import warnings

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
    stratified_bootstrap_ci,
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


def _float32_scores(n: int, seed: int = 0) -> np.ndarray:
    """Scores as a float32 log stores them: their sums in float32 and in float64 differ in the last bits."""
    return np.random.default_rng(seed).normal(1.0, 0.3, n).astype(np.float32)


def test_float32_scores_are_summed_in_double_precision() -> None:
    scores = _float32_scores(41)
    exact = scores.astype(np.float64)
    assert iqm(scores) == iqm(exact)
    assert sample_std(scores) == sample_std(exact)
    normalised = normalise({"a": scores}, {"a": 3.0})["a"]
    assert normalised.dtype == np.float64 and np.array_equal(normalised, exact / 3.0)
    # a float32 score of 0.1 is a little above the threshold 0.1, as its exact value is
    assert performance_profile({"a": np.array([0.1], np.float32)}, [0.1]).tolist() == [1.0]
    pooled_mean = lambda *xs: float(np.mean(np.concatenate(xs)))  # noqa: E731
    assert (stratified_bootstrap_ci([scores[:20], scores[20:]], pooled_mean, resamples=200)
            == stratified_bootstrap_ci([exact[:20], exact[20:]], pooled_mean, resamples=200))


def test_one_seed_has_no_spread_and_no_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's std of one value with ddof 1 warns "Degrees of freedom <= 0"
        assert math.isnan(sample_std([5.0]))
        assert math.isnan(sample_std([]))


def test_runs_of_one_seed_give_a_point_interval_at_the_statistic() -> None:
    assert stratified_bootstrap_ci([np.array([3.0]), np.array([5.0])], lambda a, b: float(a[0] + b[0])) == (8.0, 8.0)
    # two seeds are enough to resample
    low, high = stratified_bootstrap_ci([np.array([0.0, 1.0])], lambda a: float(a.mean()), resamples=200)
    assert low == 0.0 and high == 1.0


def test_a_task_with_one_seed_stays_fixed_while_the_others_are_resampled() -> None:
    many, one = np.array([0.0, 1.0, 2.0, 3.0]), np.array([10.0])
    seen = []

    def statistic(a: np.ndarray, b: np.ndarray) -> float:
        seen.append(b.tolist())
        return float(a.mean() + b.mean())

    with_one = stratified_bootstrap_ci([many, one], statistic, resamples=100)
    assert all(b == [10.0] for b in seen)
    # the single seed draws nothing from the generator: the interval is the others' moved by its value
    alone = stratified_bootstrap_ci([many], lambda a: float(a.mean()), resamples=100)
    assert with_one == pytest.approx((alone[0] + 10.0, alone[1] + 10.0))


def test_the_statistic_is_computed_once_per_resample_2000_by_default() -> None:
    calls = []

    def statistic(a: np.ndarray) -> float:
        calls.append(1)
        return float(a.mean())

    stratified_bootstrap_ci([np.arange(5.0)], statistic, resamples=50)
    assert len(calls) == 50
    calls.clear()
    stratified_bootstrap_ci([np.arange(5.0)], statistic)
    assert len(calls) == 2000


def test_the_interval_widens_with_the_confidence_and_is_95_percent_by_default() -> None:
    sample = [np.random.default_rng(3).normal(size=30)]
    mean = lambda a: float(a.mean())  # noqa: E731
    narrow = stratified_bootstrap_ci(sample, mean, confidence=0.5, resamples=500)
    wide = stratified_bootstrap_ci(sample, mean, confidence=0.99, resamples=500)
    assert wide[0] < narrow[0] < narrow[1] < wide[1]
    assert stratified_bootstrap_ci(sample, mean, resamples=500) == stratified_bootstrap_ci(
        sample, mean, confidence=0.95, resamples=500)


@pytest.mark.parametrize("interval", ["iqm", "improvement", "bootstrap"])
def test_an_interval_is_reproduced_by_its_seed_and_moves_with_another(interval: str) -> None:
    rng = np.random.default_rng(2)
    x = {task: rng.normal(1.0, 0.3, 6) for task in ("a", "b")}
    y = {task: rng.normal(1.0, 0.3, 6) for task in ("a", "b")}

    def run(**seed: int) -> tuple[float, ...]:
        if interval == "iqm":
            return iqm_with_ci(x, resamples=300, **seed)
        if interval == "improvement":
            return probability_of_improvement_with_ci(x, y, resamples=300, **seed)
        return stratified_bootstrap_ci(list(x.values()), lambda *xs: iqm(np.concatenate(xs)), resamples=300, **seed)

    assert run(seed=5) == run(seed=5)
    assert run(seed=5) != run(seed=6)
    assert run() == run() == run(seed=0)  # without one, seed 0: a table made without a seed is remade by naming it


@pytest.mark.parametrize("interval", ["iqm", "improvement"])
def test_the_report_s_intervals_take_2000_resamples_at_95_percent_by_default(interval: str, monkeypatch) -> None:  # noqa: ANN001
    from discrl.analysis import aggregate

    taken = []
    monkeypatch.setattr(aggregate, "stratified_bootstrap_ci",
                        lambda samples, statistic, confidence, resamples, seed: taken.append(
                            (confidence, resamples, seed)) or (0.0, 1.0))
    scores = {"a": [1.0, 2.0]}
    if interval == "iqm":
        aggregate.iqm_with_ci(scores)
    else:
        aggregate.probability_of_improvement_with_ci(scores, scores)
    assert taken == [(0.95, 2000, 0)]
