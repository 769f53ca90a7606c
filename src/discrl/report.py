"""``discrl report``: the paper's Table 1 and aggregate statistics from any folder of runs, with the
statistics said (issue 17; figures of the diagnostics and docs/results.md's regeneration to follow).

Per group of runs (one task, algorithm and settings; the seeds):
- max average return: every seed's evaluation returns on one grid of steps, averaged over seeds,
  the maximum over the grid (SPEC section 5), with the *sample* standard deviation across seeds
  at that point (none for one seed);
- the maximum of the 10-point trailing moving average over *full* windows only, flagged when it
  lies within the first 10 evaluations (an untrained policy scoring well, as Ant's standing still);
- the final return: each seed's mean of its last 10 evaluations, averaged, with the sample std;
- the first step at which the seeds' mean 10-point average reached the paper's PPO figure.
Across tasks, per algorithm: the interquartile mean of each run's final return normalised by the
paper's PPO figure for its task, with a 95% stratified bootstrap interval, and the probability
that a DISC run improves on a PPO run with its interval (``discrl.aggregate``).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from discrl.aggregate import iqm_with_ci, performance_profile, probability_of_improvement_with_ci, sample_std
from discrl.algorithms import ALGORITHMS
from discrl.envs import PAPER_TASKS
from discrl.plotting import _NEUTRAL, PAPER_TABLE1, group_runs, paper_figure, read_eval
from discrl.run_folder import RunPaths
from discrl.statistics import align_on_grid

__all__ = ["GroupSummary", "summarize_group", "write_report", "full_window_average", "paper_ppo"]

WINDOW = 10


def full_window_average(values: np.ndarray, window: int = WINDOW) -> np.ndarray:
    """Trailing means over full windows only: ``len(values) - window + 1`` points (none if fewer values)."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) < window:
        return np.empty(0)
    csum = np.cumsum(np.insert(values, 0, 0.0))
    return (csum[window:] - csum[:-window]) / window


def paper_ppo(env_id: str) -> float | None:
    """The paper's Table 1 figure for PPO on this task (the reference scores are normalised by)."""
    value = PAPER_TABLE1.get(env_id, {}).get("PPO")
    return float(value) if value else None


class GroupSummary(dict):
    """One row of the report's Table 1 (a dict, so that it writes to CSV as it is)."""


def summarize_group(env_id: str, label: str, runs: list[Path]) -> GroupSummary:
    """The Table 1 row of one group of seeds (see the module docstring for each entry)."""
    data = [read_eval(r) for r in runs]
    grid, matrix = align_on_grid(data)
    mean = matrix.mean(axis=0)
    best = int(np.argmax(mean))
    smooth = [full_window_average(row) for row in matrix]
    mean_smooth = np.mean(smooth, axis=0) if all(len(s) for s in smooth) else np.empty(0)
    finals = [float(np.mean(r[-WINDOW:])) for _, r in data]
    reference = paper_ppo(env_id.split(" ")[0])
    reached = np.flatnonzero(mean_smooth >= reference) if reference is not None and len(mean_smooth) else []
    steps = int(min(s[-1] for s, _ in data))
    budget = PAPER_TASKS.get(env_id.split(" ")[0])
    at_budget = budget is not None and steps >= budget - max(int(data[0][0][0]), 1)  # within one iteration
    paper = next(iter({paper_figure(r) for r in runs}), None) if at_budget else None
    return GroupSummary(
        env=env_id, algorithm=label, seeds=len(runs), steps=steps,
        max_average_return=float(mean[best]), std=sample_std(matrix[:, best]), at_step=float(grid[best]),
        max_ma10=float(mean_smooth.max()) if len(mean_smooth) else math.nan,
        ma10_at_first_evaluations=bool(len(mean_smooth)) and int(np.argmax(mean_smooth)) == 0,
        final=float(np.mean(finals)), final_std=sample_std(finals),
        reached_paper_ppo_at=float(grid[reached[0] + WINDOW - 1]) if len(reached) else math.nan,
        paper=paper or "",  # only where the runs used the paper's settings and reached its budget
    )


def _pm(value: float, std: float) -> str:
    return f"{value:.1f}" if math.isnan(std) else f"{value:.1f} ± {std:.1f}"


