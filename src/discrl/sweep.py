"""Many runs, a few at a time: every (algorithm, task, seed) as one ``discrl train`` process.

Run again with the same arguments, a sweep goes on where it stopped: a run that reached its
target is skipped, one with ``checkpoints/latest.pt`` is resumed, the rest start. Ctrl-C (or a
SIGTERM to the process group) reaches every run, which stops after its current iteration with a
checkpoint; the sweep starts nothing more, waits for them and exits 130 or 143.
"""

from __future__ import annotations

import csv
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from discrl.envs import PAPER_TASKS

__all__ = ["Job", "plan", "run_sweep"]

DEFAULT_BUDGET = 1_000_000  # for a task that is not one of the paper's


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
    """One job per (algorithm, task, seed), in that order; budgets default to the paper's (Table 1)."""
    jobs = []
    for env_id in envs:
        budget = timesteps or PAPER_TASKS.get(env_id, DEFAULT_BUDGET)
        for algo in algos:
            for seed in seeds:
                target = min(stop_after, budget) if stop_after else budget
                jobs.append(Job(algo, env_id, seed, budget, target, out / f"{algo}_{env_id}_s{seed}"))
    return jobs


def steps_done(run_dir: Path) -> int:
    """The global step of the last row in ``metrics.csv`` (0 if none)."""
    path = run_dir / "metrics.csv"
    if not path.is_file():
        return 0
    with path.open() as f:
        rows = [r for r in csv.DictReader(f) if (r.get("global_step") or "").isdigit()]
    return int(rows[-1]["global_step"]) if rows else 0


def command(job: Job, overrides: Sequence[str], threads: int) -> list[str] | None:
    """The ``discrl train`` command that brings ``job`` to its target, or ``None`` if it is there."""
    base = [sys.executable, "-m", "discrl.cli", "train", "--no-progress"]
    if (job.run_dir / "checkpoints" / "latest.pt").is_file():
        if steps_done(job.run_dir) >= job.target:
            return None
        return [*base, "--resume", str(job.run_dir), "--stop-after", str(job.target)]
    args = [*base, "--algo", job.algo, "--env", job.env_id, "--seed", str(job.seed), "--timesteps",
            str(job.timesteps), "--threads", str(threads), "--out", str(job.run_dir)]
    if job.target < job.timesteps:
        args += ["--stop-after", str(job.target)]
    for item in overrides:
        args += ["--set", item]
    return args


class _Stop:
    """The first SIGINT/SIGTERM: start no more jobs (the runs, in the same process group, got it too)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> _Stop:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)  # type: ignore[arg-type]

    def _handle(self, signum: int, frame: object) -> None:
        if self.signum is None:
            self.signum = signum
            print(f"sweep: {signal.Signals(signum).name}: waiting for the running jobs to checkpoint", flush=True)


def run_sweep(jobs: Sequence[Job], overrides: Sequence[str], parallel: int, threads: int) -> int:
    """Run the jobs ``parallel`` at a time, each logging to ``RUN.log`` beside its folder; exit status."""
    failed: list[str] = []
    lock = threading.Lock()

    def say(message: str) -> None:
        with lock:
            print(message, flush=True)

    with _Stop() as stop:

        def run(job: Job) -> None:
            if stop.signum is not None:
                return
            args = command(job, overrides, threads)
            if args is None:
                say(f"done     {job.name} (at {steps_done(job.run_dir):,} steps)")
                return
            job.run_dir.parent.mkdir(parents=True, exist_ok=True)
            verb = "resume  " if "--resume" in args else "start   "
            say(f"{verb} {job.name} -> {job.target:,} steps")
            started = time.monotonic()
            with job.run_dir.with_name(job.name + ".log").open("a") as log:
                code = subprocess.run(args, stdout=log, stderr=subprocess.STDOUT).returncode
            minutes = (time.monotonic() - started) / 60
            if code == 0:
                say(f"finished {job.name} in {minutes:.1f} min")
            elif stop.signum is not None and code in (130, 143):
                say(f"stopped  {job.name} after {minutes:.1f} min at {steps_done(job.run_dir):,} steps")
            else:
                say(f"FAILED   {job.name} (exit {code}; see {job.name}.log)")
                with lock:
                    failed.append(job.name)

        with ThreadPoolExecutor(max_workers=parallel) as pool:
            list(pool.map(run, jobs))
    if stop.signum is not None:
        print("sweep: stopped; the same command goes on from the checkpoints")
        return 128 + stop.signum
    if failed:
        print(f"sweep: {len(failed)} of {len(jobs)} failed: {', '.join(failed)}")
        return 1
    return 0
