"""``discrl report``: the paper's Table 1 and aggregate statistics from any folder of runs, with the
statistics said.

Per group of runs (one task, algorithm and settings; the seeds):
- the steps: where the seeds' common grid ends (the shortest seed's last evaluation), and the longest
  seed's where a seed ran further (its final return counts; its evaluations past the grid do not);
- max average return: every seed's evaluation returns on one grid of steps, averaged over seeds,
  the maximum over the grid (SPEC section 5), with the *sample* standard deviation across seeds
  at that point (none for one seed);
- the maximum of the 10-point trailing moving average over *full* windows only, flagged when it
  lies within the first 10 evaluations (an untrained policy scoring well, as Ant's standing still);
- the final return: each seed's mean of its last 10 evaluations, averaged, with the sample std;
- the first step at which the seeds' mean 10-point average reached the paper's PPO figure;
- beside the table, for each task with DISC and PPO: the first step at which DISC's reached PPO's
  max average return (the steps at which DISC first passed PPO's best).
Across tasks, per algorithm: the interquartile mean of each run's final return normalised by the
paper's PPO figure for its task, with a 95% stratified bootstrap interval, and the probability
that a DISC run improves on a PPO run with its interval (``discrl.analysis.aggregate``), and per task the steps
at which its runs stopped, since a run still going enters with the final return it has so far. Where the
runs of a task and learning-rate schedule stopped at different steps, the same statistics again with
each of them cut at the fewest steps any of them reached (``discrl.analysis.equal_steps``), so that a run
further along gains nothing from it.

``at_steps`` (``discrl table/report --at-steps``) cuts every run first: at one number of steps, or
``"common"``, at the fewest of its task and schedule. The figures always show the whole runs.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

import discrl.analysis.equal_steps as equal_steps
from discrl.analysis.aggregate import iqm_with_ci, performance_profile, probability_of_improvement_with_ci, sample_std
from discrl.analysis.equal_steps import AtSteps, Evaluations, Key, ReportError, common_steps
from discrl.analysis.plotting import plot_diagnostics, plot_profile, plot_runs
from discrl.analysis.pooling import MAIN_LABELS, base_label, contributions_markdown, pooled_groups, split_stopped_short
from discrl.analysis.results_page import at_step_cell, figure_name, interval_cell, pm, results_page
from discrl.analysis.runs import (
    PAPER_TABLE1,
    PAPER_TABLE2,
    TABLE2_COLUMNS,
    group_by_settings,
    paper_column,
    paper_figure,
    paper_ppo,
    schedule_of,
    wall_time,
)
from discrl.analysis.statistics import (
    align_on_grid,
    early_maximum,
    full_window_average,
    max_average_return_interval,
)
from discrl.analysis.table2 import winners_markdown
from discrl.training.envs import PAPER_TASKS

__all__ = ["GroupSummary", "summarize_group", "summarize_runs", "table1_markdown", "write_report",
           "disc_against_ppo", "common_steps", "ReportError"]

WINDOW = 10
Scores = dict[str, dict[str, np.ndarray]]  # per algorithm, per task: each run's normalised final return


class GroupSummary(dict):
    """One row of the report's Table 1 (a dict, so that it writes to CSV as it is); ``curve`` keeps the
    group's grid of steps and its seeds' mean 10-point average, outside the CSV's columns."""

    curve: tuple[np.ndarray, np.ndarray]


def summarize_group(env_id: str, label: str, runs: list[Path], at_steps: float | None = None) -> GroupSummary:
    """The Table 1 row of one group of seeds (see the module docstring for each entry), from their
    evaluations at or before ``at_steps`` when it is given."""
    data = equal_steps.evaluations(runs, at_steps)
    grid, matrix = align_on_grid(data)
    mean = matrix.mean(axis=0)
    best = int(np.argmax(mean))
    mean_smooth = _mean_smoothed(matrix)
    finals = [float(np.mean(r[-WINDOW:])) for _, r in data]
    reference = paper_ppo(env_id.split(" ")[0])
    steps = int(min(s[-1] for s, _ in data))
    longest = int(max(s[-1] for s, _ in data))
    budget = PAPER_TASKS.get(env_id.split(" ")[0])
    at_budget = budget is not None and steps >= budget - max(int(data[0][0][0]), 1)  # within one iteration
    figures = {paper_figure(r) for r in runs}
    paper = figures.pop() if at_budget and len(figures) == 1 else None  # every seed the paper's, or no cell
    interval = max_average_return_interval(matrix)
    row = GroupSummary(
        env=env_id, algorithm=label, seeds=len(runs), steps=steps, longest_seed_steps=longest,
        max_average_return=float(mean[best]), std=sample_std(matrix[:, best]),
        low=interval[0] if interval else math.nan, high=interval[1] if interval else math.nan,
        at_step=float(grid[best]), evaluation=best + 1,
        max_at_start=early_maximum(best, float(grid[best]), schedule_of(runs[0])),
        max_ma10=float(mean_smooth.max()) if len(mean_smooth) else math.nan,
        ma10_at_first_evaluations=bool(len(mean_smooth)) and int(np.argmax(mean_smooth)) == 0,
        final=float(np.mean(finals)), final_std=sample_std(finals),
        reached_paper_ppo_at=_first_at_or_above(grid, mean_smooth, reference),
        paper=paper or "",  # only where the runs used the paper's settings and reached its budget
    )
    row.curve = (grid, mean_smooth)
    return row


