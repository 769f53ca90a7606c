"""The run folder: where its files are (``RunPaths``); writing config.json, metrics.csv, eval.csv, TensorBoard;
reading the CSVs' whole rows back (``read_rows``)."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import platform
import subprocess
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from discrl.version import __version__

__all__ = [
    "write_error", "RunPaths", "RunLogger", "METRIC_COLUMNS", "read_rows", "last_step",
    "EVAL_COLUMNS", "TIMING_COLUMNS", "environment_versions", "runs_below",
]


@dataclass(frozen=True)
class RunPaths:
    """The files of one run folder: the one place their names are spelled. ``RunPaths(Path(folder))``."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / "config.json"

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.csv"

    @property
    def eval(self) -> Path:
        return self.root / "eval.csv"

    @property
    def tensorboard(self) -> Path:
        return self.root / "tb"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def latest(self) -> Path:
        """The checkpoint to resume from, written every ``checkpoint_interval`` iterations and at the end."""
        return self.checkpoints / "latest.pt"

    @property
    def previous(self) -> Path:
        """The ``latest.pt`` before the newest one, kept in case that one is damaged."""
        return self.checkpoints / "previous.pt"

    @property
    def resumable(self) -> tuple[Path, Path]:
        """The checkpoints a resume may start from, in the order to try them."""
        return self.latest, self.previous

    def has_checkpoint(self) -> bool:
        return any(p.is_file() for p in self.resumable)

    @property
    def final(self) -> Path:
        """The checkpoint written when a ``learn`` call ends."""
        return self.checkpoints / "final.pt"

    @property
    def error(self) -> Path:
        """What ended a run that failed: its step, the error and the traceback."""
        return self.root / "error.txt"

    @property
    def tracking(self) -> Path:
        """The experiment trackers' runs this run logs to (``--track``): each one's id, for a resume."""
        return self.root / "tracking.json"

    @property
    def lock(self) -> Path:
        """Held by the model that trains in the folder and the ``discrl train`` around it (``locks.FolderLock``)."""
        return self.root / ".lock"

    def holds_nothing(self) -> bool:
        """The folder is missing, empty, or holds only the lock file of a run that never wrote a file."""
        return not self.root.exists() or all(p == self.lock for p in self.root.iterdir())

    @property
    def sweep_log(self) -> Path:
        """A sweep's log of this run's processes, beside the folder."""
        return self.root.with_name(self.root.name + ".log")



# One row per iteration (SPEC section 6), in this order.
METRIC_COLUMNS: tuple[str, ...] = (
    "iteration",
    "global_step",
    "wall_time",
    "steps_per_second",
    "lr",
    "alpha_is",
    "j_is",
    "j_kl",
    "kl",
    "entropy",
    "policy_loss",
    "value_loss",
    "explained_variance",
    "rho_dev",
    "rho_dev_dim",
    "vanish_frac",
    "clip_dim_frac",
    "batches_used",
    "rho_dev_dim_age0",
    "rho_dev_dim_age1",
    "rho_dev_dim_age2",
    "rho_dev_dim_age3",
    "rho_dev_dim_age0_update",
    "rho_dev_dim_age1_update",
    "rho_dev_dim_age2_update",
    "rho_dev_dim_age3_update",
    "train_return",
    "train_episodes",
    "eval_return",
    "eval_steps",
    "time_sample",
    "time_prepare",
    "time_update",
    "time_eval",
    "time_eval_wait",
)
EVAL_COLUMNS: tuple[str, ...] = ("global_step", "iteration", "eval_return", "episode_returns")
# Columns that measure the clock; everything else is a function of the seed.
TIMING_COLUMNS: frozenset[str] = frozenset(
    {"wall_time", "steps_per_second", "time_sample", "time_prepare", "time_update", "time_eval", "time_eval_wait"}
)


def runs_below(folder: Path, holds: Callable[[RunPaths], Path]) -> list[Path]:
    """The folders at or below ``folder`` whose run file ``holds`` (e.g. ``lambda p: p.eval``) exists,
    sorted, outside hidden folders (a virtual environment's, a tool's cache)."""
    name = holds(RunPaths(folder)).relative_to(folder)
    return sorted({p.parent for p in folder.rglob(str(name))
                   if not any(part.startswith(".") for part in p.relative_to(folder).parts)})


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5, check=False
        )
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def write_error(paths: RunPaths, step: int, iteration: int, exc: BaseException) -> None:
    """Append to ``error.txt`` the time, step, error and traceback of a run that failed, for a run left unattended."""
    import time
    import traceback

    lines = traceback.format_exception(type(exc), exc, exc.__traceback__)
    head = f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')} at step {step} (iteration {iteration}): "
    with contextlib.suppress(OSError), paths.error.open("a") as f:
        f.write(head + f"{type(exc).__name__}: {exc}\n" + "".join(lines) + "\n")


