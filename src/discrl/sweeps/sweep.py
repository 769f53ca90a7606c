"""Many runs, a few at a time: every (algorithm, task, seed) as one ``discrl train`` process.

Run again with the same arguments, a sweep goes on where it stopped: a run that reached its
target is skipped, one with ``checkpoints/latest.pt`` is resumed, the rest start. A SIGINT or
SIGTERM to the sweep (Ctrl-C, ``kill PID``) is passed on to every run, which stops after its
current iteration with a checkpoint; the sweep starts nothing more, waits for them and exits 130
or 143. A second signal is passed on too: the runs stop at once.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from discrl.common.locks import EXIT_BUSY, FolderBusy, FolderLock, wait_for_lock
from discrl.common.signals import END_WITH_PARENT, SignalScope
from discrl.sweeps.manifest import EXIT_REFUSED, Manifest, refused_by_an_old_sweep
from discrl.training.checkpoint import CheckpointError, first_good_checkpoint
from discrl.training.envs import PAPER_TASKS
from discrl.training.run_folder import RunPaths, config_to_start_over, last_step

__all__ = ["Job", "Outcome", "Processes", "Report", "plan", "command", "attempt", "run_sweep", "SweepError"]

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
    trusted: bool = False  # --trust: its checkpoint may be one that holds pickles (formats before 4)
    track: tuple[str, ...] = ()  # --track: the trackers a new run logs to (a resume finds them in tracking.json)

    @property
    def name(self) -> str:
        return self.run_dir.name


def plan(
    algos: Sequence[str], envs: Sequence[str], seeds: Sequence[int], out: Path,
    timesteps: int | None = None, stop_after: int | None = None, trusted: bool = False, track: Sequence[str] = (),
) -> list[Job]:
    """One job per (task, algorithm, seed), repeats dropped; budgets default to the paper's (Table 1)."""
    jobs = []
    for env_id in dict.fromkeys(envs):
        budget = timesteps or PAPER_TASKS.get(env_id, DEFAULT_BUDGET)
        target = min(stop_after, budget) if stop_after else budget
        for algo in dict.fromkeys(algos):
            for seed in dict.fromkeys(seeds):
                task = env_id.split(":")[-1]  # a task a module registers (module:EnvId) is named by its id
                jobs.append(Job(algo, env_id, seed, budget, target, out / f"{algo}_{task}_s{seed}", trusted, (*track,)))
    return jobs


def steps_done(run_dir: Path) -> int:
    """The global step of the last whole row in ``metrics.csv`` (0 if none)."""
    return last_step(RunPaths(run_dir).metrics)


def _checkpoint(paths: RunPaths, trusted: bool = False) -> dict:
    """The counters and settings of the checkpoint a resume would start from (its tensors left unread)."""
    try:
        _, state, _ = first_good_checkpoint(paths.resumable, tensors=False, trusted=trusted)
    except CheckpointError as exc:
        raise SweepError(f"{paths.root.name}: {exc}") from None
    except Exception as exc:  # the disk, or memory, failed: this run is refused, the sweep goes on with the others
        raise SweepError(f"{paths.root.name}: its checkpoint could not be read ({type(exc).__name__}: {exc})") from None
    missing = [key for key in ("num_timesteps", "target_timesteps", "settings") if key not in state]
    if missing:
        raise SweepError(f"{paths.root.name}: its checkpoint holds no discrl run (no {', '.join(missing)})")
    return state


def _settings_differ(job: Job, state: dict, overrides: Sequence[str]) -> list[str]:
    """The settings in which the run's checkpoint differs from what this sweep would start it with."""
    from discrl.algorithms import settings_class
    from discrl.common.config import differing_settings, parse_overrides

    cls = settings_class(job.algo)
    return differing_settings(state["settings"], cls(**parse_overrides(list(overrides), cls)).to_dict())


def _same_run(job: Job, schedule: int, state: dict, overrides: Sequence[str]) -> None:
    """Raise ``SweepError`` unless the run in the folder (its checkpoint's or config.json's ``state``) is the
    job's: the same schedule and the same settings."""
    if schedule != job.timesteps:
        raise SweepError(f"{job.name} runs on a schedule of {schedule:,} steps, not {job.timesteps:,}: "
                         f"give --timesteps {schedule} or another --out")
    differ = _settings_differ(job, state, overrides)
    if differ:
        raise SweepError(f"{job.name} was started with other settings ({', '.join(differ)}): give the same "
                         f"--set as when it started, or another --out")


