"""Figures from run folders: learning curves (the paper's Fig. 5 and 6), diagnostics (Figs. 1, 2, 3, 7),
and the performance profile of the report. Every figure says what its line and band are.

Curves: per group of seeds, the mean over seeds of each seed's 10-point trailing moving average
over full windows (so a curve starts at the 10th evaluation), a band of one *sample* standard
deviation across seeds (none for one seed), the paper's Table 1 figure for that algorithm as a
dashed line of the same colour, and a marker at the max-average-return point (SPEC section 5). The
mean stops where the group's shortest seed stops; a seed that went further goes on as a thin line of
its own 10-point average, so a long run is not hidden by a short one of the same group.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from discrl.analysis.equal_steps import evaluations
from discrl.analysis.runs import group_by_settings, paper_figure, read_metrics, run_label, run_seed
from discrl.analysis.statistics import align_on_grid, full_window_average
from discrl.training.run_folder import RunPaths

__all__ = ["plot_runs", "plot_diagnostics", "plot_profile", "CURVE_CAPTION"]

CURVE_CAPTION = ("line: mean over seeds of each seed's 10-point trailing average (full windows), to the steps all its "
                 "seeds reached; thin line: a seed's own average past them; band: ± one sample standard deviation "
                 "across seeds (none for one seed); dashed: the paper's Table 1 figure; marker: the max average return")

# (column, y label, title); alpha_IS and batches used are drawn raw, with a smoothed overlay
DIAGNOSTICS = (
    ("rho_dev", "mean |rho_t - 1| + 1", "Fig. 1 left: joint IS ratio's deviation"),
    ("vanish_frac", "fraction of samples", "Fig. 1 right: zero-gradient samples"),
    ("rho_dev_dim", "mean |rho_t,d - 1| + 1", "Fig. 2 right: per-dimension deviation"),
    ("batches_used", "batches (current included)", "Fig. 3: batches used"),
    ("alpha_is", "alpha_IS (log2 scale)", "alpha_IS (algorithms with a penalty)"),
    ("explained_variance", "explained variance", "explained variance of V"),
    ("clip_dim_frac", "fraction of (sample, dimension) pairs", "clipped (sample, dimension) pairs"),
)
RAW_WITH_OVERLAY = {"batches_used", "alpha_is"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _paper_value(members: list[Path]) -> float | None:
    """The paper's Table 1 figure for a group that ran the paper's settings and schedule (``paper_figure``)."""
    text = paper_figure(members[0])
    return float(text.split(" ")[0]) if text else None


def _wall_minutes(members: list[Path], grid: np.ndarray) -> np.ndarray:
    """The seeds' mean wall time (minutes) at each step of ``grid``, from their metrics.csv."""
    walls = []
    for run in members:
        steps, wall = read_metrics(run, "wall_time")
        walls.append(np.interp(grid, steps, wall) / 60.0)
    return np.mean(walls, axis=0)


def _legend(label: str, members: list[Path], *notes: str, count_seeds: bool = True) -> str:
    """A curve's legend entry: its label, then in brackets its number of seeds (unless the label names
    its one seed) and any notes."""
    seeds = [f"{len(members)} seed{'s' if len(members) > 1 else ''}"] if count_seeds else []
    inside = ", ".join([*seeds, *notes])
    return f"{label} ({inside})" if inside else label


