"""Reading run folders: their evaluations and metrics, how they group into seeds, the paper's figures.

A group is one task, algorithm and settings (and learning-rate schedule): the seeds of one curve
or table row. Settings that do not change what is learned (the seed, threads, device, the
evaluator's process, the checkpoint cadence) do not split groups.
"""

from __future__ import annotations

import json
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from discrl.algorithms import ALGORITHMS
from discrl.common.config import differing_settings
from discrl.training.envs import PAPER_TASKS
from discrl.training.run_folder import RunPaths, read_rows, runs_below

__all__ = [
    "PAPER_TABLE1", "PAPER_TABLE2", "TABLE1_COLUMNS", "TABLE2_COLUMNS", "paper_column",
    "read_eval", "read_metrics", "run_label", "group_runs", "group_by_settings", "find_runs",
    "paper_figure", "wall_time", "paper_ppo", "schedule_of", "schedule_label",
]

# The paper's Table 1 (max average return, v1 tasks, 5 seeds, the budgets of envs.PAPER_TASKS), by the current task id.
TABLE1_COLUMNS = ("DISC", "PPO", "PPO-AMBER (eps_b=0.1)", "PPO-AMBER (eps_b=0.2)")
PAPER_TABLE1: dict[str, dict[str, str]] = {
    env: dict(zip(TABLE1_COLUMNS, values, strict=True))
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


# The paper's Table 2 (max average return, v1 tasks), by the current task id: a column per algorithm, filled
# by runs of the SB3 peers and of discrl's ACKTR, Trust-PCL and SQL (``paper_column`` of their settings).
TABLE2_COLUMNS = ("DISC", "DDPG", "TRPO", "ACKTR", "Trust-PCL", "SQL", "TD3", "SAC")
PAPER_TABLE2: dict[str, dict[str, float]] = {
    env: dict(zip(TABLE2_COLUMNS, values, strict=True))
    for env, values in {
        "Ant-v5": (5469.04, -6.87, 1562.98, 3015.22, 5482.45, 2802.18, 5508.08, 5671.21),
        "HalfCheetah-v5": (7413.89, 4020.33, 2394.03, 3678.57, 5597.58, 6673.42, 11244.30, 14817.63),
        "Hopper-v5": (3570.40, 729.23, 2662.36, 3004.15, 3073.03, 2432.42, 2942.88, 3322.59),
        "Humanoid-v5": (6705.12, 857.98, 1420.34, 4814.80, 138.46, 5010.72, 63.33, 6883.53),
        "HumanoidStandup-v5": (246435.89, 142220.05, 147258.61, 109655.30, 79492.38, 138996.84, 58693.87, 139513.04),
        "Walker2d-v5": (4769.96, 810.93, 2468.22, 2350.81, 2226.43, 2592.78, 4633.84, 3884.05),
    }.items()
}

def read_eval(run: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(training steps, mean evaluation return)`` of one run folder (a row cut short by a crash skipped)."""
    rows = read_rows(RunPaths(run).eval, ("global_step", "eval_return"))
    steps = np.array([float(r["global_step"]) for r in rows])
    returns = np.array([float(r["eval_return"]) for r in rows])
    return steps, returns


def read_metrics(run: Path, column: str) -> tuple[np.ndarray, np.ndarray]:
    """``(training steps, column)`` from a run's metrics.csv, empty cells skipped."""
    rows = read_rows(RunPaths(run).metrics, ("global_step", column))
    return np.array([float(r["global_step"]) for r in rows]), np.array([float(r[column]) for r in rows])


def run_label(run: Path) -> tuple[str, str]:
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
        groups[run_label(run)].append(run)
    return dict(groups)


def wall_time(run: Path, at_steps: float | None = None) -> float:
    """A run's wall-clock seconds at its last metrics row (at or before ``at_steps``); NaN without one."""
    steps, seconds = read_metrics(run, "wall_time")
    seconds = seconds[steps <= at_steps] if at_steps is not None else seconds
    return float(seconds[-1]) if len(seconds) else float("nan")


def paper_figure(run: Path) -> str | None:
    """The paper's Table 1 entry for this run's task and algorithm, if it ran the paper's settings and budget.

    The learning rate anneals over the schedule, so a run on a shorter schedule is not the paper's
    (a run folder from before ``schedule_timesteps`` was recorded is taken as it comes).
    """

    config = json.loads(RunPaths(run).config.read_text())
    env_id, algo, settings = config["env_id"], config["algo"], config["settings"]
    if algo not in ALGORITHMS:
        return None
    # Table 1 has eps_b = 0.1 and 0.2; evaluating every k-th iteration samples the same curve more sparsely
    ignore = frozenset({"eval_interval"} | ({"batch_eps"} if algo == "ppo-amber" else set()))
    if differing_settings(settings, ALGORITHMS[algo]().to_dict(), ignore):
        return None
    if env_id in PAPER_TASKS and config.get("schedule_timesteps", PAPER_TASKS[env_id]) != PAPER_TASKS[env_id]:
        return None
    label = run_label(run)[1]
    table = PAPER_TABLE2 if label != paper_column(label) else PAPER_TABLE1  # a peer's figure is in Table 2
    value = table.get(env_id, {}).get(paper_column(label))
    return f"{value} ({PAPER_TASKS[env_id] / 1e6:g}M)" if value else None


def paper_column(label: str) -> str:
    """The paper's column for an algorithm's label: a peer's is its algorithm's (``SAC (SB3)``: ``SAC``)."""
    peers = {cls.label: cls.paper_column for cls in ALGORITHMS.values() if getattr(cls, "paper_column", "")}
    return peers.get(label, label)


def paper_ppo(env_id: str) -> float | None:
    """The paper's Table 1 figure for PPO on this task (the reference scores are normalised by)."""
    value = PAPER_TABLE1.get(env_id, {}).get("PPO")
    return float(value) if value else None


def find_runs(paths: list[Path]) -> list[Path]:
    """The run folders in ``paths``: each path itself if it is one, else every run folder below it."""
    found: list[Path] = []
    for path in paths:
        found += [path] if RunPaths(path).eval.is_file() else runs_below(path, lambda p: p.eval)
    return [p for p in dict.fromkeys(found) if RunPaths(p).config.is_file() and len(read_eval(p)[0])]


def _steps(n: int) -> str:
    """A schedule to two significant digits: ``1M`` for 1,000,000 steps or one read off the lr as 488 x 2,048 =
    999,424, ``0.25M``, ``0.15M`` for 150,000 recorded or 73 x 2,048 read off the lr; small ones exact."""
    return f"{n / 1e6:.2g}M" if n >= 100_000 else f"{n:,}"


def _settings_note(run: Path) -> str:
    """What a run changed from its algorithm's defaults (learning-neutral settings aside), and its
    learning-rate schedule where that is not the paper's budget for the task (1M for other tasks)."""
    config = json.loads(RunPaths(run).config.read_text())
    algo = config["algo"]
    settings = config["settings"]
    defaults = ALGORITHMS[algo]().to_dict() if algo in ALGORITHMS else settings
    shown_elsewhere = {"env_kwargs"} | ({"batch_eps"} if algo == "ppo-amber" else set())  # in run_label
    changed = [f"{k}={settings[k]}" for k in differing_settings(settings, defaults,
                                                               frozenset({"eval_interval"} | shown_elsewhere))]
    schedule = _schedule(run, config)
    if schedule != PAPER_TASKS.get(config["env_id"], 1_000_000):
        changed.append(f"schedule {_steps(schedule)}")
    return "; ".join(changed)


def _is_budget(schedule: int, config: dict) -> bool:
    """Whether a schedule anneals as the task's budget does (the paper's; 1M for other tasks): the same
    number of iterations, K = schedule // samples."""
    samples = config["settings"].get("n_steps", 2048) * config["settings"].get("num_envs", 1)
    return schedule // samples == PAPER_TASKS.get(config["env_id"], 1_000_000) // samples


def schedule_of(run: Path) -> int:
    """The steps a run's learning rate anneals over: recorded, read off its lr, or the task's budget (for a
    run that recorded none, or whose schedule anneals as the budget does)."""
    return _schedule(run, json.loads(RunPaths(run).config.read_text()))


def _schedule(run: Path, config: dict) -> int:
    schedule = config.get("schedule_timesteps") or _schedule_from_lr(run, config)
    budget = PAPER_TASKS.get(config["env_id"], 1_000_000)
    return int(schedule) if schedule and not _is_budget(int(schedule), config) else budget


def schedule_label(run: Path) -> str:
    """A run's schedule spelt as in its settings note: "10M", "0.3M"."""
    return _steps(schedule_of(run))


def _schedule_from_lr(run: Path, config: dict) -> int | None:
    """The schedule of a run folder from before config.json recorded it: ``lr_1 = lr (1 - 1/K)`` gives K."""
    s = config["settings"]
    rows = read_rows(RunPaths(run).metrics)[:2]
    if len(rows) < 2 or not rows[1].get("lr") or "lr" not in s:  # no second row, or not our lr schedule (a peer)
        return None
    if not s.get("lr_min", 1e-4) < float(rows[1]["lr"]) < s["lr"]:
        return None  # its lr at the floor already: K cannot be read off it
    iterations = round(1.0 / (1.0 - float(rows[1]["lr"]) / s["lr"]))
    return iterations * s["n_steps"] * s["num_envs"]


def run_seed(run: Path) -> int:
    """The seed a run folder's config.json records."""
    return json.loads(RunPaths(run).config.read_text())["settings"]["seed"]


_SAID: set[str] = set()  # the warnings already given in this process: a report groups the same runs many times


def _warn_once(message: str) -> None:
    if message not in _SAID:
        _SAID.add(message)
        warnings.warn(message, UserWarning, stacklevel=3)


def group_by_settings(runs: list[Path]) -> dict[tuple[str, str], list[Path]]:
    """Seeds together: one task, algorithm and settings (and learning-rate schedule) per group."""
    groups: dict[tuple[str, str], list[Path]] = {}
    for (env, label), members in group_runs(runs).items():
        for run in members:
            note = _settings_note(run)
            groups.setdefault((env, f"{label} ({note})" if note else label), []).append(run)
    for key, members in groups.items():  # a seed run again (another commit, the same trajectory) counts once
        runs_of: dict[int, list[tuple[float, Path]]] = {}  # each seed's runs and the steps they reached
        for run in members:
            steps = read_eval(run)[0]
            runs_of.setdefault(run_seed(run), []).append((float(steps[-1]) if len(steps) else 0.0, run))
        kept: list[Path] = []
        for seed, repeats in runs_of.items():
            longest = max(repeats, key=lambda reached_run: reached_run[0])[1]  # max keeps the first on a tie
            kept.append(longest)
            if len(repeats) > 1:
                others = ", ".join(str(r) for _, r in repeats if r != longest)
                _warn_once(f"{key[0]} {key[1]}, seed {seed}: {len(repeats)} runs of it, counted once: the "
                           f"longest (the first on a tie), {longest} (left out: {others})")
        groups[key] = sorted(kept)
    return groups
