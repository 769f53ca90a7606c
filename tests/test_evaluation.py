"""Evaluation: the background process, its fallback, and the paper's aggregate statistics."""

from __future__ import annotations

import os
import sys
import time

import numpy as np
import pytest

from discrl import PPO
from discrl.evaluation import BackgroundEvaluator, Evaluator, align_on_grid, max_average_return, moving_average


def _snapshot(tiny):
    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.learn(128)
    return model._frozen_policy()


def test_background_matches_foreground_and_survives_a_dead_child(tiny) -> None:
    policy = _snapshot(tiny)
    expected = [Evaluator("Pendulum-v1", 2, 1000).run(policy, seed) for seed in (11, 12, 13)]
    bg = BackgroundEvaluator("Pendulum-v1", 2, 1000)
    bg.submit(1, policy, 11)
    got = bg.collect(block=True)
    assert got == [(1, expected[0])]
    bg._process.terminate()  # the child dies: the remaining jobs run in the foreground
    bg._process.join()
    with pytest.warns(RuntimeWarning, match="foreground"):
        bg.submit(2, policy, 12)
        bg.submit(3, policy, 13)
        rest = bg.collect(block=True)
    assert rest == [(2, expected[1]), (3, expected[2])] and bg.in_flight == 0
    bg.close()


def test_busy_while_the_child_works_and_results_wait_for_collect(tiny) -> None:
    policy = _snapshot(tiny)
    expected = Evaluator("Pendulum-v1", 2, 1000).run(policy, 21)
    bg = BackgroundEvaluator("Pendulum-v1", 2, 1000)
    try:
        assert not bg.busy()  # nothing submitted
        bg.submit(1, policy, 21)
        assert bg.busy()  # 400 Pendulum steps take longer than this line
        deadline = time.monotonic() + 60
        while bg.busy():
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert bg.in_flight == 1  # finished, kept for collect
        assert bg.collect(block=False) == [(1, expected)] and bg.in_flight == 0
    finally:
        bg.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process priorities checked on Linux")
def test_the_child_runs_at_the_lowest_priority(tiny) -> None:
    policy = _snapshot(tiny)
    bg = BackgroundEvaluator("Pendulum-v1", 1, 10)
    try:
        bg.submit(1, policy, 0)
        bg.collect(block=True)  # the child has started and served a job
        child = os.getpriority(os.PRIO_PROCESS, bg._process.pid)
        assert child >= min(os.getpriority(os.PRIO_PROCESS, 0) + 19, 19)
    finally:
        bg.close()
    plain = BackgroundEvaluator("Pendulum-v1", 1, 10, niceness=0)
    try:
        plain.submit(1, policy, 0)
        plain.collect(block=True)
        assert os.getpriority(os.PRIO_PROCESS, plain._process.pid) == os.getpriority(os.PRIO_PROCESS, 0)
    finally:
        plain.close()


def test_moving_average_is_trailing() -> None:
    np.testing.assert_allclose(moving_average(np.array([1.0, 2, 3, 4, 5]), window=2), [1, 1.5, 2.5, 3.5, 4.5])
    np.testing.assert_allclose(moving_average(np.arange(20.0), window=10)[-1], np.mean(np.arange(10, 20)))


def test_max_average_return_on_a_common_grid() -> None:
    steps = np.array([1.0, 2, 3, 4])
    runs = [(steps, np.array([0.0, 10, 20, 5])), (steps, np.array([0.0, 30, 10, 5])),
            (np.array([1.0, 2.5, 4]), np.array([0.0, 20, 5]))]
    grid, matrix = align_on_grid(runs)
    np.testing.assert_array_equal(grid, steps)
    np.testing.assert_allclose(matrix[2], [0, 13.3333333, 15.0, 5])
    best, std, at = max_average_return(runs)
    means = matrix.mean(axis=0)
    assert best == pytest.approx(means.max()) and at == grid[np.argmax(means)]
    assert std == pytest.approx(matrix[:, np.argmax(means)].std())