def command(job: Job, overrides: Sequence[str], threads: int) -> list[str] | None:
    """The ``discrl train`` command that brings ``job`` to its target, ``None`` if it is there.

    Raises ``SweepError`` for a folder that cannot be continued as asked.
    """
    base = [sys.executable, "-m", "discrl.cli", "train", "--no-progress"]
    paths = RunPaths(job.run_dir)
    resume = [*base, "--resume", str(job.run_dir), "--stop-after", str(job.target), *(["--trust"] * job.trusted)]
    if paths.has_checkpoint():
        state = _checkpoint(paths, job.trusted)
        _same_run(job, int(state.get("schedule_timesteps", state["target_timesteps"])), state, overrides)
        if int(state["num_timesteps"]) >= job.target:  # the checkpoint, not metrics.csv: rows come before it
            return None
        return resume
    if paths.config.is_file() or paths.final.is_file():  # stopped before its first checkpoint: --resume starts
        # it over from config.json, unless config_to_start_over says why not (it ended, its checkpoints were lost)
        try:
            config = config_to_start_over(paths)
        except ValueError as exc:
            raise SweepError(f"{job.name} has no checkpoint and is not started over: {exc}") from None
        _same_run(job, int(config["schedule_timesteps"]), config, overrides)
        return resume
    if not paths.holds_nothing():
        raise SweepError(f"{job.run_dir} is not empty and holds no run: remove it to start the run")
    args = [*base, "--algo", job.algo, "--env", job.env_id, "--seed", str(job.seed), "--timesteps",
            str(job.timesteps), "--threads", str(threads), "--out", str(job.run_dir)]
    if job.target < job.timesteps:
        args += ["--stop-after", str(job.target)]
    for item in overrides:
        args += ["--set", item]
    for name in job.track:
        args += ["--track", name]
    return args


@dataclass(frozen=True)
class Outcome:
    """How one attempt at a job ended: ``done`` (at its target already), ``finished``, ``stopped``
    (by a signal, with a checkpoint), ``failed`` (its process; ``error`` says why), ``refused`` (no
    process: the folder cannot be continued as asked; ``error`` says why) or ``not started``."""

    name: str
    state: str
    steps: int
    minutes: float = 0.0
    error: str | None = None


class Processes:
    """The ``discrl train`` processes an attempt starts: each in a session of its own, so that signals
    reach them only through ``forward``, and each asked to end (SIGTERM) if the thread that started it dies."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._procs: set[subprocess.Popen] = set()
        self._lock = threading.Lock()

    def forward(self, signum: int) -> bool:
        """Pass ``signum`` on to every running process; whether it was the first signal."""
        first = self.signum is None
        with self._lock:
            self.signum = signum
            for proc in self._procs:
                with contextlib.suppress(ProcessLookupError):
                    proc.send_signal(signum)
        return first

    @contextlib.contextmanager
    def start(self, args: list[str], log: IO[str]) -> Iterator[subprocess.Popen | None]:
        """A started process (``None`` once a signal came), tracked while the block runs."""
        with self._lock:
            if self.signum is not None:
                yield None
                return
            env = {**os.environ, END_WITH_PARENT: str(os.getpid())}
            proc = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, start_new_session=True, env=env)
            self._procs.add(proc)
        try:
            yield proc
        except BaseException:  # the waiting thread was interrupted: its run still stops with a checkpoint
            with contextlib.suppress(ProcessLookupError):
                proc.send_signal(signal.SIGTERM)
            proc.wait()
            raise
        finally:
            with self._lock:
                self._procs.discard(proc)


BUSY_WAIT_S = 900.0  # how long an attempt waits for an earlier one's process to let go of the run folder
BUSY_POLL_S = 2.0


def _last_line(log: Path) -> str | None:
    """The last ``discrl:`` line of a run's log: its one-line reason for stopping."""
    with contextlib.suppress(OSError), log.open("rb") as f:
        f.seek(max(0, f.seek(0, os.SEEK_END) - 8192))
        lines = [ln.strip() for ln in f.read().decode(errors="replace").splitlines()]
        said = [ln for ln in lines if ln.startswith("discrl:")]
        return said[-1] if said else next((ln for ln in reversed(lines) if ln), None)
    return None


