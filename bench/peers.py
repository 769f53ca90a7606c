"""Training speed of DISC, PPO and the Table 2 peers under the paper's protocol, one run at a time.

    python -m bench.peers [--envs Hopper-v5 Humanoid-v5] [--algos ...] [--rows 3] [--out docs]
    python -m bench.peers --from-json docs/peers_speed_amd_epyc.json --out /tmp/grid   # recost, no measuring

Each algorithm trains through ``discrl train`` (one torch thread, evaluation in the background as in
every run) past its warm-up (the zoo's 10,000 random steps for SAC, TD3 and DDPG, one row for the
others), then ``--rows`` more rows of 2,048 steps (ACKTR's are 2,500); the rate is those rows' steps over
their wall time in metrics.csv. Run it with nothing else on the machine: figures taken beside other runs are not
the machine's. Writes OUT/peers_speed.md and .json, with the CPU-hours each budget of the paper costs and,
with Hopper-v5 and Humanoid-v5 measured, what Table 2's whole grid costs (``grid_cost``).
"""

from __future__ import annotations

import argparse
import csv
import json
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

from bench.harness import command_line, fmt, git_commit, machine_info, machine_line, now, table, write_report
from discrl.algorithms import settings_class
from discrl.analysis.pooling import reached_schedule
from discrl.analysis.runs import (
    PAPER_TABLE2,
    TABLE2_COLUMNS,
    find_runs,
    group_by_settings,
    paper_column,
    schedule_of,
    wall_time,
)
from discrl.training.envs import PAPER_TASKS

ALGOS = ("disc", "ppo", "sb3-ppo", "sb3-trpo", "sb3-sac", "sb3-td3", "sb3-ddpg", "acktr", "trust-pcl", "sql")
OFF_POLICY_WARMUP = 10_240  # the zoo's learning_starts (10,000), rounded up to whole rows
ROW = 2048
# The measured task whose rate stands in for each Table 2 task that is not measured: the small-bodied tasks
# Hopper's, the large ones Humanoid's (Ant-v5's 105 observations lie between Hopper's 11 and Humanoid's 348).
GRID_PROXY = {"Hopper-v5": "Hopper-v5", "Walker2d-v5": "Hopper-v5", "HalfCheetah-v5": "Hopper-v5",
              "Ant-v5": "Humanoid-v5", "Humanoid-v5": "Humanoid-v5", "HumanoidStandup-v5": "Humanoid-v5"}


def row_steps(algo: str) -> int:
    """The environment steps of one metrics row: 2,048 but for ACKTR's batch of 2,500."""
    return int(getattr(settings_class(algo)(), "n_steps", ROW))


def measure(algo: str, env_id: str, rows: int) -> dict[str, Any]:
    """Steps per second over ``rows`` rows after the warm-up (the first row, or the SB3 off-policy peers' random
    steps), and the process's whole wall time. SQL's first row holds its 1,000 random steps: it counts as warm-up."""
    row = row_steps(algo)
    warmup = OFF_POLICY_WARMUP + ROW if algo in ("sb3-sac", "sb3-td3", "sb3-ddpg") else row
    total = warmup + rows * row
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "discrl.cli", "train", "--algo", algo, "--env", env_id, "--timesteps",
                        str(total), "--threads", "1", "--no-progress", "--out", str(out)], check=True,
                       stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - started
        with (out / "metrics.csv").open() as f:
            metrics = {int(r["global_step"]): float(r["wall_time"]) for r in csv.DictReader(f)}
    start, end = metrics[warmup], metrics[total]
    return {"steps_per_second": (total - warmup) / (end - start), "process_seconds": wall, "steps": total}


def cpu_hours(rate: float, env_id: str) -> float:
    return PAPER_TASKS.get(env_id, 1_000_000) / rate / 3600


def committed_hours(results: Path) -> dict[tuple[str, str], float]:
    """The median wall hours of the runs under ``results`` that reached the paper's budget with its settings, by
    algorithm and task: what a whole run costs where the cost per step grows as it goes (DISC's store fills,
    episodes lengthen), which the first rows' rate cannot show."""
    hours: dict[tuple[str, str], list[float]] = {}
    with warnings.catch_warnings():  # the report's notes on seeds run twice: the longest run counts
        warnings.simplefilter("ignore")
        groups = group_by_settings(find_runs([results]))
    for (env, label), runs in groups.items():
        for run in runs:
            algo = json.loads((run / "config.json").read_text())["algo"]
            if label == settings_class(algo).label and schedule_of(run) == PAPER_TASKS.get(env) and \
                    reached_schedule(run):
                hours.setdefault((algo, env), []).append(wall_time(run) / 3600)
    return {key: statistics.median(values) for key, values in hours.items()}