# Distributions whose builds can move a run's numbers: the simulators (MuJoCo, Box2D), NumPy (the
# evaluator's forward pass) and the peers' SB3; None where one is not installed. Read from the installed
# metadata, so that writing config.json imports none of them.
RECORDED_DISTRIBUTIONS = {"mujoco": "mujoco", "numpy": "numpy", "box2d": "Box2D",
                          "stable_baselines3": "stable-baselines3", "sb3_contrib": "sb3-contrib"}


def _distribution_version(name: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return None


def environment_versions() -> dict[str, Any]:
    """Versions of the package and of what it runs on, for config.json; with the CPU instruction set torch's
    kernels use, since runs are bit-identical only on the same kernels (AVX2 and AVX512 differ)."""
    import gymnasium
    import torch

    return {
        "discrl": __version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        **{key: _distribution_version(name) for key, name in RECORDED_DISTRIBUTIONS.items()},
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "git_commit": _git_commit(),
    }


def _format(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _parse(text: str) -> tuple[list[str] | None, list[dict[str, str]], bool]:
    """A CSV file's header and its whole rows, and whether any row was dropped: a row written in part
    (after the last newline: a crash, or a writer not done with it) or with a field missing or extra."""
    ended = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(ended, newline=""))
    rows = list(reader)
    whole = [r for r in rows if None not in r and None not in r.values()]
    return reader.fieldnames, whole, len(ended) < len(text) or len(whole) < len(rows)


def _number(text: str | None) -> bool:
    try:
        return math.isfinite(float(text)) if text else False
    except ValueError:
        return False


def read_rows(path: Path, numbers: tuple[str, ...] = ()) -> list[dict[str, str]]:
    """The whole rows of a run folder's CSV (metrics.csv, eval.csv), in order; a row written in part
    is left out, and so is one whose ``numbers`` columns are empty or not finite numbers. A missing
    file has no rows. The one rule by which every reader of a run, running or crashed, takes its rows."""
    try:
        text = path.read_text(encoding="utf-8-sig")  # a file saved again by a spreadsheet may start with a BOM
    except FileNotFoundError:
        return []
    return [r for r in _parse(text)[1] if all(_number(r.get(c)) for c in numbers)]


def last_step(path: Path) -> int:
    """The ``global_step`` of a CSV's last whole row (0 without one): how far a run has got."""
    rows = read_rows(path, ("global_step",))
    return int(float(rows[-1]["global_step"])) if rows else 0


START_OVER_NEEDS = ("algo", "env_id", "settings", "schedule_timesteps")


def config_to_start_over(paths: RunPaths) -> dict[str, Any]:
    """The config.json of a run stopped before its first checkpoint, from which ``--resume`` trains it
    again (from the same seed that repeats its rows); ``ValueError`` says why a folder is not one: it
    has a checkpoint or a ``final.pt`` (it ended), no readable config.json with what a start needs, or
    rows past the iteration of its first checkpoint (its checkpoints were lost, not yet written)."""
    if paths.has_checkpoint():
        raise ValueError(f"{paths.root} has a checkpoint: it is resumed from it, not started over")
    if paths.final.is_file():
        raise ValueError(f"it has {paths.final.relative_to(paths.root)} but no {paths.latest.relative_to(paths.root)} "
                         f"to resume from: it ended; another --out for a new run")
    try:
        config = json.loads(paths.config.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"its config.json cannot be read ({type(exc).__name__}: {exc})") from None
    missing = [k for k in START_OVER_NEEDS if not isinstance(config, dict) or k not in config]
    if missing or not isinstance(config["settings"], dict) or not str(config["schedule_timesteps"]).isdigit():
        raise ValueError(f"its config.json lacks {', '.join(missing) or 'settings or a schedule'} (an older "
                         f"discrl's?): remove {paths.root} to start the run over")
    interval = config["settings"].get("checkpoint_interval", 50)
    rows = read_rows(paths.metrics, ("iteration",))
    last = int(float(rows[-1]["iteration"])) if rows else 0
    if last and (not interval or last > interval):
        raise ValueError(f"it has rows to iteration {last} but no checkpoint, though one was due "
                         f"{f'at iteration {interval}' if interval else 'only at the end'}: its checkpoints were "
                         f"lost; remove {paths.root} to start the run over")
    return config


def cut_after(path: Path, iteration: int) -> None:
    """Keep a CSV's rows of iterations up to ``iteration`` only (a copy of a run, to its checkpoint); a file
    without an ``iteration`` column is left as it is."""
    header = _parse(path.read_text(encoding="utf-8-sig"))[0] if path.exists() else None
    if header and "iteration" in header:
        _rewrite(path, header, iteration)


def _rewrite(path: Path, columns: tuple[str, ...] | list[str], through_iteration: int | None) -> None:
    """Give an existing CSV today's ``columns`` (new ones empty) and, with ``through_iteration``,
    only the rows of iterations up to it. A row cut short by a crash (no final newline, missing
    fields, no iteration number) is dropped; an empty file, or a header cut short, gets the header."""
    if not path.exists():
        return
    header, rows, dropped = _parse(path.read_text(encoding="utf-8-sig"))

    def kept(row: dict[str, str]) -> bool:
        number = row.get("iteration") or ""
        return number.isdigit() and (through_iteration is None or int(number) <= through_iteration)

    keep = [r for r in rows if kept(r)]
    if header == list(columns) and len(keep) == len(rows) and not dropped:
        return
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(columns), restval="", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(keep)
    os.replace(tmp, path)


class RunLogger:
    """Writes one run folder. Rows go to metrics.csv and TensorBoard as they come."""

    def __init__(
        self,
        run_dir: str | Path,
        config: dict[str, Any],
        tensorboard: bool = True,
        resume_at: tuple[int, int] | None = None,
        columns: tuple[str, ...] = METRIC_COLUMNS,
    ) -> None:
        """``resume_at=(iteration, global_step)`` of the checkpoint a run resumes from: the rows
        logged after it (by the part of the run that the checkpoint does not hold) are removed.
        ``columns``: metrics.csv's (a peer's differ from DISC's)."""
        self.columns = columns
        self.paths = RunPaths(Path(run_dir))
        self.dir = self.paths.root
        self.dir.mkdir(parents=True, exist_ok=True)
        self.paths.checkpoints.mkdir(exist_ok=True)
        self.write_config(config)
        self._metrics_path = self.paths.metrics
        self._eval_path = self.paths.eval
        through = resume_at[0] if resume_at is not None else None
        _rewrite(self._metrics_path, columns, through)
        _rewrite(self._eval_path, EVAL_COLUMNS, through)
        new = not self._metrics_path.exists()
        self._metrics = self._metrics_path.open("a", newline="")
        self._writer = csv.writer(self._metrics)
        if new:
            self._writer.writerow(columns)
        new_eval = not self._eval_path.exists()
        self._eval = self._eval_path.open("a", newline="")
        self._eval_writer = csv.writer(self._eval)
        if new_eval:
            self._eval_writer.writerow(EVAL_COLUMNS)
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            # on resume, TensorBoard hides the events past the checkpoint's step
            purge = resume_at[1] + 1 if resume_at is not None else None
            self._tb = SummaryWriter(log_dir=str(self.paths.tensorboard), purge_step=purge)

    def write_config(self, config: dict[str, Any]) -> None:
        tmp = self.paths.config.with_name("config.json.tmp")  # a kill during the write keeps the old file
        tmp.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, self.paths.config)

    def log(self, row: dict[str, Any], episode_returns: list[float] | None = None) -> None:
        self._writer.writerow([_format(row.get(c)) for c in self.columns])
        self._metrics.flush()
        if episode_returns is not None:
            self._eval_writer.writerow(
                [row["global_step"], row["iteration"], _format(row["eval_return"]),
                 " ".join(f"{r:.3f}" for r in episode_returns)]
            )
            self._eval.flush()
        if self._tb is not None:
            step = int(row["global_step"])
            for key, value in row.items():
                if key in ("iteration", "global_step") or value is None:
                    continue
                if isinstance(value, (int, float)) and not (isinstance(value, float) and math.isnan(value)):
                    self._tb.add_scalar(f"discrl/{key}", value, step)

    def close(self) -> None:
        self._metrics.close()
        self._eval.close()
        if self._tb is not None:
            self._tb.close()
