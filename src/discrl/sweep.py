"""Many runs, a few at a time: every (algorithm, task, seed) as one ``discrl train`` process.

Run again with the same arguments, a sweep goes on where it stopped: a run that reached its
target is skipped, one with ``checkpoints/latest.pt`` is resumed, the rest start. A SIGINT or
SIGTERM to the sweep (Ctrl-C, ``kill PID``) is passed on to every run, which stops after its
current iteration with a checkpoint; the sweep starts nothing more, waits for them and exits 130
or 143. A second signal is passed on too: the runs stop at once.
"""

from __future__ import annotations

import contextlib
import csv
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from discrl.checkpoint import CheckpointError, first_good_checkpoint
from discrl.envs import PAPER_TASKS
from discrl.run_folder import RunPaths
from discrl.signals import SignalScope

__all__ = ["Job", "plan", "command", "run_sweep", "SweepError"]

DEFAULT_BUDGET = 1_000_000  # for a task that is not one of the paper's


class SweepError(Exception):
    """A job that cannot be run as asked; the message says why and what to do."""


@dataclass(frozen=True)
class Job:
    algo: str
    env_id: str
    seed: int
    timesteps: int  # the schedule (--timesteps)
    target: int  # where this sweep stops it (--stop-after, or the schedule)
    run_dir: Path

    @property
    def name(self) -> str:
        return self.run_dir.name


def plan(
    algos: Sequence[str], envs: Sequence[str], seeds: Sequence[int], out: Path,
    timesteps: int | None = None, stop_after: int | None = None,
) -> list[Job]:
    """One job per (task, algorithm, seed), repeats dropped; budgets default to the paper's (Table 1)."""
    jobs = []
    for env_id in dict.fromkeys(envs):
        budget = timesteps or PAPER_TASKS.get(env_id, DEFAULT_BUDGET)
        target = min(stop_after, budget) if stop_after else budget
        for algo in dict.fromkeys(algos):
            for seed in dict.fromkeys(seeds):
                jobs.append(Job(algo, env_id, seed, budget, target, out / f"{algo}_{env_id}_s{seed}"))
    return jobs


def steps_done(run_dir: Path) -> int:
    """The global step of the last whole row in ``metrics.csv`` (0 if none)."""
    path = RunPaths(run_dir).metrics
    if not path.is_file():
        return 0
    with path.open() as f:
        rows = [r for r in csv.DictReader(f) if (r.get("global_step") or "").isdigit()]
    return int(rows[-1]["global_step"]) if rows else 0


def _checkpoint(paths: RunPaths) -> dict:
    try:
        _, state, _ = first_good_checkpoint(paths.resumable)
    except CheckpointError as exc:
        raise SweepError(f"{paths.root.name}: {exc}") from None
    return state


def _settings_differ(job: Job, state: dict, overrides: Sequence[str]) -> list[str]:
    """The settings in which the run's checkpoint differs from what this sweep would start it with."""
    from discrl.algorithms import settings_class
    from discrl.config import differing_settings, parse_overrides

    cls = settings_class(job.algo)
    return differing_settings(state["settings"], cls(**parse_overrides(list(overrides), cls)).to_dict())


def command(job: Job, overrides: Sequence[str], threads: int) -> list[str] | None:
    """The ``discrl train`` command that brings ``job`` to its target, ``None`` if it is there.

    Raises ``SweepError`` for a folder that cannot be continued as asked.
    """
    base = [sys.executable, "-m", "discrl.cli", "train", "--no-progress"]
    paths = RunPaths(job.run_dir)
    if paths.has_checkpoint():
        state = _checkpoint(paths)
        schedule = int(state.get("schedule_timesteps", state["target_timesteps"]))
        if schedule != job.timesteps:
            raise SweepError(f"{job.name} runs on a schedule of {schedule:,} steps, not {job.timesteps:,}: "
                             f"give --timesteps {schedule} or another --out")
        differ = _settings_differ(job, state, overrides)
        if differ:
            raise SweepError(f"{job.name} was started with other settings ({', '.join(differ)}): give the same "
                             f"--set as when it started, or another --out")
        if int(state["num_timesteps"]) >= job.target:  # the checkpoint, not metrics.csv: rows come before it
            return None
        return [*base, "--resume", str(job.run_dir), "--stop-after", str(job.target)]
    if job.run_dir.exists() and any(job.run_dir.iterdir()):
        if steps_done(job.run_dir):
            name = paths.latest.relative_to(job.run_dir)
            raise SweepError(f"{job.name} has rows but no {name} (ended before its first checkpoint?): "
                             f"remove {job.run_dir} to start it over")
        raise SweepError(f"{job.run_dir} is not empty and holds no run: remove it to start the run")
    args = [*base, "--algo", job.algo, "--env", job.env_id, "--seed", str(job.seed), "--timesteps",
            str(job.timesteps), "--threads", str(threads), "--out", str(job.run_dir)]
    if job.target < job.timesteps:
        args += ["--stop-after", str(job.target)]
    for item in overrides:
        args += ["--set", item]
    return args


