"""The results on one page (``discrl report RUNS --page FILE``): per task the paper's claim, the verdict from
our seeds with its numbers, the task's rows, flags, figure and committed notes; Table 1 in the paper's
layout, ours beside the paper's; Table 2; the aggregate across tasks; what each run cost and where.

The page is generated from the run folders and the notes folder only (``NOTES/intro.md``,
``NOTES/<task>.md``, ``NOTES/closing.md``, ``NOTES/machines.toml``), so new CSVs need only the command again.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

from discrl.analysis.costs import costs_markdown, read_machines
from discrl.analysis.pooling import MAIN_LABELS, is_stopped_short
from discrl.analysis.runs import PAPER_TABLE1
from discrl.analysis.statistics import EARLY_SHARE, FIRST_EVALUATIONS
from discrl.analysis.verdicts import RULE, paper_claim, verdict

__all__ = ["figure_name", "pm", "interval_cell", "at_step_cell", "paper_side_by_side", "results_page"]

Row = Mapping  # a report row (``report.GroupSummary``)
_STATISTICS = (f"Max average return: every seed's evaluations on one grid of steps, averaged over seeds, the maximum "
               f"over the grid (Table 1's statistic); ± the sample std across seeds there (ddof 1; none for one seed); "
               f"its 95% interval: SciPy's percentile bootstrap, 2,000 resamples of the seeds with replacement, the "
               f"maximum taken again each time (\"one seed, no interval\" for one seed; with two seeds there are three "
               f"distinct resamples). A maximum within a row's first {FIRST_EVALUATIONS} evaluations or first "
               f"{EARLY_SHARE:.0%} of its schedule is flagged \"at the start\": the barely trained policy's. "
               f"Max 10-point average: of the seeds' mean over full windows; final: each seed's mean of its last 10 "
               f"evaluations, averaged.")


def figure_name(env: str) -> str:
    """A task label as a file name (a label may carry env_kwargs as JSON)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", env).strip("_")


def pm(value: float, std: float) -> str:
    """``value ± std``, or the value alone where the std is undefined (one seed)."""
    return f"{value:.1f}" if math.isnan(std) else f"{value:.1f} ± {std:.1f}"


def interval_cell(row: Row) -> str:
    """The max average return's bootstrap interval, or why there is none."""
    return "one seed, no interval" if math.isnan(row["low"]) else f"[{row['low']:.1f}, {row['high']:.1f}]"


def at_step_cell(row: Row) -> str:
    """The step of the max average return, flagged where it is at the start (``statistics.early_maximum``)."""
    flag = f" (evaluation {row['evaluation']}: at the start)" if row["max_at_start"] else ""
    return f"{row['at_step']:,.0f}{flag}"


