"""``plot``, ``table``, ``report`` and ``status``: the commands that read run folders and print or draw."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from discrl.cli.common import AT_STEPS_HELP, UsageError, at_steps, output_folder, positive
from discrl.training.run_folder import RunPaths, runs_below


def run_folders(paths: list[str]) -> list[Path]:
    """The run folders named, or below a folder named; those without an evaluation yet left out with a warning."""
    from discrl.analysis.runs import read_eval

    runs: list[Path] = []
    for r in map(Path, paths):  # a run folder, or one that holds run folders (a sweep's --out, docs/results)
        if not r.exists():
            raise UsageError(f"{r}: no such file or folder")
        is_run = RunPaths(r).eval.is_file() or RunPaths(r).config.is_file()
        below = [] if is_run or not r.is_dir() else runs_below(r, lambda p: p.config)
        if not is_run and not below:
            raise UsageError(f"{r} is not a run folder (no eval.csv, no config.json) and holds none")
        runs += [r] if is_run else below
    runs = list(dict.fromkeys(runs))
    ready = [r for r in runs if RunPaths(r).eval.is_file() and len(read_eval(r)[0])]
    for r in sorted(set(runs) - set(ready)):
        print(f"discrl: warning: {r} has no evaluation yet; left out", file=sys.stderr)
    if not ready:
        raise UsageError("none of the runs has an evaluation yet")
    return ready


def cmd_plot(args: argparse.Namespace) -> int:
    from matplotlib.backend_bases import FigureCanvasBase

    from discrl.analysis.plotting import plot_runs
    from discrl.analysis.report import ReportError

    kinds = FigureCanvasBase.get_supported_filetypes()
    if Path(args.output).suffix.lower().lstrip(".") not in kinds:
        raise UsageError(f"-o {args.output}: a figure file ends in one of .{', .'.join(sorted(kinds))}")
    try:
        with output_folder(Path(args.output).parent, "-o's folder"):
            out = plot_runs(run_folders(args.runs), Path(args.output), window=args.window, title=args.title,
                            against=tuple(dict.fromkeys(args.against)), each_seed=args.each_seed)
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    print(f"figure: {out}")
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    from discrl.analysis.report import ReportError, summarize_runs

    try:
        print(summarize_runs(run_folders(args.runs), at_steps=args.at_steps))
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from discrl.analysis.report import ReportError, write_report
    from discrl.analysis.runs import find_runs

    runs = find_runs([Path(p) for p in args.runs])
    if not runs:
        raise UsageError(f"no run folders (with eval.csv and config.json) in {' '.join(args.runs)}")
    notes = Path(args.notes) if args.notes else _notes_beside(args.runs)
    try:
        with output_folder(Path(args.out), "--out"):
            written = write_report(runs, Path(args.out), at_steps=args.at_steps,
                                   page=Path(args.page) if args.page else None, notes=notes)
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    for path in written:
        print(f"wrote {path}")
    print((Path(args.out) / "table1.md").read_text(), end="")
    return 0


def _notes_beside(paths: list[str]) -> Path | None:
    """``RUNS/notes`` where one folder of runs is named and holds it: the prose of the results page."""
    notes = Path(paths[0]) / "notes"
    return notes if len(paths) == 1 and notes.is_dir() else None


def cmd_status(args: argparse.Namespace) -> int:
    from discrl.sweeps.status import find_run_folders, run_status, status_json, status_markdown

    runs = find_run_folders([Path(p) for p in args.runs])
    if not runs:
        raise UsageError(f"no run folders in {' '.join(args.runs)} (below a folder, status finds those that "
                         f"discrl train made: config.json, metrics.csv and checkpoints/; copies of a run's CSVs "
                         f"alone are read by table, plot and report)")
    print((status_json if args.json else status_markdown)([run_status(r) for r in runs]))
    return 0


def add_view_parsers(sub: argparse._SubParsersAction) -> None:
    """``plot``, ``table``, ``report`` and ``status``: commands that read run folders."""
    plot = sub.add_parser("plot", help="learning curves of runs (seeds of one algorithm are averaged)")
    plot.add_argument("runs", nargs="+")
    plot.add_argument("--output", "-o", default="curve.png", help="the figure file (default curve.png)")
    plot.add_argument("--window", type=positive, default=10,
                      help="moving-average window in evaluation points (default 10)")
    plot.add_argument("--title", default=None)
    plot.add_argument("--against", nargs="+", choices=("steps", "wall"), default=["steps"],
                      help="x-axes: training steps, wall-clock minutes, or both (a panel each)")
    plot.add_argument("--each-seed", action="store_true",
                      help="a curve for each seed of a group instead of the seeds' mean and spread")
    plot.set_defaults(func=cmd_plot)

    table = sub.add_parser("table", help="max average return (Tables 1-2) of runs, grouped by algorithm")
    table.add_argument("runs", nargs="+")
    table.add_argument("--at-steps", type=at_steps, default=None, metavar="N|common", help=AT_STEPS_HELP)
    table.set_defaults(func=cmd_table)

    report = sub.add_parser("report", help="Table 1 (sample std, full-window averages) and IQM / P(improvement) "
                                           "across tasks, as Markdown, CSV and a performance profile")
    report.add_argument("runs", nargs="+")
    report.add_argument("--out", default="report", help="folder for table1.md/.csv, aggregate.md, the figures and "
                                                        "profile.png (for runs of the paper's tasks)")
    report.add_argument("--at-steps", type=at_steps, default=None, metavar="N|common",
                        help=AT_STEPS_HELP + " (rows of runs stopped short of the budget do not count where a row of "
                        "their task reached it); the figures show the whole runs")
    report.add_argument("--page", default=None, metavar="FILE",
                        help="also the results on one page, as Markdown: per task the paper's claim, the verdict "
                             "with its numbers, the rows, flags, figure and notes; Tables 1 and 2; the aggregate; "
                             "each run's cost and machine (docs/results.md: --out docs/results/report --page "
                             "docs/results.md)")
    report.add_argument("--notes", default=None, metavar="DIR",
                        help="the page's prose: intro.md, TASK.md, closing.md and machines.toml (default: RUNS/notes "
                             "where one folder RUNS holds it)")
    report.set_defaults(func=cmd_report)

    status = sub.add_parser("status", help="where runs stand: running, done or stopped, steps, speed, time to go",
                            description="Each run folder in RUNS (or below them): running (a process on this machine "
                                        "holds its lock), done, stopped (a checkpoint to resume from), stopped (no "
                                        "checkpoint), failed, not started, or held on HOST (another machine's "
                                        "lock); its steps against its target, its speed over the last rows and, "
                                        "while it runs, the time to its target; its last and best evaluations.")
    status.add_argument("runs", nargs="+")
    status.add_argument("--json", action="store_true",
                        help="a JSON list, an object per run (run, algo, env_id, state, steps, target, "
                             "steps_per_second, eta_s, last_eval, best_eval, last_row_age_s), for scripts")
    status.set_defaults(func=cmd_status)


def cmd_settings(args: argparse.Namespace) -> int:
    from discrl.algorithms import settings_class

    print(settings_markdown(settings_class(args.algo)))
    return 0


def settings_markdown(cls: type) -> str:
    """A settings class's fields as a Markdown table: ``discrl settings`` and docs/settings.md."""
    from discrl.common.config import describe_settings

    rows = describe_settings(cls)
    lines = [f"Settings of {cls.label} (`--algo {cls.algo}`; `--set key=value`, or keyword arguments in Python)", "",
             "| setting | default | values | paper | meaning |", "|---|---|---|---|---|"]
    lines += [f"| `{r['setting']}` | `{r['default']}` | {r['values']} | {r['symbol']} | {r['meaning']} |"
              for r in rows]
    return "\n".join(lines)


def add_settings_parser(sub: argparse._SubParsersAction) -> None:
    from discrl.algorithms import ALGORITHMS

    settings = sub.add_parser("settings", help="every setting of an algorithm: its default, values, symbol and "
                                               "meaning (a Markdown table)")
    settings.add_argument("--algo", choices=tuple(ALGORITHMS), default="disc", help="(default disc)")
    settings.set_defaults(func=cmd_settings)