class _Runs(SignalScope):
    """The running ``discrl train`` processes, in sessions of their own: signals reach them through us only."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._procs: set[subprocess.Popen] = set()
        self._lock = threading.Lock()

    def _handle(self, signum: int, frame: object) -> None:
        first = self.signum is None
        self.signum = signum
        with self._lock:
            for proc in self._procs:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signum)
        what = "waiting for the runs to checkpoint" if first else "passed on: the runs stop at once"
        sys.stdout.write(f"sweep: {signal.Signals(signum).name}: {what}\n")
        sys.stdout.flush()

    @contextlib.contextmanager
    def start(self, args: list[str], log: object) -> Iterator[subprocess.Popen | None]:
        """A started process (``None`` once a signal came), tracked while the block runs."""
        with self._lock:
            if self.signum is not None:
                yield None
                return
            proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            self._procs.add(proc)
        try:
            yield proc
        finally:
            with self._lock:
                self._procs.discard(proc)


def _lock_folder(out: Path) -> object:
    """Hold ``OUT/.sweep.lock`` (POSIX), so that two sweeps never write one run folder."""
    out.mkdir(parents=True, exist_ok=True)
    handle = (out / ".sweep.lock").open("w")
    try:
        import fcntl
    except ImportError:  # Windows: no lock
        return handle
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        raise SweepError(f"another sweep is running in {out}") from None
    return handle


def run_sweep(jobs: Sequence[Job], overrides: Sequence[str], parallel: int, threads: int, out: Path) -> int:
    """Run the jobs ``parallel`` at a time, each logging to ``RUN.log`` beside its folder; the exit status."""
    lock = _lock_folder(out)
    failed: list[str] = []
    said = threading.Lock()

    def say(message: str) -> None:
        with said:
            print(message, flush=True)

    with _Runs() as runs:

        def run(job: Job) -> None:
            if runs.signum is not None:
                return
            try:
                args = command(job, overrides, threads)
            except SweepError as exc:
                say(f"FAILED   {exc}")
                failed.append(job.name)
                return
            if args is None:
                say(f"done     {job.name} (at {steps_done(job.run_dir):,} steps)")
                return
            verb = "resume  " if "--resume" in args else "start   "
            started = time.monotonic()
            with RunPaths(job.run_dir).sweep_log.open("a") as log, runs.start(args, log) as proc:
                if proc is None:
                    return
                say(f"{verb} {job.name} -> {job.target:,} steps")
                code = proc.wait()
            minutes = (time.monotonic() - started) / 60
            if code == 0:
                say(f"finished {job.name} in {minutes:.1f} min")
            elif runs.signum is not None:  # also a run that the signal met while it was starting
                say(f"stopped  {job.name} after {minutes:.1f} min at {steps_done(job.run_dir):,} steps")
            else:
                say(f"FAILED   {job.name} (exit {code}; see {job.name}.log)")
                failed.append(job.name)

        with ThreadPoolExecutor(max_workers=parallel) as pool:
            list(pool.map(run, jobs))
    lock.close()
    if failed:
        print(f"sweep: {len(failed)} of {len(jobs)} failed: {', '.join(failed)}")
    if runs.signum is not None:
        print("sweep: stopped; the same command goes on from the checkpoints")
        return 128 + runs.signum
    return 1 if failed else 0
