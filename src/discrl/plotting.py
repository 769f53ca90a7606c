"""Learning curves and max-average-return tables from run folders (SPEC section 5)."""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from discrl.algorithms import ALGORITHMS
from discrl.run_folder import RunPaths
from discrl.statistics import align_on_grid, max_average_return, moving_average

__all__ = ["read_eval", "read_metrics", "group_runs", "plot_runs", "plot_diagnostics", "summarize_runs"]

DIAGNOSTICS = (
    ("rho_dev", "mean |rho_t - 1| + 1 (Fig. 1 left)"),
    ("vanish_frac", "fraction of zero-gradient samples (Fig. 1 right)"),
    ("batches_used", "batches used, current included (Fig. 3)"),
    ("rho_dev_dim", "mean |rho_t,d - 1| + 1 (Fig. 2 right)"),
    ("alpha_is", "alpha_IS"),
    ("explained_variance", "explained variance of V"),
    ("clip_dim_frac", "fraction of clipped (sample, dimension) pairs"),
)
AGE_TITLE = "DISC: mean |rho_t,d - 1| + 1 of B_i..B_i-3 (Fig. 7b)"


# The paper's Table 1 (max average return, v1 tasks, 5 seeds, the budgets of envs.PAPER_TASKS), by today's id.
_TABLE1_COLUMNS = ("DISC", "PPO", "PPO-AMBER (eps_b=0.1)", "PPO-AMBER (eps_b=0.2)")
PAPER_TABLE1: dict[str, dict[str, str]] = {
    env: dict(zip(_TABLE1_COLUMNS, values, strict=True))
    for env, values in {
        "Ant-v5": ("5469.04 ± 283.62", "1628.96", "1935.02", "831.09"),
        "BipedalWalker-v3": ("314.29 ± 5.16", "302.90", "297.24", "294.20"),
        "BipedalWalkerHardcore-v3": ("8.89 ± 25.81", "-62.11", "-54.67", "-45.90"),
        "HalfCheetah-v5": ("7413.89 ± 635.30", "2342.75", "1814.84", "4073.58"),
        "Hopper-v5": ("3570.40 ± 227.53", "3571.22", "3498.32", "2445.57"),
        "Humanoid-v5": ("6705.12 ± 313.44", "821.30", "917.44", "901.33"),
        "HumanoidStandup-v5": ("246435.89 ± 40387.30", "154048.51", "153212.20", "154163.24"),
        "Walker2d-v5": ("4769.96 ± 142.25", "4202.48", "4168.16", "4654.61"),
    }.items()
}
# Settings that do not change what is learned: a run that differs from the defaults only in these is the paper's.
# (Not matmul_precision or sampler: bfloat16 products and EnvPool's own MuJoCo change the numbers.)
_NEUTRAL = {"seed", "torch_threads", "device", "eval_async", "eval_yield_threads", "checkpoint_interval"}