def next_command(job: Job, overrides: Sequence[str], threads: int) -> list[str] | Outcome:
    """``command(job)``, or the outcome when no process is needed (``done``) or possible (``refused``: the
    folder cannot be continued with these arguments, which the next sweep looks at again)."""
    try:
        args = command(job, overrides, threads)
    except SweepError as exc:
        return Outcome(job.name, "refused", steps_done(job.run_dir), error=str(exc))
    return Outcome(job.name, "done", steps_done(job.run_dir)) if args is None else args


def attempt(job: Job, overrides: Sequence[str], threads: int, runs: Processes,
            on_event: Callable[[str, str], None] = lambda kind, detail: None) -> Outcome:
    """Bring ``job`` to its target with one ``discrl train`` (new or ``--resume``), wherever this runs.

    ``on_event("start" | "resume" | "waiting", detail)`` is told as the process starts. A run folder
    whose lock another process holds (an earlier attempt ending) is waited for, then looked at anew.
    """
    started = time.monotonic()
    told = waited = False
    while True:
        args = next_command(job, overrides, threads)
        if isinstance(args, Outcome):
            return args
        log_path = RunPaths(job.run_dir).sweep_log
        with log_path.open("a") as log, runs.start(args, log) as proc:
            if proc is None:
                return Outcome(job.name, "not started", steps_done(job.run_dir))
            if not told:
                on_event("resume" if "--resume" in args else "start", "")
                told = True
            code = proc.wait()
        minutes = (time.monotonic() - started) / 60
        if code == EXIT_BUSY and runs.signum is None and minutes * 60 < BUSY_WAIT_S:
            if not waited:
                on_event("waiting", _last_line(log_path) or "")
                waited = True
            _wait_for_lock(RunPaths(job.run_dir), started + BUSY_WAIT_S, runs)  # then look at the folder anew
            continue
        if code == 0:
            return Outcome(job.name, "finished", steps_done(job.run_dir), minutes)
        if runs.signum is not None:  # also a run that the signal met while it was starting
            return Outcome(job.name, "stopped", steps_done(job.run_dir), minutes)
        reason = _last_line(log_path) or "no output"
        if code == EXIT_REFUSED:  # the command, not the run, was refused: the folder and the arguments as they stand
            return Outcome(job.name, "refused", steps_done(job.run_dir), minutes, reason)
        return Outcome(job.name, "failed", steps_done(job.run_dir), minutes, f"exit {code}: {reason}")


def _wait_for_lock(paths: RunPaths, deadline: float, runs: Processes) -> None:
    """Until the run folder's lock is free (tried, not kept), the deadline passes or a signal comes."""
    lock = wait_for_lock(paths.lock, deadline, BUSY_POLL_S, give_up=lambda: runs.signum is not None)
    if lock is not None:
        lock.release()


def lock_sweep_folder(out: Path) -> FolderLock:
    """Hold ``OUT/.sweep.lock``, so that two sweeps never write one run folder."""
    try:
        return FolderLock(out / ".sweep.lock").acquire()
    except FolderBusy as exc:
        held = f" ({exc.holder})" if exc.holder else ""
        raise SweepError(f"another sweep is running in {out}{held}") from None


