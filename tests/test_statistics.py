"""discrl.analysis.statistics: the moving averages, the shared grid of steps and the max average return."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from discrl.analysis.statistics import align_on_grid, full_window_average, max_average_return, moving_average


def _trailing_means(values: np.ndarray, window: int, full_only: bool) -> list[float]:
    """The mean of the last ``window`` points up to each point, one at a time."""
    start = window - 1 if full_only else 0
    return [float(np.mean(values[max(0, i - window + 1):i + 1])) for i in range(start, len(values))]


@pytest.mark.parametrize("window", [1, 3, 10, 25])
def test_moving_average_is_the_mean_of_the_last_window_points_shorter_at_the_start(window: int) -> None:
    values = np.random.default_rng(window).normal(size=20)
    np.testing.assert_allclose(moving_average(values, window), _trailing_means(values, window, False), rtol=1e-12)


def test_the_default_window_is_ten_points() -> None:
    values = np.random.default_rng(0).normal(size=30)
    np.testing.assert_allclose(moving_average(values), _trailing_means(values, 10, False), rtol=1e-12)
    np.testing.assert_allclose(full_window_average(values), _trailing_means(values, 10, True), rtol=1e-12)


@pytest.mark.parametrize("window", [1, 3, 10])
def test_full_window_average_has_only_full_windows(window: int) -> None:
    values = np.random.default_rng(window).normal(size=20)
    averaged = full_window_average(values, window)
    assert len(averaged) == len(values) - window + 1
    np.testing.assert_allclose(averaged, _trailing_means(values, window, True), rtol=1e-12)


def test_full_window_average_is_empty_below_one_window_and_one_point_at_one() -> None:
    assert full_window_average(np.arange(4.0), 5).shape == (0,)
    assert full_window_average(np.arange(5.0), 5).tolist() == [2.0]


def test_averages_do_not_depend_on_the_unit_of_the_returns() -> None:
    values = np.random.default_rng(1).normal(size=12)
    tiny = 1e-30  # returns in any unit: nothing is added to them that a small unit would lose
    np.testing.assert_allclose(moving_average(values * tiny, 4), moving_average(values, 4) * tiny, rtol=1e-9)
    np.testing.assert_allclose(full_window_average(values * tiny, 4), full_window_average(values, 4) * tiny,
                               rtol=1e-9)


def test_the_default_grid_is_the_first_run_s_steps_within_the_range_every_run_covers() -> None:
    first = (np.array([0.0, 10, 20, 30, 40, 50]), np.array([0.0, 1, 2, 3, 4, 5]))
    second = (np.array([10.0, 25, 40]), np.array([0.0, 15, 30]))  # starts at 10, ends at 40: both kept
    grid, matrix = align_on_grid([first, second])
    assert grid.tolist() == [10.0, 20.0, 30.0, 40.0]
    np.testing.assert_allclose(matrix, [[1, 2, 3, 4], [0, 10, 20, 30]])  # linear between the second's points
    # the range is that of the runs' first and last steps, whichever run they are in
    grid, _ = align_on_grid([second, first])
    assert grid.tolist() == [10.0, 25.0, 40.0]


def test_a_given_grid_is_used_as_it_is() -> None:
    run = (np.array([0.0, 10]), np.array([0.0, 100]))
    grid, matrix = align_on_grid([run, run], grid=np.array([2.5, 5.0]))
    assert grid.tolist() == [2.5, 5.0] and matrix.tolist() == [[25.0, 50.0], [25.0, 50.0]]


def test_max_average_return_is_the_best_mean_over_seeds_with_its_spread_and_step() -> None:
    steps = np.array([0.0, 1, 2, 3])
    runs = [(steps, np.array([0.0, 4, 9, 1])), (steps, np.array([0.0, 8, 5, 30])), (steps, np.array([0.0, 6, 7, 2]))]
    best, std, at = max_average_return(runs)
    # means 0, 6, 7, 11: the best is at step 3, where the seeds scored 1, 30 and 2
    assert best == pytest.approx(11.0) and at == 3.0
    assert std == pytest.approx(math.sqrt(((1 - 11) ** 2 + (30 - 11) ** 2 + (2 - 11) ** 2) / 2))


def test_max_average_return_of_one_seed_has_no_spread_and_no_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's std of one value with ddof 1 warns "Degrees of freedom <= 0"
        best, std, at = max_average_return([(np.array([0.0, 1, 2]), np.array([3.0, 9, 4]))])
    assert (best, at) == (9.0, 1.0) and math.isnan(std)


def test_float32_returns_are_averaged_in_double_precision() -> None:
    values = np.random.default_rng(2).normal(1000.0, 300.0, 50).astype(np.float32)
    exact = values.astype(np.float64)
    assert np.array_equal(moving_average(values, 7), moving_average(exact, 7))
    assert np.array_equal(full_window_average(values, 7), full_window_average(exact, 7))


def test_the_default_grid_is_in_float_steps_even_from_integer_steps() -> None:
    steps = np.array([0, 1000, 2000])
    grid, matrix = align_on_grid([(steps, np.array([0.0, 1, 2])), (steps, np.array([2.0, 1, 0]))])
    assert grid.dtype == np.float64 and grid.tolist() == [0.0, 1000.0, 2000.0]


def test_two_seeds_have_a_spread() -> None:
    steps = np.array([0.0, 1])
    best, std, at = max_average_return([(steps, np.array([0.0, 4])), (steps, np.array([0.0, 6]))])
    assert (best, at) == (5.0, 1.0) and std == pytest.approx(math.sqrt(2.0))