def _mean_smoothed(matrix: np.ndarray) -> np.ndarray:
    """The seeds' mean of their 10-point trailing averages over full windows (empty if a seed has too few points)."""
    smooth = [full_window_average(row, WINDOW) for row in matrix]
    return np.mean(smooth, axis=0) if all(len(s) for s in smooth) else np.empty(0)


def _first_at_or_above(grid: np.ndarray, mean_smooth: np.ndarray, level: float | None) -> float:
    """The step at which the smoothed curve first reached ``level`` (the end of that window); NaN if never."""
    reached = np.flatnonzero(mean_smooth >= level) if level is not None and len(mean_smooth) else []
    return float(grid[reached[0] + WINDOW - 1]) if len(reached) else math.nan


def disc_against_ppo(rows: list[GroupSummary]) -> list[dict]:
    """Per task, each DISC group beside the PPO group with the same settings note (``DISC (x)`` with
    ``PPO (x)``): PPO's max average return, and the first step at which DISC's seeds' mean 10-point
    average (full windows) reached it; a smoothed curve against PPO's best single grid point, so a
    lucky evaluation of PPO's counts against DISC, never for it."""
    by_group = {(r["env"], r["algorithm"]): r for r in rows}
    found = []
    for (env, label), disc in sorted(by_group.items()):
        if not (label == "DISC" or label.startswith("DISC (")):
            continue
        ppo = by_group.get((env, "PPO" + label[len("DISC"):]))
        if ppo is None:
            continue
        grid, smooth = disc.curve
        passed = _first_at_or_above(grid, smooth, ppo["max_average_return"])
        found.append({"env": env, "disc": label, "ppo": ppo["algorithm"], "ppo_best": ppo["max_average_return"],
                      "ppo_steps": ppo["steps"], "passed_at": passed, "steps": disc["steps"],
                      "too_few": not len(smooth)})
    return found


def _passed_cell(pair: dict, cut: bool = False) -> str:
    """When DISC first reached PPO's best; why not, if it has not (so far, by the cut, or with too few
    evaluations)."""
    if not math.isnan(pair["passed_at"]):
        return f"{pair['passed_at']:,.0f} | {pair['passed_at'] / pair['steps']:.0%}"
    if pair["too_few"]:
        return "too few evaluations | —"
    if cut:
        return f"not by {pair['steps']:,} | —"  # what came after the cut is not looked at
    return ("not yet" if pair["steps"] < pair["ppo_steps"] else "never") + " | —"  # DISC behind PPO's steps: going on


def disc_against_ppo_markdown(pairs: list[dict], cut: bool = False) -> str:
    lines = ["DISC against PPO: the first step at which DISC's seeds' mean 10-point average (full windows) "
             "reached PPO's max average return on the same task.", "",
             "| task | DISC | PPO | PPO's max average return | PPO's steps | DISC's steps | DISC first reached it at "
             "| of DISC's steps |", "|---|---|---|---|---|---|---|---|"]
    for p in pairs:
        lines.append(f"| {p['env']} | {p['disc']} | {p['ppo']} | {p['ppo_best']:.1f} | {p['ppo_steps']:,} | "
                     f"{p['steps']:,} | {_passed_cell(p, cut)} |")
    return "\n".join(lines)


