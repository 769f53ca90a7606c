"""Runs compared at equal steps: their evaluations cut at a number of steps, or at the fewest steps
that any run of the same task and learning-rate schedule reached (``discrl table/report --at-steps``,
and aggregate.md's second look), so that a run further along gains nothing from its extra steps.

A group is one task and algorithm label (``discrl.analysis.runs.group_by_settings``); a comparison is a task
and schedule: a peer's 300k-step run is another experiment than a 10M-step run of the same task.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping
from pathlib import Path

import numpy as np

from discrl.analysis.pooling import is_stopped_short
from discrl.analysis.runs import read_eval, schedule_label

__all__ = ["AtSteps", "Evaluations", "Key", "ReportError", "evaluations", "ends", "comparisons", "common", "cut",
           "named", "common_steps", "resolve"]

AtSteps = int | float | str | None  # steps, "common" (the fewest of a task and schedule), or None (whole runs)
Evaluations = list[tuple[np.ndarray, np.ndarray]]  # a group's runs' (steps, returns)
Key = tuple[str, str]  # a group: its task (with env_kwargs) and its algorithm's label (with its settings note)


class ReportError(ValueError):
    """Runs that cannot be reported as asked (no evaluation at or before the steps to cut at)."""


def evaluations(runs: list[Path], at_steps: float | None = None) -> Evaluations:
    """Each run's ``(steps, evaluation returns)``, only those at or before ``at_steps`` when it is given.

    The runs are the seeds of one group, to be averaged on one grid of steps: runs whose evaluations
    share no stretch of steps (one stopped before another's first evaluation) raise ``ReportError``.
    """
    data = [read_eval(r) for r in runs]
    if at_steps is not None:
        data = cut(data, at_steps)
        empty = [str(run) for run, (s, _) in zip(runs, data) if not len(s)]
        if empty:
            raise ReportError(f"no evaluation at or before {at_steps:,.0f} steps in {', '.join(empty)}")
    if all(len(s) for s, _ in data) and max(s[0] for s, _ in data) > min(s[-1] for s, _ in data):
        spans = ", ".join(f"{run} from {s[0]:,.0f} to {s[-1]:,.0f}" for run, (s, _) in zip(runs, data))
        raise ReportError(f"seeds of one group share no steps to average them on (evaluations: {spans}): "
                          f"train the shorter runs on, or leave them out")
    return data


def ends(evals: Mapping[Key, Evaluations], sets: Mapping[Key, Hashable] | None = None,
          ) -> dict[Hashable, list[tuple[float, float]]]:
    """Each run's last and first evaluation step (the grid's spacing), per task or per ``sets[group]``."""
    found: dict[Hashable, list[tuple[float, float]]] = {}
    for key, data in evals.items():
        found.setdefault(sets[key] if sets else key[0], []).extend((float(s[-1]), float(s[0])) for s, _ in data)
    return found


def comparisons(groups: Mapping[Key, list[Path]]) -> dict[Key, tuple[str, str]]:
    """Each group's comparison: its task and learning-rate schedule, the runs meant to be compared at equal
    steps (a peer's 300k-step run is not cut a 10M-step run short, nor the other way round)."""
    return {key: (key[0], schedule_label(runs[0])) for key, runs in groups.items()}


def common(evals: Mapping[Key, Evaluations], sets: Mapping[Key, tuple[str, str]],
           ) -> tuple[dict[tuple[str, str], float], set[tuple[str, str]]]:
    """Per comparison: the fewest steps any of its runs reached, and the comparisons where a run stopped
    short of the furthest by more than its own grid's spacing (a run evaluated every k-th iteration may
    end up to k - 1 iterations before the others without having stopped short)."""
    spans = ends(evals, sets)
    fewest = {c: min(last for last, _ in pairs) for c, pairs in spans.items()}
    furthest = {c: max(last for last, _ in pairs) for c, pairs in spans.items()}
    short = {c for c, pairs in spans.items() if any(furthest[c] - last > first for last, first in pairs)}
    return fewest, short


def cut(data: Evaluations, at_steps: float) -> Evaluations:
    return [(s[s <= at_steps], r[s <= at_steps]) for s, r in data]


def named(comparisons: Iterable[tuple[str, str]], at: Mapping[tuple[str, str], float] | None = None) -> str:
    """"Humanoid-v5 (10M schedule)", with " at 800,768" where ``at`` gives the steps of its cut."""
    return ", ".join(f"{task} ({schedule} schedule)" + (f" at {at[(task, schedule)]:,.0f}" if at else "")
                     for task, schedule in sorted(comparisons))


def common_steps(groups: Mapping[Key, list[Path]]) -> dict[Key, float]:
    """Per group: the fewest steps any run of its task and learning-rate schedule reached."""
    return _common_steps(groups, {key: evaluations(runs) for key, runs in groups.items()}, comparisons(groups))


def _common_steps(groups: Mapping[Key, list[Path]], evals: Mapping[Key, Evaluations],
                  sets: Mapping[Key, tuple[str, str]]) -> dict[Key, float]:
    fewest, _ = common(evals, sets)
    return {key: fewest[sets[key]] for key in groups}


def resolve(groups: Mapping[Key, list[Path]], at_steps: AtSteps) -> tuple[dict[Key, float] | None, str]:
    """``at_steps`` as the steps to cut each group's runs at (None: not cut), and a line that says so."""
    if at_steps is None:
        return None, ""
    if at_steps != "common":
        if isinstance(at_steps, str) or not at_steps > 0:
            raise ReportError(f"--at-steps takes a positive number of steps or 'common', not {at_steps!r}")
        return {key: float(at_steps) for key in groups}, f"Every run cut first at {at_steps:,.0f} steps (--at-steps)."
    evals, sets = {key: evaluations(runs) for key, runs in groups.items()}, comparisons(groups)
    # the rows of runs stopped short of their schedule (the report's own rows) do not set the cut where a
    # row of its task and schedule reached it: they are shown whole beside the others, cut at the same steps
    reached = {sets[key] for key in groups if not is_stopped_short(key[1])}
    setting = [key for key in groups if sets[key] not in reached or not is_stopped_short(key[1])]
    per_comparison, _ = common({key: evals[key] for key in setting}, sets)
    fewest = {key: per_comparison[sets[key]] for key in groups}
    for key, runs in groups.items():
        for run, (steps, _) in zip(runs, evals[key]):
            if steps[0] > fewest[key]:
                raise ReportError(f"--at-steps common: {run}'s first evaluation, at {steps[0]:,.0f} steps, comes "
                                  f"after {fewest[key]:,.0f}, where the shortest run of its task and schedule "
                                  "stopped")
    per_comparison = sorted({sets[k]: v for k, v in fewest.items()}.items())
    at = "; ".join(f"{named([c])}: {steps:,.0f}" for c, steps in per_comparison)
    return fewest, f"Every run cut first at the fewest steps of its task and schedule (--at-steps common): {at}."
