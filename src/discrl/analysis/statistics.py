"""The paper's statistics over seeds: moving averages, a shared grid of steps, max average return."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["moving_average", "full_window_average", "align_on_grid", "max_average_return",
           "max_average_return_interval", "early_maximum", "FIRST_EVALUATIONS", "EARLY_SHARE"]

FIRST_EVALUATIONS = 10  # a maximum at one of a run's first 10 evaluations is its untrained policy's, or nearly
EARLY_SHARE = 0.05  # or within the first 5% of its schedule's steps


def moving_average(values: np.ndarray, window: int = 10) -> np.ndarray:
    """Trailing moving average over ``window`` points (shorter at the start), same length."""
    values = np.asarray(values, dtype=np.float64)
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def align_on_grid(
    runs: Sequence[tuple[np.ndarray, np.ndarray]], grid: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Put every seed's ``(steps, returns)`` on one grid of training steps by linear interpolation.

    The default grid is the first run's evaluation steps, cut to the range all runs cover.
    Returns ``(grid, matrix [seeds, len(grid)])``.
    """
    if grid is None:
        last = min(float(s[-1]) for s, _ in runs)
        first = max(float(s[0]) for s, _ in runs)
        base = np.asarray(runs[0][0], dtype=np.float64)
        grid = base[(base >= first) & (base <= last)]
    matrix = np.stack([np.interp(grid, s, r) for s, r in runs])
    return grid, matrix


def max_average_return(runs: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float, float]:
    """Tables 1 and 2: average over seeds on one grid, take the max over the grid.

    Returns ``(max average return, the sample std across seeds at that point, training step of it)``:
    the sample std (ddof 1), as the tables give it, NaN for one seed.
    """
    grid, matrix = align_on_grid(runs)
    mean = matrix.mean(axis=0)
    best = int(np.argmax(mean))
    at_best = matrix[:, best]
    std = float(at_best.std(ddof=1)) if len(at_best) > 1 else float("nan")
    return float(mean[best]), std, float(grid[best])


def full_window_average(values: np.ndarray, window: int = 10) -> np.ndarray:
    """Trailing means over full windows only: ``len(values) - window + 1`` points (none if fewer values).

    Unlike ``moving_average`` it has no shorter windows at the start, where a few early evaluations
    would stand for the whole window.
    """
    values = np.asarray(values, dtype=np.float64)
    if len(values) < window:
        return np.empty(0)
    csum = np.cumsum(np.insert(values, 0, 0.0))
    return (csum[window:] - csum[:-window]) / window


def max_average_return_interval(matrix: np.ndarray, confidence: float = 0.95, resamples: int = 2000,
                                seed: int = 0) -> tuple[float, float] | None:
    """The percentile bootstrap interval of the max average return: the seeds (``matrix``'s rows, on one grid)
    resampled with replacement (SciPy's ``bootstrap``), the max over the grid of their mean each time.

    None for one seed: resampling it gives it back, an interval of one point that would say nothing.
    """
    from scipy.stats import bootstrap

    matrix = np.asarray(matrix, dtype=np.float64)
    if len(matrix) < 2:
        return None

    def statistic(index: np.ndarray) -> float:
        return float(matrix[index.astype(int)].mean(axis=0).max())

    result = bootstrap((np.arange(len(matrix)),), statistic, n_resamples=resamples, confidence_level=confidence,
                       method="percentile", vectorized=False, random_state=np.random.default_rng(seed))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def early_maximum(index: int, step: float, schedule: float, first: int = FIRST_EVALUATIONS,
                  share: float = EARLY_SHARE) -> bool:
    """Whether a maximum at grid point ``index`` (step ``step``) lies in a run's first ``first`` evaluations
    or its first ``share`` of ``schedule``'s steps: a policy barely trained (Ant's standing still scores ~1,000)."""
    return index < first or step <= share * schedule