def _curve(ax: Any, label: str, members: list[Path], env: str, window: int, against: str = "steps",
           count_seeds: bool = True) -> None:
    data = evaluations(members)
    steps, matrix = align_on_grid(data)
    grid = steps if against == "steps" else _wall_minutes(members, steps)
    smooth = np.stack([full_window_average(row, window) for row in matrix]) if len(grid) >= window else None
    if smooth is None or not smooth.size:
        name = _legend(label, members, f"unsmoothed: < {window} points", count_seeds=count_seeds)
        (line,) = ax.plot(grid, matrix.mean(axis=0), label=name)
    else:
        x = grid[window - 1 :]
        mean = smooth.mean(axis=0)
        (line,) = ax.plot(x, mean, label=_legend(label, members, count_seeds=count_seeds))
        if len(members) > 1:
            std = smooth.std(axis=0, ddof=1)
            ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    if len(members) > 1 and len(steps):
        _past_common_steps(ax, members, data, float(steps[-1]), window, against, line.get_color())
    raw_mean = matrix.mean(axis=0)
    best = int(np.argmax(raw_mean))
    ax.plot(grid[best], raw_mean[best], marker="*", markersize=11, color=line.get_color(), zorder=5)
    paper = _paper_value(members)
    if paper is not None:
        ax.axhline(paper, color=line.get_color(), linestyle="--", linewidth=1.0, alpha=0.8)


def _past_common_steps(ax: Any, members: list[Path], data: list[tuple[np.ndarray, np.ndarray]], common: float,
                       window: int, against: str, color: str) -> None:
    """Each seed's own 10-point average from its last point at or before ``common`` (the group's last
    shared step) on, for the seeds whose evaluations (``data``, as ``_curve`` read them) go past it: a
    thin line of the group's colour."""
    for run, (steps, returns) in zip(members, data):
        smooth = full_window_average(returns, window)
        x = steps[window - 1 :]
        if not smooth.size or x[-1] <= common:
            continue
        keep = x >= x[x <= common][-1] if (x <= common).any() else np.ones_like(x, dtype=bool)
        x, y = x[keep], smooth[keep]
        if against == "wall":
            wall_steps, wall = read_metrics(run, "wall_time")
            x = np.interp(x, wall_steps, wall) / 60.0
        ax.plot(x, y, color=color, linewidth=0.8, alpha=0.7)


XLABELS = {"steps": "training steps", "wall": "wall-clock minutes (mean over seeds at each evaluation)"}


def _episodes(runs: list[Path]) -> str:
    """The evaluation episodes of ``runs`` (each run's ``eval_episodes``): "10", or "2 or 10"."""
    counts = set()
    for run in runs:
        try:
            counts.add(int(json.loads(RunPaths(run).config.read_text()).get("settings", {}).get("eval_episodes", 10)))
        except (OSError, ValueError, TypeError):
            counts.add(10)
    return " or ".join(str(n) for n in sorted(counts))