def table1_markdown(rows: list[GroupSummary]) -> str:
    lines = ["| task | algorithm | seeds | steps | max average return | 95% interval (seeds resampled) | at step | "
             "max 10-point average (full windows) | final (last 10) | first reached the paper's PPO figure | "
             "paper (Table 1) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        flag = " (at the first evaluations)" if r["ma10_at_first_evaluations"] else ""
        reached = "—" if math.isnan(r["reached_paper_ppo_at"]) else f"{r['reached_paper_ppo_at']:,.0f}"
        ma = "—" if math.isnan(r["max_ma10"]) else f"{r['max_ma10']:.1f}{flag}"
        longer = f" (longest seed {r['longest_seed_steps']:,})" if r["longest_seed_steps"] > r["steps"] else ""
        lines.append(f"| {r['env']} | {r['algorithm']} | {r['seeds']} | {r['steps']:,}{longer} | "
                     f"{pm(r['max_average_return'], r['std'])} | {interval_cell(r)} | {at_step_cell(r)} | {ma} | "
                     f"{pm(r['final'], r['final_std'])} | {reached} | {r['paper'] or '—'} |")
    return "\n".join(lines)


def aggregate_markdown(groups: dict[Key, list[Path]], cut: Mapping[Key, float] | None = None, note: str = "",
                       ) -> tuple[str, Scores]:
    """IQM of normalised final returns per algorithm over the tasks with a positive reference, and
    P(DISC > PPO) on the raw final returns (a probability needs no common scale) over the tasks both ran;
    then, where the runs of a task and learning-rate schedule stopped at different steps, the same with
    them cut at the fewest. ``cut``: per group, the steps its runs were cut at first (``--at-steps``,
    said by ``note``). Only the groups of runs that reached their schedule (``pooling.pooled_groups``) enter the
    scores; ``groups`` are ``pooling.split_stopped_short``'s. The scores are the first's."""
    every = {key: equal_steps.evaluations(runs, cut[key] if cut else None) for key, runs in groups.items()}
    pooled = pooled_groups(groups)
    evals = {key: every[key] for key in pooled}
    lines, scores = _scores_markdown(evals)
    sets = equal_steps.comparisons(groups)
    schedules = {key: (*sets[key], schedule_of(runs[0])) for key, runs in groups.items()}
    lines = ([note, ""] if note else []) + lines + [
        "", "The runs each task contributes: the main rows pool the runs of the paper's settings that reached its "
        "budget; a run stopped short is a row of its own, with its steps, outside the aggregate.", "",
        contributions_markdown(groups), "", *_steps_markdown(equal_steps.ends(evals, schedules), cut is not None)]
    common, short = equal_steps.common(evals, {key: sets[key] for key in pooled})
    if short:
        at_common: dict[Key, Evaluations] = {}
        missing = []
        for (env, label), data in evals.items():
            c = sets[(env, label)]
            kept = [(s, r) for s, r in equal_steps.cut(data, common[c]) if len(s)] if c in short else data
            if len(kept) < len(data):
                missing.append(f"{label} on {env}")
            if kept:
                at_common[(env, label)] = kept
        left_out = f"; left out, with no evaluation by then (a sparser grid): {', '.join(sorted(missing))}"
        lines += ["", "At common steps: every run cut at the fewest steps that any run of its task and learning-rate "
                  f"schedule reached ({equal_steps.named(short, common)} steps), so that a run further along gains "
                  "nothing from its extra steps" + (left_out if missing else "") + ".", "",
                  *_scores_markdown(at_common)[0]]
    return "\n".join(lines), scores


def _scores_markdown(evals: Mapping[Key, Evaluations]) -> tuple[list[str], Scores]:
    """The IQM table and the P(DISC > PPO) line of each group's runs' evaluations; the scores."""
    scores: dict[str, dict[str, np.ndarray]] = {}
    raw: dict[str, dict[str, np.ndarray]] = {}
    left_out: set[str] = set()
    for (env, label), data in evals.items():
        finals = np.array([np.mean(returns[-WINDOW:]) for _, returns in data])
        raw.setdefault(label, {})[env] = finals
        reference = paper_ppo(env)
        if reference is not None and reference > 0:
            scores.setdefault(label, {})[env] = finals / reference
        elif reference is not None:
            left_out.add(env)  # dividing by a negative figure would reverse the order of the scores
    lines = ["Scores: each run's final return (mean of its last 10 evaluations) divided by the paper's PPO "
             "figure for its task (Table 1)" + (f"; left out of the IQM, for a PPO figure at or below 0: "
                                                f"{', '.join(sorted(left_out))}" if left_out else "")
             + ". IQM: the mean of the middle 50% of all runs pooled over tasks; interval: 95% stratified "
             "bootstrap (2,000 resamples, runs resampled within each task).", "",
             "| algorithm | tasks | runs | IQM of normalised final return | 95% interval |", "|---|---|---|---|---|"]
    if not scores:  # no run of a task with a positive paper PPO figure: nothing to normalise by
        lines[-2:] = ["No IQM: none of the runs that reached their schedule is of a task of the paper's Table 1 with a "
                      "positive PPO figure, the scale the scores are normalised by (so no performance profile either)."]
    for label, by_task in sorted(scores.items()):
        value, low, high = iqm_with_ci(by_task)
        runs = sum(len(v) for v in by_task.values())
        lines.append(f"| {label} | {len(by_task)} | {runs} | {value:.3f} | [{low:.3f}, {high:.3f}] |")
    if "DISC" in raw and "PPO" in raw and set(raw["DISC"]) & set(raw["PPO"]):
        value, low, high = probability_of_improvement_with_ci(raw["DISC"], raw["PPO"])
        tasks = sorted(set(raw["DISC"]) & set(raw["PPO"]))
        lines += ["", f"P(DISC > PPO) over {', '.join(tasks)}: {value:.3f}, 95% interval [{low:.3f}, {high:.3f}]"]
    return lines, scores


def _steps_markdown(steps: dict[tuple[str, str, int], list[tuple[float, float]]], cut: bool = False) -> list[str]:
    """Where the runs of each task and learning-rate schedule stopped: a final return is a run's last
    evaluations, whatever its steps, so runs still going (or cut short) enter the scores at the steps they
    reached. ``steps``: per (task, schedule label, schedule), each run's (last, first) evaluation step; a run within
    its grid's spacing of its schedule reached it, as in Table 1. ``cut``: the runs were cut first
    (``--at-steps``), so short of their schedule by choice."""
    lines = ["The pooled runs' steps per task and schedule (their final returns are taken there):", "",
             "| task | schedule | runs | steps of the runs | the paper's budget |", "|---|---|---|---|---|"]
    for (env, label, schedule), pairs in sorted(steps.items(), key=lambda item: (item[0][0], item[0][2])):
        values = [last for last, _ in pairs]
        low, high = min(values), max(values)
        span = f"{low:,.0f}" if low == high else f"{low:,.0f} to {high:,.0f}"
        short = any(last < schedule - max(first, 1) for last, first in pairs)
        note = " (the runs cut before it)" if cut else " (not every run reached it)"
        budget = PAPER_TASKS.get(env)
        mark = f"{budget:,}" if budget else "—"
        lines.append(f"| {env} | {label}{note if short else ''} | {len(values)} | {span} | {mark} |")
    return lines


TABLE1_COLUMNS = ("DISC", "PPO", "PPO-AMBER (eps_b=0.1)", "PPO-AMBER (eps_b=0.2)")


def _cell(ours: GroupSummary | None, paper: str | float | None) -> str:
    mine = pm(ours["max_average_return"], ours["std"]) + f" ({ours['seeds']})" if ours else "no run"
    return f"{mine} / {paper}" if paper is not None else mine


def paper_layout(rows: list[GroupSummary], columns: tuple[str, ...], paper: dict[str, dict]) -> str:
    """A table in the paper's layout: a row per task, a column per algorithm, "ours (seeds) / the paper's".

    Only groups run with the paper's settings (no settings note) and to its budget fill a cell.
    """
    at_budget = {(r["env"], paper_column(r["algorithm"])): r for r in rows if r["paper"]}
    tasks = sorted({r["env"] for r in rows} & set(paper)) or sorted(paper)
    lines = ["| task | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for task in tasks:
        cells = [_cell(at_budget.get((task, c)), paper.get(task, {}).get(c)) for c in columns]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summarize_runs(runs: list[Path], at_steps: AtSteps = None) -> str:
    """``discrl table``: Table 1 of the report for these runs, with each group's mean wall time."""
    groups = group_by_settings(runs)
    cut, note = equal_steps.resolve(groups, at_steps)
    return _table1_with_wall_times(groups, _rows(groups, cut), cut, note)


def _rows(groups: dict[Key, list[Path]], cut: Mapping[Key, float] | None) -> list[GroupSummary]:
    return [summarize_group(env, label, members, cut[(env, label)] if cut else None)
            for (env, label), members in sorted(groups.items())]


def _table1_with_wall_times(groups: dict[Key, list[Path]], rows: list[GroupSummary],
                            cut: Mapping[Key, float] | None, note: str = "") -> str:
    walls = [np.mean([wall_time(r, cut[key] if cut else None) for r in members])
             for key, members in sorted(groups.items())]
    table = table1_markdown(rows).split("\n")
    table[0] += " wall time |"
    table[1] += "---|"
    text = "\n".join(table[:2] + [line + f" {w / 60:.1f} min |" for line, w in zip(table[2:], walls)])
    if note:
        text = note + "\n\n" + text
    pairs = disc_against_ppo(rows)
    return text + ("\n\n" + disc_against_ppo_markdown(pairs, cut is not None) if pairs else "")


def write_report(runs: list[Path], out: Path, at_steps: AtSteps = None, page: Path | None = None,
                 notes: Path | None = None, figures: bool = True) -> list[Path]:
    """Write Table 1 (Markdown, CSV), the aggregate statistics, the curves of every task with their
    diagnostics, and the performance profile into ``out``; with ``page``, the results on one page there
    (``results_page``, with ``notes``' prose); the files written. ``at_steps``: the runs cut first (the
    tables and statistics; the figures show the whole runs). ``figures=False`` draws none (the tables alone)."""
    groups = split_stopped_short(group_by_settings(runs))
    cut, note = equal_steps.resolve(groups, at_steps)
    rows = _rows(groups, cut)
    out.mkdir(parents=True, exist_ok=True)
    (out / "table1.md").write_text(_table1_with_wall_times(groups, rows, cut, note) + "\n")
    with (out / "table1.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    layout = ("Max average return ± sample std (seeds) of ours / the paper's, for runs with the paper's settings "
              "that reached its budget (evaluation every k-th iteration allowed: a sparser grid of the same "
              "curve).\n\n")
    (out / "table1_paper_layout.md").write_text(layout + paper_layout(rows, TABLE1_COLUMNS, PAPER_TABLE1) + "\n")
    table2 = layout + paper_layout(rows, TABLE2_COLUMNS, PAPER_TABLE2) + "\n\n" + winners_markdown(rows) + (
        "\n\nDDPG, TRPO, TD3 and SAC run through Stable-Baselines3 and sb3-contrib (`--algo sb3-*`); ACKTR, "
        "Trust-PCL and SQL in discrl's own PyTorch (`--algo acktr`, `trust-pcl`, `sql`).\n")
    (out / "table2_paper_layout.md").write_text(table2)
    text, scores = aggregate_markdown(groups, cut, note)
    (out / "aggregate.md").write_text(text + "\n")
    written = [out / "table1.md", out / "table1.csv", out / "table1_paper_layout.md", out / "table2_paper_layout.md",
               out / "aggregate.md"]
    if figures:
        written += _draw(groups, out, scores)
    if page is not None:
        page.parent.mkdir(parents=True, exist_ok=True)
        page.write_text(results_page(rows, groups, out, page, {"table2": table2, "aggregate": text}, notes))
        written.append(page)
    return written


def _main_runs(groups: Mapping[Key, list[Path]], env: str | None = None) -> list[Path]:
    """The runs of the main rows (the paper's settings at its budget) of ``env`` (every task without one);
    of every row of the task where it has no main row."""
    of_env = {key: rs for key, rs in groups.items() if env is None or key[0] == env}
    main = [r for (_, label), rs in of_env.items() if label in MAIN_LABELS for r in rs]
    return main or [r for rs in of_env.values() for r in rs]


def _draw(groups: Mapping[Key, list[Path]], out: Path, scores: Scores) -> list[Path]:
    """Fig. 5 (every task's main rows), each task's curves (its main rows, with the seeds' band) and
    diagnostics, Fig. 6's DISC variants where a task has them, and the performance profile."""
    written = [plot_runs(_main_runs(groups), out / "curves.png")]
    for env in sorted({env for env, _ in groups}):
        name = figure_name(env)
        written.append(plot_runs(_main_runs(groups, env), out / f"{name}.png"))
        written.append(plot_diagnostics(_main_runs(groups, env), out / f"{name}_diagnostics.png"))
        variants = {label for (e, label) in groups if e == env and label.startswith("DISC")
                    and base_label(label) != "DISC"}
        if variants:  # Fig. 6's panels: DISC beside its variants (DISC's runs stopped short only without others)
            plain = [rs for (e, label), rs in sorted(groups.items()) if e == env and base_label(label) == "DISC"]
            disc = [r for rs in ([groups[(env, "DISC")]] if (env, "DISC") in groups else plain) for r in rs]
            disc += [r for (e, label), rs in groups.items() if e == env and label in variants for r in rs]
            written.append(plot_runs(disc, out / f"{name}_ablations.png", title=f"{env}: DISC and its variants"))
    if scores:
        written.append(plot_profile(_profiles(scores), out / "profile.png"))
    return written


def _profiles(scores: dict[str, dict[str, np.ndarray]]) -> dict[str, tuple[np.ndarray, np.ndarray, int, int]]:
    top = max(float(np.concatenate(list(s.values())).max()) for s in scores.values())
    taus = np.linspace(0.0, top * 1.05, 200)
    return {label: (taus, performance_profile(by_task, taus), sum(len(v) for v in by_task.values()), len(by_task))
            for label, by_task in scores.items()}