def grid_cost(rates: dict[tuple[str, str], float], seeds: int = 1,
              whole: dict[tuple[str, str], float] | None = None) -> list[str]:
    """What Table 2's grid (its eight columns, six tasks at the paper's budgets, ``seeds`` seeds) costs: a run's
    hours from ``whole`` (``committed_hours``) where it has the algorithm and task, else from ``rates`` (steps
    per second by algorithm and task; a task not measured takes its ``GRID_PROXY``'s rate). A table of each
    column's CPU-hours and longest run, then the whole grid's CPU-hours, its wall time on this machine's two
    cores, one run per core, and on a cluster with a core per run, where the wall time is the longest run's: a
    sweep cannot split a run."""
    rows, total, longest, columns, whole = [], 0.0, 0.0, 0, whole or {}
    for column in TABLE2_COLUMNS:
        algo = next((a for a, _ in rates if paper_column(settings_class(a).label) == column), None)
        runs = {env: whole.get((algo, env)) or PAPER_TASKS[env] / 3600 / rate for env in PAPER_TABLE2
                if algo is not None and (rate := rates.get((algo, env)) or rates.get((algo, GRID_PROXY[env])))}
        if len(runs) < len(PAPER_TABLE2):
            rows.append([column, algo or "", "not measured on Hopper-v5 and Humanoid-v5", "", ""])
            continue
        hours, worst = seeds * sum(runs.values()), max(runs, key=runs.__getitem__)
        total, longest, columns = total + hours, max(longest, runs[worst]), columns + 1
        from_runs = sorted(env.split("-")[0] for env in runs if (algo, env) in whole)
        rows.append([column, algo, fmt(hours, 1), f"{fmt(runs[worst], 1)} ({worst})",
                     ", ".join(from_runs) if from_runs else "none"])
    n_runs = seeds * columns * len(PAPER_TABLE2)
    grid = "The grid" if columns == len(TABLE2_COLUMNS) else f"The {columns} columns measured"
    return [*table(["Table 2 column", "algorithm", f"CPU-hours, {seeds} seed(s)", "longest run, hours",
                          "tasks timed from whole runs"], rows),
            f"{grid} ({n_runs} runs, {seeds} seed(s)): {fmt(total, 0)} CPU-hours; on two cores at least "
            f"{fmt(max(total / 2, longest) / 24, 1)} days; through `discrl sweep --backend ray` on a cluster with "
            f"{n_runs} free cores, the longest run's {fmt(longest, 0)} hours ({fmt(longest / 24, 1)} days)."]


def grid_section(rates: dict[tuple[str, str], float], whole: dict[tuple[str, str], float], committed: str) -> list[str]:
    """The docs' section on Table 2's grid: how each run is costed, then ``grid_cost`` for one seed and five."""
    return ["## What Table 2's whole grid costs", "",
            "Each task at the paper's budget (1M steps Hopper and Walker2d, 3M HalfCheetah and Ant, 10M Humanoid",
            f"and HumanoidStandup): the median wall time of the runs under {committed} that reached it with the",
            "paper's settings (two runs shared each 2-core machine; the machines are in the results page's cost",
            "table), else at the rate above, measured on the task or else on Hopper-v5 (for Walker2d and",
            "HalfCheetah) or Humanoid-v5 (for Ant and HumanoidStandup): an estimate. A run's first rows show what",
            "an off-policy peer's step costs all along (one gradient step per environment step), but not DISC's:",
            "its store of batches fills and its episodes lengthen, so a whole run costs several times its first",
            "rows' rate.", "", *grid_cost(rates, whole=whole), "",
            "With the paper's five seeds: " + grid_cost(rates, seeds=5, whole=whole)[-1]]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["Hopper-v5", "Humanoid-v5"])
    parser.add_argument("--algos", nargs="+", default=list(ALGOS))
    parser.add_argument("--rows", type=int, default=3)
    parser.add_argument("--out", default="docs")
    parser.add_argument("--committed", default="docs/results", help="the committed runs whose whole-run times "
                                                                   "cost the grid where they have the run")
    parser.add_argument("--from-json", help="the rates of an earlier peers_speed.json, not measured again")
    args = parser.parse_args(argv)
    if args.from_json:
        earlier = json.loads(Path(args.from_json).read_text())
        info, results = earlier["machine"], earlier["results"]
    else:
        info, results = machine_info(), {}
        for env_id in args.envs:
            for algo in args.algos:
                results[f"{algo} {env_id}"] = r = measure(algo, env_id, args.rows)
                print(f"{algo:>9} {env_id}: {r['steps_per_second']:.0f} steps/s", flush=True)
    rows = [[key.split()[0], key.split()[1], fmt(r["steps_per_second"]), fmt(1e6 / r["steps_per_second"] / 60, 1),
             fmt(cpu_hours(r["steps_per_second"], key.split()[1]), 1)] for key, r in results.items()]
    command, commit = command_line("bench.peers", argv), git_commit()
    if args.from_json:  # the measurement's own time, command and commit, and this one's
        when, measured = earlier.get("when", "measured earlier"), earlier.get("command", args.from_json)
        command, commit = f"{measured}`, the grid by `{command}", f"{earlier.get('commit', '?')} (grid: {commit})"
    else:
        when, measured = now(), command
    markdown = [
        "# Training speed of DISC, PPO and the Table 2 peers (the paper's protocol)", "",
        f"{when}; `{command}`; {machine_line(info)}; commit {commit}.",
        "One run at a time, one torch thread, evaluation of 10 episodes every 2,048 steps in the background;",
        f"the rate over {args.rows} rows of 2,048 steps (ACKTR: 2,500) after the first row (SAC, TD3, DDPG: after",
        "the zoo's 10,000 random steps). CPU-hours: the paper's budget for the task (Hopper 1M, Humanoid 10M) at",
        "this rate, which holds for the off-policy peers, whose every step is a gradient step, but understates",
        "DISC's and PPO's whole runs (see the grid's section).", "",
        *table(["algorithm", "task", "steps/s", "min per 1M steps", "CPU-hours at the paper's budget"], rows),
    ]
    rates = {tuple(key.split()): r["steps_per_second"] for key, r in results.items()}
    if set(GRID_PROXY.values()) <= {env for _, env in rates}:
        markdown += ["", *grid_section(rates, committed_hours(Path(args.committed)), args.committed)]
    md, js = write_report(Path(args.out), "peers_speed", markdown,
                          {"machine": info, "results": results, "when": when, "command": measured,
                           "commit": commit.split()[0]})
    print(f"wrote {md} and {js}")


if __name__ == "__main__":
    main()
