"""Statistics across tasks and seeds in the way of Agarwal et al. (NeurIPS 2021, "Deep RL at the edge
of the statistical precipice"), with SciPy in place of rliable (whose repository is archived).

Scores are per task, one per run (seed), normalised by a stated reference (for example the paper's
PPO figure): ``{task: array of run scores}``. The interquartile mean (IQM) is the mean of the
middle 50% of all runs' scores pooled over tasks; its 95% interval comes from the stratified
bootstrap (each task's runs resampled with replacement on their own, as rliable does, which is
SciPy's ``bootstrap`` over several samples); the probability of improvement is, averaged over
tasks, P(X > Y) + P(X = Y) / 2 for a run X of one algorithm and a run Y of the other.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

__all__ = [
    "sample_std", "iqm", "normalise", "stratified_bootstrap_ci", "iqm_with_ci", "probability_of_improvement",
    "probability_of_improvement_with_ci", "performance_profile",
]

Scores = Mapping[str, Sequence[float]]  # task -> one score per run


def sample_std(values: Sequence[float]) -> float:
    """The sample standard deviation (ddof 1); NaN for fewer than two values, where a spread is undefined."""
    values = np.asarray(values, dtype=np.float64)
    return float(values.std(ddof=1)) if len(values) > 1 else float("nan")


def iqm(values: Sequence[float] | np.ndarray) -> float:
    """The interquartile mean: the mean of the middle 50% (``scipy.stats.trim_mean`` with 0.25 cut each side)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(values, dtype=np.float64).ravel(), 0.25))


def normalise(scores: Scores, reference: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Each task's scores divided by its reference (tasks without one are left out)."""
    return {task: np.asarray(v, dtype=np.float64) / reference[task] for task, v in scores.items() if task in reference}


def stratified_bootstrap_ci(
    samples: Sequence[np.ndarray], statistic: Callable[..., float], confidence: float = 0.95, resamples: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """The percentile interval of ``statistic(*samples)`` when each sample is resampled on its own.

    A sample of one value cannot be resampled into anything else: its interval is a point.
    """
    from scipy.stats import bootstrap

    samples = [np.asarray(s, dtype=np.float64) for s in samples]
    varying = [i for i, s in enumerate(samples) if len(s) > 1]  # SciPy resamples only these; a single run stays
    if not varying:
        value = float(statistic(*samples))
        return value, value

    def with_fixed(*resampled: np.ndarray) -> float:
        full = list(samples)
        for i, s in zip(varying, resampled):
            full[i] = s
        return float(statistic(*full))

    result = bootstrap(
        tuple(samples[i] for i in varying), with_fixed, n_resamples=resamples, confidence_level=confidence,
        method="percentile", vectorized=False, random_state=np.random.default_rng(seed),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def iqm_with_ci(scores: Scores, confidence: float = 0.95, resamples: int = 2000, seed: int = 0) -> tuple[
        float, float, float]:
    """``(IQM, low, high)`` of the runs pooled over tasks, with the stratified bootstrap's interval."""
    samples = [np.asarray(v, dtype=np.float64) for v in scores.values()]
    low, high = stratified_bootstrap_ci(samples, lambda *xs: iqm(np.concatenate(xs)), confidence, resamples, seed)
    return iqm(np.concatenate(samples)), low, high


def _p_greater(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + P(X = Y) / 2 over all pairs (the Mann-Whitney U statistic over ``len(x) * len(y)``)."""
    diff = np.subtract.outer(x, y)
    return float(((diff > 0) + 0.5 * (diff == 0)).mean())


def probability_of_improvement(x: Scores, y: Scores) -> float:
    """The average over the tasks both have of P(a run of X scores above a run of Y)."""
    tasks = [t for t in x if t in y]
    return float(np.mean([_p_greater(np.asarray(x[t], float), np.asarray(y[t], float)) for t in tasks]))


def probability_of_improvement_with_ci(
    x: Scores, y: Scores, confidence: float = 0.95, resamples: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """``(P(X > Y), low, high)``, each algorithm's runs resampled within each task."""
    tasks = [t for t in x if t in y]
    samples = [np.asarray(x[t], float) for t in tasks] + [np.asarray(y[t], float) for t in tasks]
    k = len(tasks)

    def statistic(*xs: np.ndarray) -> float:
        return float(np.mean([_p_greater(xs[i], xs[k + i]) for i in range(k)]))

    low, high = stratified_bootstrap_ci(samples, statistic, confidence, resamples, seed)
    return probability_of_improvement(x, y), low, high


def performance_profile(scores: Scores, thresholds: Sequence[float]) -> np.ndarray:
    """The fraction of all runs (pooled over tasks) whose normalised score exceeds each threshold."""
    pooled = np.concatenate([np.asarray(v, dtype=np.float64) for v in scores.values()])
    return np.array([(pooled > tau).mean() for tau in thresholds])
