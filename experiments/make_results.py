"""Turn run folders into docs/results/: curves (PNG), the max-average-return table, copies of the CSVs.

Usage: python experiments/make_results.py RUNS_DIR [RUNS_DIR ...] [--out docs/results]

Runs of one environment and algorithm across the folders are seeds of one curve.
"""

from __future__ import annotations

import argparse
import re
import shutil
from pathlib import Path

from discrl.analysis.plotting import plot_diagnostics, plot_runs
from discrl.analysis.report import summarize_runs
from discrl.analysis.runs import group_runs

RUN_FILES = ("config.json", "metrics.csv", "eval.csv")  # a run's small files: enough to re-plot it


def draw(runs: list[Path], out: Path) -> str:
    """Each task's curves and diagnostics as ``out/TASK.png`` and ``out/TASK_diagnostics.png``, and
    ``out/table.md``; returns the table."""
    out.mkdir(parents=True, exist_ok=True)
    envs = sorted({env for env, _ in group_runs(runs)})
    for env in envs:
        members = [r for r in runs if group_runs([r]).popitem()[0][0] == env]
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", env).strip("_")  # an env label may carry its env_kwargs as JSON
        plot_runs(members, out / f"{name}.png")
        plot_diagnostics(members, out / f"{name}_diagnostics.png")
    table = summarize_runs(runs)
    (out / "table.md").write_text(table + "\n")
    return table


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("runs_dirs", type=Path, nargs="+")
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    args = parser.parse_args()
    runs = sorted(p for d in args.runs_dirs for p in d.iterdir() if (p / "eval.csv").is_file())
    for run in runs:  # the small files of each run, for re-plotting without re-training
        dest = args.out / "runs" / run.name
        if dest.resolve() != run.resolve():
            dest.mkdir(parents=True, exist_ok=True)
            for name in RUN_FILES:
                shutil.copy(run / name, dest / name)
    print(draw(runs, args.out))


if __name__ == "__main__":
    main()
