"""Which runs a report pools: a group's seeds that reached their learning-rate schedule's budget.

A group (``runs.group_by_settings``: one task, algorithm, settings and schedule) pools only its runs
that reached the schedule's last iteration (within one evaluation spacing: a run evaluated every k-th
iteration may stop up to k - 1 iterations before it). Runs stopped short of it are rows of their own,
one per point they stopped at (runs within one spacing of each other together), labelled with their
steps, so that a 0.8M-step speed experiment or a run still going never pulls down a 10M-step row.
A task's main rows are the paper's algorithms with the paper's settings and budget (labels without
a settings note); everything else is shown beside them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from discrl.analysis.runs import TABLE1_COLUMNS, read_eval, schedule_label, schedule_of

__all__ = ["MAIN_LABELS", "reached_schedule", "stopped_label", "is_stopped_short", "base_label", "split_stopped_short",
           "pooled_groups", "contributions_markdown"]

MAIN_LABELS = TABLE1_COLUMNS  # the paper's Table 1 algorithms: a group so labelled ran the paper's settings
_STOPPED = "stopped at "

Key = tuple[str, str]


def _ends(run: Path) -> tuple[float, float]:
    """A run's last evaluation step and its grid's spacing (its first evaluation step, at least 1)."""
    steps = read_eval(run)[0]
    return (float(steps[-1]), max(float(steps[0]), 1.0)) if len(steps) else (0.0, 1.0)


def reached_schedule(run: Path) -> bool:
    """Whether a run's last evaluation is within one evaluation spacing of its schedule's steps."""
    last, spacing = _ends(run)
    return last >= schedule_of(run) - spacing


def stopped_label(label: str, steps: float, schedule: str) -> str:
    """``DISC (stopped at 1,931,264 of 10M)``, ``DISC (clip_actions=False) (stopped at ...)``."""
    return f"{label} ({_STOPPED}{steps:,.0f} of {schedule})"


def is_stopped_short(label: str) -> bool:
    """Whether a group's label is one of ``split_stopped_short``'s rows of runs stopped short."""
    return f" ({_STOPPED}" in label


def base_label(label: str) -> str:
    """A label without ``stopped_label``'s note: the group the runs stopped short of."""
    return label.split(f" ({_STOPPED}")[0]


def split_stopped_short(groups: Mapping[Key, list[Path]]) -> dict[Key, list[Path]]:
    """Each group's runs that reached their schedule under its key; the others in rows of their own,
    one per point they stopped at (runs within one spacing of the row's first together)."""
    split: dict[Key, list[Path]] = {}
    for (env, label), members in groups.items():
        done = [r for r in members if reached_schedule(r)]
        if done:
            split[(env, label)] = done
        short = sorted((_ends(r), r) for r in members if r not in done)
        start = spacing = -1.0
        for (last, gap), run in short:
            if start < 0 or last - start > max(spacing, gap):
                start, spacing = last, gap
            key = (env, stopped_label(label, start, schedule_label(run)))
            split.setdefault(key, []).append(run)
    return dict(sorted(split.items()))


def pooled_groups(groups: Mapping[Key, list[Path]]) -> dict[Key, list[Path]]:
    """The groups ``split_stopped_short`` made of runs that reached their schedule: the ones the aggregate pools."""
    return {key: runs for key, runs in groups.items() if not is_stopped_short(key[1])}


def contributions_markdown(groups: Mapping[Key, list[Path]]) -> str:
    """Per task: how many runs its main rows pool and at what steps, the runs stopped short (not pooled),
    and the rows of other settings or schedules (``groups``: ``split_stopped_short``'s)."""
    lines = ["| task | pooled in the main rows (paper's settings and budget) | stopped short, not pooled | "
             "other settings or schedules (rows of their own) |", "|---|---|---|---|"]
    for env in sorted({env for env, _ in groups}):
        main, short, other = [], [], []
        for (task, label), runs in groups.items():
            if task != env:
                continue
            ends = sorted({_ends(r)[0] for r in runs})
            said = f"{base_label(label)}: {len(runs)} ({' and '.join(f'{e:,.0f}' for e in ends)} steps)"
            if base_label(label) not in MAIN_LABELS:
                other.append(len(runs))
            else:
                (short if is_stopped_short(label) else main).append(said)
        other_text = f"{sum(other)} runs in {len(other)} rows" if other else "—"
        lines.append(f"| {env} | {', '.join(main) or '—'} | {', '.join(short) or '—'} | {other_text} |")
    return "\n".join(lines)