class Report:
    """The sweep's lines (one per start, end and refusal) and its manifest, the same for every backend."""

    def __init__(self, out: Path, backend: str) -> None:
        self.manifest = Manifest(out, backend)
        self.show_node = backend != "local"
        self.failed: list[str] = []  # a process failed by itself: left alone by later sweeps unless retried
        self.refused: list[str] = []  # not started as the folder and the arguments stand: looked at again
        self._said = threading.Lock()

    def say(self, message: str) -> None:
        with self._said:
            print(message, flush=True)

    def to_run(self, jobs: Sequence[Job], retry_failed: bool) -> list[Job]:
        """The jobs to attempt; those that failed in an earlier sweep are said and left, unless retried."""
        todo = []
        for job in jobs:
            before = self.manifest.get(job.name)
            self.manifest.add(job.name, algo=job.algo, env_id=job.env_id, seed=job.seed, target=job.target)
            if before.get("state") == "running":  # the sweep that ran it ended without a word (a crash)
                self.manifest.update(job.name, state="pending")
            if before.get("state") == "failed" and not retry_failed and not refused_by_an_old_sweep(before):
                self.say(f"FAILED   {job.name} (in an earlier sweep: {before.get('error')}; "
                         f"--retry-failed runs it again)")
                self.failed.append(job.name)
            else:
                todo.append(job)
        return todo

    def event(self, job: Job, kind: str, detail: str = "", node: str | None = None, **where: Any) -> None:
        """An attempt started its process (``start``, ``resume``) or waits for an earlier one's (``waiting``);
        ``where`` (the node's id, the worker's pid) goes to the manifest."""
        if kind == "waiting":
            self.manifest.update(job.name, state="running", node=node, **where)
            self.say(f"waiting  {job.name}: {detail}")
            return
        self.manifest.update(job.name, state="running", node=node, attempt=True, error=None, **where)
        attempts = self.manifest.get(job.name).get("attempts", 1)
        node_said = f"on {node}" if node and self.show_node else ""
        attempt_said = f"attempt {attempts}" if attempts > 1 else ""
        said = ", ".join(x for x in (attempt_said, node_said) if x)
        self.say(f"{kind:<8} {job.name} -> {job.target:,} steps" + (f" ({said})" if said else ""))

    def outcome(self, job: Job, outcome: Outcome) -> None:
        state = {"finished": "done", "not started": "pending"}.get(outcome.state, outcome.state)
        self.manifest.update(job.name, state=state, last_step=outcome.steps, error=outcome.error)
        if outcome.state == "done":
            self.say(f"done     {job.name} (at {outcome.steps:,} steps)")
        elif outcome.state == "finished":
            self.say(f"finished {job.name} in {outcome.minutes:.1f} min")
        elif outcome.state == "stopped":
            self.say(f"stopped  {job.name} after {outcome.minutes:.1f} min at {outcome.steps:,} steps")
        elif outcome.state == "failed":
            see = f"; see {job.name}.log" if (outcome.error or "").startswith("exit ") else ""
            self.say(f"FAILED   {job.name} ({outcome.error}{see})")
            self.failed.append(job.name)
        elif outcome.state == "refused":
            self.say(f"REFUSED  {job.name} ({outcome.error})")
            self.refused.append(job.name)

    def refresh_steps(self, jobs: Sequence[Job]) -> None:
        """The last step of every running run, from its metrics.csv."""
        for job in jobs:
            if self.manifest.get(job.name).get("state") == "running":
                self.manifest.update(job.name, last_step=steps_done(job.run_dir))

    def exit_status(self, total: int, signum: int | None) -> int:
        if self.failed:
            print(f"sweep: {len(self.failed)} of {total} failed: {', '.join(self.failed)}")
        if self.refused:
            print(f"sweep: {len(self.refused)} of {total} not started as they stand: {', '.join(self.refused)}")
        if signum is not None:
            print("sweep: stopped; the same command goes on from the checkpoints")
            return 128 + signum
        return 1 if self.failed or self.refused else 0


class _LocalRuns(Processes, SignalScope):
    """The local pool's processes: SIGINT and SIGTERM to the sweep are passed on to them."""

    def _handle(self, signum: int, frame: object) -> None:
        first = self.forward(signum)
        what = "waiting for the runs to checkpoint" if first else "passed on: the runs stop at once"
        sys.stdout.write(f"sweep: {signal.Signals(signum).name}: {what}\n")
        sys.stdout.flush()


REFRESH_S = 10.0  # how often the manifest's last steps are brought up to date


def run_sweep(jobs: Sequence[Job], overrides: Sequence[str], parallel: int, threads: int, out: Path,
              retry_failed: bool = False) -> int:
    """Run the jobs ``parallel`` at a time on this machine, each logging to ``RUN.log`` beside its folder;
    the exit status (0, 1 if a run failed, 128 + the signal that stopped the sweep)."""
    lock = lock_sweep_folder(out)
    report = Report(out, "local")
    todo = report.to_run(jobs, retry_failed)
    host = socket.gethostname()
    with _LocalRuns() as runs:

        def run(job: Job) -> None:
            if runs.signum is None:
                on_event = functools.partial(report.event, job, node=host)
                report.outcome(job, attempt(job, overrides, threads, runs, on_event))

        stop = threading.Event()
        ticker = threading.Thread(target=_tick, args=(stop, report, todo), daemon=True)
        ticker.start()
        with ThreadPoolExecutor(max_workers=parallel) as pool:
            list(pool.map(run, todo))
        stop.set()
    lock.release()
    return report.exit_status(len(jobs), runs.signum)


def _tick(stop: threading.Event, report: Report, jobs: Sequence[Job]) -> None:
    while not stop.wait(REFRESH_S):
        report.refresh_steps(jobs)