def paper_side_by_side(rows: Sequence[Row], tasks: Sequence[str]) -> str:
    """Table 1 in the paper's layout, a column of ours (seeds) beside each of the paper's; only rows of the
    paper's settings at its budget fill a cell of ours."""
    at_budget = {(r["env"], r["algorithm"]): r for r in rows if r["paper"]}
    head = " | ".join(f"{c}, ours | {c}, paper" for c in MAIN_LABELS)
    lines = [f"| task | {head} |", "|---|" + "---|" * (2 * len(MAIN_LABELS))]
    for task in tasks:
        cells = []
        for column in MAIN_LABELS:
            ours = at_budget.get((task, column))
            cells += [f"{pm(ours['max_average_return'], ours['std'])} ({ours['seeds']})" if ours else "no run",
                      PAPER_TABLE1[task][column]]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _task_table(rows: Sequence[Row]) -> str:
    lines = ["| row | seeds | steps | max average return ± sample std | 95% interval (seeds resampled) | at step | "
             "max 10-point average | final (last 10) ± sample std |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ma = "—" if math.isnan(r["max_ma10"]) else f"{r['max_ma10']:.1f}"
        longer = f" (longest seed {r['longest_seed_steps']:,})" if r["longest_seed_steps"] > r["steps"] else ""
        lines.append(f"| {r['algorithm']} | {r['seeds']} | {r['steps']:,}{longer} | "
                     f"{pm(r['max_average_return'], r['std'])} | {interval_cell(r)} | {at_step_cell(r)} | {ma} | "
                     f"{pm(r['final'], r['final_std'])} |")
    return "\n".join(lines)


def _flags(rows: Sequence[Row]) -> list[str]:
    """A line per row whose max average return is at its first evaluations."""
    return [f"- **{r['algorithm']}: its max average return, {r['max_average_return']:.1f}, is at evaluation "
            f"{r['evaluation']} ({r['at_step']:,.0f} steps)**, within the first {FIRST_EVALUATIONS} evaluations or "
            f"{EARLY_SHARE:.0%} of its schedule: the barely trained policy's, not what training reached "
            f"(its final return: {r['final']:.1f})." for r in rows if r["max_at_start"]]


def _note(notes: Path | None, name: str) -> list[str]:
    path = notes / f"{name}.md" if notes else None
    return ["", path.read_text().strip()] if path and path.is_file() else []


def _task_section(task: str, rows: Sequence[Row], figure: str | None, notes: Path | None) -> tuple[list[str], str]:
    """A task's section and its verdict."""
    main = {r["algorithm"]: r for r in rows if r["algorithm"] in MAIN_LABELS and r["paper"]}
    lines = ["", f"## {task}", ""]
    found = verdict(task, main) if task in PAPER_TABLE1 else None
    if found:
        lines += [f"**The paper's claim**: {paper_claim(task)}", "",
                  f"**Verdict: {found.verdict}.** {found.because}", ""]
    ordered = sorted(rows, key=lambda r: (r["algorithm"] not in MAIN_LABELS, is_stopped_short(r["algorithm"]),
                                          r["algorithm"]))
    lines += [_task_table(ordered), *(["", *_flags(ordered)] if _flags(ordered) else [])]
    if figure:
        lines += ["", f"![{task}]({figure})"]
    return lines + _note(notes, figure_name(task)), found.verdict if found else ""


def results_page(rows: Sequence[Row], groups: Mapping[tuple[str, str], list[Path]], report: Path, page: Path,
                 texts: Mapping[str, str], notes: Path | None) -> str:
    """The page's Markdown: ``rows`` (the report's Table 1 rows, of ``groups``), the figures in ``report``
    linked relative to ``page``, ``texts``: the report's ``table2`` and ``aggregate`` Markdown."""
    tasks = sorted({r["env"] for r in rows})
    link = {t: os.path.relpath(report / f"{figure_name(t)}.png", page.parent) for t in tasks}  # write_report draws
    sections, verdicts = [], []
    for task in tasks:
        lines, said = _task_section(task, [r for r in rows if r["env"] == task], link.get(task), notes)
        sections += lines
        if said:
            main = {r["algorithm"]: r for r in rows if r["env"] == task and r["paper"]}
            ours = ", ".join(f"{a} {pm(main[a]['max_average_return'], main[a]['std'])} ({main[a]['seeds']})"
                             for a in ("DISC", "PPO") if a in main)
            verdicts.append(f"| [{task}](#{task.lower().replace('.', '')}) | {paper_claim(task).split(':')[0]} | "
                            f"DISC {PAPER_TABLE1[task]['DISC']}, PPO {PAPER_TABLE1[task]['PPO']} | {ours or '—'} | "
                            f"**{said}** |")
    paper_tasks = [t for t in tasks if t in PAPER_TABLE1]
    out = ["# Results", "", "<!-- written by discrl report --page from the run folders and their notes; "
           "edit the notes, not this page -->", *_note(notes, "intro"),
           "", "## Verdicts", "", "Max average return ± sample std (seeds); the rule: "
           "[its section](#how-a-verdict-follows).", "", "| task | the paper's claim | the paper | ours | verdict |",
           "|---|---|---|---|---|", *verdicts,
           "", "### How a verdict follows", "", RULE, "", _STATISTICS,
           "", "## Table 1 in the paper's layout", "",
           "Max average return ± sample std (seeds) of ours beside the paper's, for the rows of the paper's settings "
           "that reached its budget.", "", paper_side_by_side(rows, paper_tasks), *sections,
           "", "## Table 2", "", texts["table2"].strip(), "", "## Across tasks", "", texts["aggregate"].strip(),
           "", "## What each run cost, and where", "",
           "Each run the rows above pool or show (a seed run twice: its longest run); the clock is its metrics.csv's "
           "last row.", "", costs_markdown(dict(groups), read_machines(notes / "machines.toml" if notes else None)),
           *_note(notes, "closing")]
    return "\n".join(out) + "\n"