def plot_runs(runs: list[Path], output: Path, window: int = 10, title: str | None = None,
              against: tuple[str, ...] = ("steps",), each_seed: bool = False) -> Path:
    """One panel per task and x-axis (``against``: ``steps``, ``wall``), one curve per group of seeds
    (see the module docstring for what they show), or per seed with ``each_seed``; a task per column,
    or per row with two x-axes."""
    plt = _pyplot()
    groups = curve_groups(runs, each_seed)
    envs = sorted({env for env, _ in groups})
    panels = [(env, x) for env in envs for x in against]
    rows, cols = (1, len(envs)) if len(against) == 1 else (len(envs), len(against))
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 5.2 * rows), squeeze=False)
    for ax, (env, x) in zip(axes.flat, panels):
        for (group_env, label), members in sorted(groups.items()):
            if group_env == env:
                _curve(ax, label, members, env, window, x, count_seeds=not each_seed)
        ax.set_title(title or env)
        ax.set_xlabel(XLABELS[x])
        episodes = _episodes([r for (group_env, _), members in groups.items() if group_env == env for r in members])
        ax.set_ylabel(f"evaluation return (deterministic, {episodes} episodes)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), fontsize=8, ncol=1, frameon=False)
    fig.text(0.01, 0.005, CURVE_CAPTION, fontsize=7, wrap=True)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return output


def curve_groups(runs: list[Path], each_seed: bool = False) -> dict[tuple[str, str], list[Path]]:
    """The curves of a figure: each group of seeds (``group_by_settings``), or each seed of it alone."""
    groups = group_by_settings(runs)
    if not each_seed:
        return groups
    return {(env, f"{label}, seed {run_seed(run)}"): [run]
            for (env, label), members in groups.items() for run in members}


def _adapts_alpha(run: Path) -> bool:
    """Whether the run has a penalty, the only case in which alpha_IS is adapted (eq. (3))."""
    return json.loads(RunPaths(run).config.read_text())["settings"].get("penalty", "none") != "none"


def _diagnostic(ax: Any, column: str, groups: dict[tuple[str, str], list[Path]], window: int) -> None:
    for n, ((env, label), members) in enumerate(sorted(groups.items())):
        color = f"C{n % 10}"
        for i, run in enumerate(members):
            steps, values = read_metrics(run, column)
            if not len(steps) or (column == "alpha_is" and not _adapts_alpha(run)):
                continue  # alpha_IS without a penalty never moves: no line
            name = _legend(f"{label} {env}", members) if i == 0 else None
            if column in RAW_WITH_OVERLAY:
                ax.plot(steps, values, color=color, alpha=0.3, linewidth=0.6, label=name)
                smooth = full_window_average(values, window)
                if smooth.size:
                    ax.plot(steps[window - 1 :], smooth, color=color, linewidth=1.2)
            else:
                smooth = full_window_average(values, window)
                if smooth.size:
                    ax.plot(steps[window - 1 :], smooth, color=color, linewidth=1.0, label=name)


def plot_diagnostics(runs: list[Path], output: Path, window: int = 10) -> Path:
    """SPEC section 6's diagnostics per group, each seed a line of its group's colour; Fig. 7b for DISC.

    Lines are 10-point trailing averages over full windows; alpha_IS and batches used are drawn raw
    (faint) with that average over them, so the x2 / /2 steps and the extremes stay visible.
    """
    plt = _pyplot()
    groups = group_by_settings(runs)
    fig, axes = plt.subplots(2, 4, figsize=(21, 9))
    for ax, (column, ylabel, title) in zip(axes.flat, DIAGNOSTICS):
        _diagnostic(ax, column, groups, window)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("training steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if column == "alpha_is":
            ax.set_yscale("log", base=2)
    _plot_batch_ages(axes.flat[len(DIAGNOSTICS)], runs, window)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=100)
    plt.close(fig)
    return output


def _plot_batch_ages(ax: Any, runs: list[Path], window: int) -> None:
    """Eq. (5)'s statistic of the current and the three previous batches, at each iteration's start."""
    disc = [r for r in runs if run_label(r)[1] == "DISC"]
    for n, run in enumerate(disc):
        for age, color in enumerate(("C0", "C1", "C2", "C3")):
            steps, values = read_metrics(run, f"rho_dev_dim_age{age}")
            keep = np.isfinite(values)
            label = ("B_i" if age == 0 else f"B_i-{age}") if n == 0 else None
            smooth = full_window_average(values[keep], window)
            if smooth.size:
                ax.plot(steps[keep][window - 1 :], smooth, color=color, label=label, alpha=0.8)
    ax.set_title("Fig. 7b: DISC's eq. (5) statistic of B_i..B_i-3", fontsize=10)
    ax.set_xlabel("training steps")
    ax.set_ylabel("mean |rho_t,d - 1| + 1")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:  # a DISC run from before these columns has no lines
        ax.legend(fontsize=8)


def plot_profile(profiles: dict[str, tuple[np.ndarray, np.ndarray, int, int]], output: Path) -> Path:
    """Performance profiles: ``{label: (thresholds, fraction of runs above, runs, tasks)}``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, (taus, fractions, runs, tasks) in sorted(profiles.items()):
        ax.plot(taus, fractions, label=f"{label} ({runs} runs, {tasks} tasks)")
    ax.set_xlabel("final return / the paper's PPO figure for the task (tau)")
    ax.set_ylabel("fraction of runs with a score above tau")
    ax.set_title("Performance profile (Agarwal et al., 2021)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return output