def read_eval(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(training steps, mean evaluation return)`` of one run folder."""
    with RunPaths(run).eval.open() as f:
        rows = [r for r in csv.DictReader(f) if r["eval_return"] != ""]
    steps = np.array([float(r["global_step"]) for r in rows])
    returns = np.array([float(r["eval_return"]) for r in rows])
    return steps, returns


def _label(run: Path) -> tuple[str, str]:
    config = json.loads(RunPaths(run).config.read_text())
    algo = config["algo"]
    label = ALGORITHMS[algo].label if algo in ALGORITHMS else algo
    if algo == "ppo-amber":
        label += f" (eps_b={config['settings']['batch_eps']})"
    env_kwargs = config["settings"].get("env_kwargs")
    env = f"{config['env_id']} {json.dumps(env_kwargs, sort_keys=True)}" if env_kwargs else config["env_id"]
    return env, label


def group_runs(runs: list[Path]) -> dict[tuple[str, str], list[Path]]:
    """Runs of one environment and algorithm (the seeds) together."""
    groups: dict[tuple[str, str], list[Path]] = defaultdict(list)
    for run in runs:
        groups[_label(run)].append(run)
    return dict(groups)


def plot_runs(runs: list[Path], output: Path, window: int = 10, title: str | None = None) -> Path:
    """Mean over seeds, shaded one standard deviation, moving average over ``window`` points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = group_runs(runs)
    envs = sorted({env for env, _ in groups})
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for (group_env, label), members in sorted(groups.items()):
            if group_env != env:
                continue
            grid, matrix = align_on_grid([read_eval(r) for r in members])
            smooth = np.stack([moving_average(row, window) for row in matrix])
            mean, std = smooth.mean(axis=0), smooth.std(axis=0)
            ax.plot(grid, mean, label=f"{label} ({len(members)} seed{'s' if len(members) > 1 else ''})")
            ax.fill_between(grid, mean - std, mean + std, alpha=0.25)
        ax.set_title(title or env)
        ax.set_xlabel("training steps")
        ax.set_ylabel("evaluation return (deterministic)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return output


def read_metrics(run: Path, column: str) -> tuple[np.ndarray, np.ndarray]:
    """``(training steps, column)`` from a run's metrics.csv, empty cells skipped."""
    with RunPaths(run).metrics.open() as f:
        rows = [r for r in csv.DictReader(f) if r.get(column, "") != ""]
    return np.array([float(r["global_step"]) for r in rows]), np.array([float(r[column]) for r in rows])


def plot_diagnostics(runs: list[Path], output: Path, window: int = 10) -> Path:
    """The paper's diagnostic curves (SPEC section 6) per run, smoothed over ``window`` iterations."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 4, figsize=(20, 8))
    _plot_batch_ages(axes.flat[len(DIAGNOSTICS)], runs, window)
    for ax, (column, title) in zip(axes.flat, DIAGNOSTICS):
        for run in runs:
            env, label = _label(run)
            steps, values = read_metrics(run, column)
            if len(steps):
                ax.plot(steps, moving_average(values, window), label=f"{label} {env}")
        ax.set_title(title)
        ax.set_xlabel("training steps")
        ax.grid(alpha=0.3)
        if column == "alpha_is":
            ax.set_yscale("log", base=2)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=100)
    plt.close(fig)
    return output


def _plot_batch_ages(ax, runs: list[Path], window: int) -> None:  # noqa: ANN001 - a matplotlib Axes
    """Eq. (5)'s statistic of the current and the three previous batches, at each iteration's start."""
    disc = [r for r in runs if _label(r)[1] == "DISC"]
    for n, run in enumerate(disc):
        for age, color in enumerate(("C0", "C1", "C2", "C3")):
            steps, values = read_metrics(run, f"rho_dev_dim_age{age}")
            keep = np.isfinite(values)
            label = ("B_i" if age == 0 else f"B_i-{age}") if n == 0 else None
            ax.plot(steps[keep], moving_average(values[keep], window), color=color, label=label, alpha=0.8)
    ax.set_title(AGE_TITLE, fontsize=10)
    ax.set_xlabel("training steps")
    ax.grid(alpha=0.3)
    if disc:
        ax.legend(fontsize=8)


def _wall_time(run: Path) -> float:
    with RunPaths(run).metrics.open() as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["wall_time"]) if rows else float("nan")


def paper_figure(run: Path) -> str | None:
    """The paper's Table 1 entry for this run's task and algorithm, if it ran the paper's settings and budget.

    The learning rate anneals over the schedule, so a run on a shorter schedule is not the paper's
    (a run folder from before ``schedule_timesteps`` was recorded is taken as it comes).
    """
    from discrl.envs import PAPER_TASKS

    config = json.loads(RunPaths(run).config.read_text())
    env_id, algo, settings = config["env_id"], config["algo"], config["settings"]
    defaults = ALGORITHMS[algo]().to_dict() if algo in ALGORITHMS else None
    neutral = _NEUTRAL | ({"batch_eps"} if algo == "ppo-amber" else set())  # Table 1 has eps_b = 0.1 and 0.2
    if defaults is None or any(settings.get(k, v) != v for k, v in defaults.items() if k not in neutral):
        return None
    if env_id in PAPER_TASKS and config.get("schedule_timesteps", PAPER_TASKS[env_id]) != PAPER_TASKS[env_id]:
        return None
    value = PAPER_TABLE1.get(env_id, {}).get(_label(run)[1])
    return f"{value} ({PAPER_TASKS[env_id] / 1e6:g}M)" if value else None


def summarize_runs(runs: list[Path]) -> str:
    """A Markdown table: max average return +- std across seeds, where it was reached, wall time, the paper's."""
    lines = [
        "| env | algorithm | seeds | steps | max average return | at step | max of 10-point moving average "
        "| final (mean of last 10) | wall time | paper (Table 1, v1 task, its budget) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (env, label), members in sorted(group_runs(runs).items()):
        data = [read_eval(r) for r in members]
        best, std, at = max_average_return(data)
        final = np.mean([np.mean(r[-10:]) for _, r in data])
        steps = int(min(s[-1] for s, _ in data))
        wall = np.mean([_wall_time(r) for r in members])
        _, matrix = align_on_grid(data)
        smooth = np.stack([moving_average(row, 10) for row in matrix]).mean(axis=0).max()
        paper = {paper_figure(r) for r in members}
        paper_cell = next(iter(paper)) if len(paper) == 1 and None not in paper else "—"
        lines.append(
            f"| {env} | {label} | {len(members)} | {steps:,} | {best:.1f} ± {std:.1f} | {int(at):,} | {smooth:.1f} "
            f"| {final:.1f} | {wall / 60:.1f} min | {paper_cell} |"
        )
    return "\n".join(lines)