def table1_markdown(rows: list[GroupSummary]) -> str:
    lines = ["| task | algorithm | seeds | steps | max average return | at step | max 10-point average (full "
             "windows) | final (last 10) | first reached the paper's PPO figure | paper (Table 1) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        flag = " (at the first evaluations)" if r["ma10_at_first_evaluations"] else ""
        reached = "—" if math.isnan(r["reached_paper_ppo_at"]) else f"{r['reached_paper_ppo_at']:,.0f}"
        ma = "—" if math.isnan(r["max_ma10"]) else f"{r['max_ma10']:.1f}{flag}"
        lines.append(f"| {r['env']} | {r['algorithm']} | {r['seeds']} | {r['steps']:,} | "
                     f"{_pm(r['max_average_return'], r['std'])} | {r['at_step']:,.0f} | {ma} | "
                     f"{_pm(r['final'], r['final_std'])} | {reached} | {r['paper'] or '—'} |")
    return "\n".join(lines)


def aggregate_markdown(groups: dict[tuple[str, str], list[Path]]) -> tuple[str, dict[str, dict[str, np.ndarray]]]:
    """IQM of normalised final returns per algorithm, and P(DISC > PPO), over the tasks with a reference."""
    scores: dict[str, dict[str, np.ndarray]] = {}
    for (env, label), runs in groups.items():
        reference = paper_ppo(env)
        if reference is None:
            continue
        finals = np.array([np.mean(read_eval(r)[1][-WINDOW:]) for r in runs]) / reference
        scores.setdefault(label, {})[env] = finals
    lines = ["Scores: each run's final return (mean of its last 10 evaluations) divided by the paper's PPO "
             "figure for its task (Table 1). IQM: the mean of the middle 50% of all runs pooled over tasks; "
             "interval: 95% stratified bootstrap (2,000 resamples, runs resampled within each task).", "",
             "| algorithm | tasks | runs | IQM of normalised final return | 95% interval |", "|---|---|---|---|---|"]
    for label, by_task in sorted(scores.items()):
        value, low, high = iqm_with_ci(by_task)
        runs = sum(len(v) for v in by_task.values())
        lines.append(f"| {label} | {len(by_task)} | {runs} | {value:.3f} | [{low:.3f}, {high:.3f}] |")
    if "DISC" in scores and "PPO" in scores and set(scores["DISC"]) & set(scores["PPO"]):
        value, low, high = probability_of_improvement_with_ci(scores["DISC"], scores["PPO"])
        tasks = sorted(set(scores["DISC"]) & set(scores["PPO"]))
        lines += ["", f"P(DISC > PPO) over {', '.join(tasks)}: {value:.3f}, 95% interval [{low:.3f}, {high:.3f}]"]
    return "\n".join(lines), scores


def find_runs(paths: list[Path]) -> list[Path]:
    """The run folders in ``paths``: each path itself if it is one, else every run folder below it."""
    found: list[Path] = []
    for path in paths:
        found += [path] if RunPaths(path).eval.is_file() else sorted(p.parent for p in path.rglob("eval.csv"))
    return [p for p in dict.fromkeys(found) if RunPaths(p).config.is_file()]


def _settings_note(run: Path) -> str:
    """What a run changed from its algorithm's defaults (learning-neutral settings aside), and its schedule."""
    import json

    config = json.loads(RunPaths(run).config.read_text())
    defaults = ALGORITHMS[config["algo"]]().to_dict() if config["algo"] in ALGORITHMS else {}
    changed = [f"{k}={v}" for k, v in sorted(config["settings"].items())
               if k not in _NEUTRAL | {"env_kwargs", "batch_eps"} and defaults.get(k, v) != v]
    schedule, reached = config.get("schedule_timesteps") or _schedule_from_lr(run, config), read_eval(run)[0]
    if schedule and len(reached) and schedule > reached[-1] + config["settings"]["n_steps"]:
        changed.append(f"part of a {round(schedule, -5) / 1e6:g}M schedule")  # the lr anneals over all of it
    return "; ".join(changed)


def _schedule_from_lr(run: Path, config: dict) -> int | None:
    """The schedule of a run folder from before config.json recorded it: ``lr_1 = lr (1 - 1/K)`` gives K."""
    s = config["settings"]
    with RunPaths(run).metrics.open() as f:
        rows = [r for _, r in zip(range(2), csv.DictReader(f))]
    if len(rows) < 2 or not rows[1]["lr"] or float(rows[1]["lr"]) >= s["lr"]:
        return None
    iterations = round(1.0 / (1.0 - float(rows[1]["lr"]) / s["lr"]))
    return iterations * s["n_steps"] * s["num_envs"]


def group_by_settings(runs: list[Path]) -> dict[tuple[str, str], list[Path]]:
    """Seeds together: one task, algorithm and settings (and learning-rate schedule) per group."""
    import json

    groups: dict[tuple[str, str], list[Path]] = {}
    for (env, label), members in group_runs(runs).items():
        for run in members:
            note = _settings_note(run)
            groups.setdefault((env, f"{label} ({note})" if note else label), []).append(run)
    for key, members in groups.items():  # a seed run again (another commit, the same trajectory) counts once
        by_seed: dict[int, Path] = {}
        for run in sorted(members, key=lambda r: -read_eval(r)[0][-1] if len(read_eval(r)[0]) else 0):
            by_seed.setdefault(json.loads(RunPaths(run).config.read_text())["settings"]["seed"], run)
        groups[key] = sorted(by_seed.values())
    return groups


def write_report(runs: list[Path], out: Path) -> list[Path]:
    """Write table1.md/.csv, aggregate.md and profile.png into ``out``; the files written."""
    out.mkdir(parents=True, exist_ok=True)
    groups = group_by_settings(runs)
    rows = [summarize_group(env, label, members) for (env, label), members in sorted(groups.items())]
    (out / "table1.md").write_text(table1_markdown(rows) + "\n")
    with (out / "table1.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    text, scores = aggregate_markdown(groups)
    (out / "aggregate.md").write_text(text + "\n")
    written = [out / "table1.md", out / "table1.csv", out / "aggregate.md"]
    if scores:
        written.append(_profile_figure(scores, out / "profile.png"))
    return written


def _profile_figure(scores: dict[str, dict[str, np.ndarray]], output: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    taus = np.linspace(0.0, max(float(np.concatenate(list(s.values())).max()) for s in scores.values()) * 1.05, 200)
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, by_task in sorted(scores.items()):
        runs = sum(len(v) for v in by_task.values())
        ax.plot(taus, performance_profile(by_task, taus), label=f"{label} ({runs} runs, {len(by_task)} tasks)")
    ax.set_xlabel("final return / the paper's PPO figure for the task (tau)")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_title("Performance profile (Agarwal et al., 2021)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output
