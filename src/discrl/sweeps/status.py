"""``discrl status``: where each run folder stands, for runs left to themselves for hours.

Per run: whether it is running (a process on this machine holds its lock), done, stopped with a
checkpoint to resume from, or failed; its steps against its target; its recent speed and, while it
runs, when it should reach the target at that speed; its last and best evaluations; and how long ago
it wrote its last row. Read from the folder's files alone (no torch, no checkpoint opened), so it
answers at once beside the runs, and it never takes a lock (a probe could refuse a starting run).
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from discrl.common.locks import process_alive
from discrl.sweeps.manifest import refused_by_an_old_sweep
from discrl.training.run_folder import RunPaths, read_rows, runs_below

__all__ = ["RunStatus", "run_status", "find_run_folders", "status_markdown", "status_json"]

RECENT_ROWS = 20  # the speed is measured over the last rows, so a resumed run's earlier pace does not count


@dataclass(frozen=True)
class RunStatus:
    run: Path
    algo: str
    env_id: str
    state: str  # running, done, stopped, failed, not started, or "held on HOST" (another machine's lock)
    steps: int
    target: int | None
    steps_per_second: float | None  # over the last RECENT_ROWS rows, by the run's own clock
    last_eval: float | None
    best_eval: float | None
    last_row_age_s: float | None

    @property
    def eta_s(self) -> float | None:
        """Seconds to the target at the recent speed, while the run is running."""
        if self.state != "running" or not self.steps_per_second or self.target is None:
            return None
        return max(self.target - self.steps, 0) / self.steps_per_second


def find_run_folders(paths: list[Path]) -> list[Path]:
    """Each path that is a run folder (it has a config.json), else every run folder below it: one that
    ``discrl train`` made (it has ``checkpoints/``, which copies of a run's CSVs lack), outside hidden
    folders and virtual environments."""
    found: list[Path] = []
    for path in paths:
        if RunPaths(path).config.is_file():
            found.append(path)
        elif path.is_dir():
            found += [r for r in runs_below(path, lambda p: p.metrics)
                      if RunPaths(r).config.is_file() and RunPaths(r).checkpoints.is_dir()]
    return list(dict.fromkeys(found))


def _holder(lock: Path) -> tuple[int, str] | None:
    """(pid, host) from a lock file's ``pid N on HOST since ...`` line, None without one."""
    try:
        words = lock.read_text().split()
    except OSError:
        return None
    if len(words) >= 4 and words[0] == "pid" and words[1].isdigit() and words[2] == "on":
        return int(words[1]), words[3]
    return None


def _held(lock: Path, table: str | None = None) -> bool | None:
    """Whether a process on this machine holds ``lock``, from ``table`` (Linux's /proc/locks, read without
    taking a lock); None where that cannot be told.

    A line ``N: FLOCK ADVISORY WRITE PID MAJ:MIN:INODE 0 EOF`` names the file by device and inode. On btrfs
    (a device per subvolume) and on some overlay file systems that device is not the one ``stat`` gives,
    so a line with the file's inode counts too when its pid is the one the lock file names.
    """
    try:
        stat = lock.stat()
        table = Path("/proc/locks").read_text() if table is None else table
    except OSError:
        return None
    device = f"{os.major(stat.st_dev):02x}:{os.minor(stat.st_dev):02x}"
    holder = _holder(lock)
    named_pid = str(holder[0]) if holder is not None and holder[1] == socket.gethostname() else None
    for line in table.splitlines():
        fields = line.split()
        if "FLOCK" not in fields or fields.index("FLOCK") + 4 >= len(fields):
            continue
        at = fields.index("FLOCK")
        pid, (dev, _, ino) = fields[at + 3], fields[at + 4].rpartition(":")
        if ino == str(stat.st_ino) and (dev == device or pid == named_pid):
            return True
    return False


def _sweep_target(run: Path) -> int | None:
    """The target the sweep that made the run gave it (``--stop-after`` included), if a sweep did and
    did not refuse to go on with it (a refused sweep's target is not the run's)."""
    try:
        entry = json.loads((run.parent / "sweep.json").read_text())["runs"][run.name]
        if entry.get("state") == "refused" or refused_by_an_old_sweep(entry):
            return None
        return int(entry["target"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def run_status(run: Path, now: float | None = None) -> RunStatus:
    """The status of one run folder; a folder whose config.json cannot be read is "unreadable"."""
    run = run.resolve()  # its name, for sweep.json, also when given as "."
    paths = RunPaths(run)
    try:
        config = json.loads(paths.config.read_text())
    except (OSError, ValueError) as exc:
        return RunStatus(run, "?", "?", f"unreadable ({type(exc).__name__})", 0, None, None, None, None, None)
    rows = read_rows(paths.metrics, ("global_step", "wall_time"))
    evals = [float(r["eval_return"]) for r in read_rows(paths.eval, ("global_step", "eval_return"))]
    steps = int(float(rows[-1]["global_step"])) if rows else 0
    # where the sweep, or train's --stop-after (config.json's target; older folders have none), stops it
    target = _sweep_target(run) or config.get("target_timesteps") or config.get("schedule_timesteps")
    # a peer (SB3's learn) stops at its target exactly (ours overshoot to a whole iteration); one made
    # before the final partial row existed has no row for the steps after its last whole row: done at that row, as one
    # with the row
    n_steps = config.get("settings", {}).get("n_steps") or (rows[0]["global_step"] if rows else 0)
    spacing = int(float(n_steps)) if str(config.get("algo", "")).startswith("sb3-") else 0
    last_row_due = target - target % spacing if target and spacing else target
    holder = _holder(paths.lock)
    held = _held(paths.lock) if paths.lock.is_file() else False
    if held is None:  # no /proc/locks: the pid the lock names, if it is of this machine
        held = holder is not None and holder[1] == socket.gethostname() and process_alive(holder[0])
    error_after_rows = paths.error.is_file() and (
        not paths.metrics.is_file() or paths.error.stat().st_mtime >= paths.metrics.stat().st_mtime)

    if held:
        state = "running"
    elif error_after_rows:  # an error.txt older than the last row is from before a resume
        state = "failed"
    elif target and steps >= last_row_due or target is None and paths.final.is_file():
        state = "done"
    elif holder is not None and holder[1] != socket.gethostname():
        state = f"held on {holder[1]}"  # its lock cannot be asked from here; the row's age tells
    elif paths.has_checkpoint() or paths.final.is_file():
        state = "stopped"
    else:
        state = "not started" if not rows else "stopped (no checkpoint)"

    speed = None
    recent = rows[-RECENT_ROWS - 1:]
    if len(recent) >= 2:
        seconds = float(recent[-1]["wall_time"]) - float(recent[0]["wall_time"])
        done = float(recent[-1]["global_step"]) - float(recent[0]["global_step"])
        speed = done / seconds if seconds > 0 else None
    age = (now if now is not None else time.time()) - paths.metrics.stat().st_mtime if rows else None
    return RunStatus(run, config.get("algo", "?"), config.get("env_id", "?"), state, steps,
                     int(target) if target else None, speed, evals[-1] if evals else None,
                     max(evals) if evals else None, age)


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "—"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _number(value: float | None, fmt: str) -> str:
    return "—" if value is None else format(value, fmt)


def status_markdown(statuses: list[RunStatus]) -> str:
    lines = ["| run | state | steps | steps/s (recent) | to the target | last evaluation | best evaluation | "
             "last row |", "|---|---|---|---|---|---|---|---|"]
    for s in statuses:
        of = f" of {s.target:,} ({min(100 * s.steps // s.target, 100)}%)" if s.target else ""
        lines.append(f"| {s.run} | {s.state} | {s.steps:,}{of} | {_number(s.steps_per_second, ',.0f')} | "
                     f"{_duration(s.eta_s)} | {_number(s.last_eval, '.1f')} | {_number(s.best_eval, '.1f')} | "
                     f"{_duration(s.last_row_age_s)}{' ago' if s.last_row_age_s is not None else ''} |")
    return "\n".join(lines)


def status_json(statuses: list[RunStatus]) -> str:
    """The same statuses as a JSON list of objects, one per run, for scripts: every field of ``RunStatus``
    and ``eta_s``, the run as a string; a missing figure is null."""
    return json.dumps([{**asdict(s), "run": str(s.run), "eta_s": s.eta_s} for s in statuses], indent=1)
