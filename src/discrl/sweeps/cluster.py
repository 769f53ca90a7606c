"""``discrl sweep --backend ray``: every run one Ray task, on a local Ray instance or an existing cluster.

A task runs the same ``attempt`` as the local pool (a ``discrl train``, new or ``--resume``) in
the run folder, asking Ray for ``--threads`` CPUs and for the memory the run needs, so that Ray
neither oversubscribes cores nor kills runs for memory. A task whose worker or node dies is
retried (``--retries``); the retry resumes from the run's ``latest.pt``, and the run folder's lock
makes it wait for an earlier attempt's process that is still ending. A run that fails by itself
returns a failed outcome, which Ray does not retry. SIGINT or SIGTERM to the driver reaches every
run through ``OUT/.sweep-signals``, which the tasks watch: each stops after its iteration with a checkpoint.

``--out`` must be storage that every node sees (NFS, a parallel file system): the driver writes a
token there, and a task that does not find it is refused at once instead of training into a folder
of its own node.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from discrl.common.locks import wait_for_lock
from discrl.common.signals import SignalScope
from discrl.common.threads import usable_cores
from discrl.sweeps.ray_address import check_reachable, stderr_without
from discrl.sweeps.sweep import (
    BUSY_POLL_S,
    BUSY_WAIT_S,
    REFRESH_S,
    Job,
    Outcome,
    Processes,
    Report,
    SweepError,
    attempt,
    lock_sweep_folder,
    next_command,
    steps_done,
)
from discrl.training.run_folder import RunPaths

__all__ = ["run_sweep_ray", "memory_request", "INSTALL_RAY", "RemoteRuns", "DriverSignals", "start_ray",
           "write_token", "SWEEP_ID", "SIGNALS"]

INSTALL_RAY = 'pip install "discrl[ray]"'
SWEEP_ID = ".sweep-id"  # the driver's token in --out: proof that a node sees the same folder
SIGNALS = ".sweep-signals"  # the signals the driver passes on to the runs, one number a line
BASE_BYTES = 1 << 30  # a run's two processes (trainer and evaluator): Python, torch, the simulator, the networks
OBJECT_STORE_BYTES = 256 << 20  # a local instance's object store: tasks pass only small records
POLL_S = 1.0
EVENTS_WAIT_S = 30.0  # how long an ending task waits for its events to reach the driver's actor
# the mark of Ray's own warning line for a token the cluster does not take; the refusal's line says it again
TOKEN_REFUSED = b"InvalidAuthToken"


def memory_request(job: Job, overrides: Sequence[str]) -> int:
    """The bytes a run needs: its processes plus three copies of its replay store (the store, the
    recomputation's packed table, a checkpoint read back on resume), float32 per stored sample; for
    an off-policy peer three copies of the rows its replay buffer fills by the run's target (the
    buffer, the rows read back on resume, a margin). Checkpoints are streamed to disk: writing one
    costs no copy."""
    from discrl.algorithms import settings_class
    from discrl.common.config import parse_overrides
    from discrl.training.envs import check_env_id

    cls = settings_class(job.algo)
    settings = cls(**parse_overrides(list(overrides), cls))
    obs_dim, act_dim = check_env_id(job.env_id, settings.env_kwargs)
    if hasattr(settings, "sb3"):  # a peer: SB3's replay buffer (float64 observations, twice), filled as it trains
        from discrl.algorithms.sb3 import zoo_hyperparams

        if not settings.off_policy:
            return BASE_BYTES
        rows = min(int({**zoo_hyperparams(job.algo, job.env_id), **settings.hyperparams}.get("buffer_size",
                                                                                            1_000_000)), job.target)
        return BASE_BYTES + 3 * rows * (16 * obs_dim + 4 * act_dim + 12)
    per_sample = 4 * (obs_dim + 3 * act_dim + 3)  # observation, action, behaviour mean and log-std, reward, flags
    samples = getattr(settings, "replay_batches", 1) * settings.n_steps * settings.num_envs  # 1: a native peer
    return BASE_BYTES + 3 * per_sample * samples


class SweepEvents:
    """The Ray actor that tasks tell as their processes start (fire and forget: a task that blocked on
    Ray would lend its CPU to another task meanwhile); the driver reads what is new."""

    def __init__(self) -> None:
        self.events: list[tuple[Any, ...]] = []

    def event(self, *event: Any) -> None:
        self.events.append(event)

    def since(self, index: int) -> list[tuple[Any, ...]]:
        return self.events[index:]


class RemoteRuns(Processes):
    """On a worker: the attempt's process, sent each signal the driver wrote to ``OUT/.sweep-signals``."""

    def __init__(self, signals: Path) -> None:
        super().__init__()
        self.signals = signals
        self._seen = 0
        self._done = threading.Event()

    def poll(self) -> None:
        try:
            text = self.signals.read_text()
            sent = [int(line) for line in text[: text.rfind("\n") + 1].split()]  # whole lines only
        except (OSError, ValueError):
            return
        for signum in sent[self._seen:]:
            # SIGTERM is the same graceful stop, and the one signal a Ray worker's child surely sees
            self.forward(signal.SIGTERM if signum == signal.SIGINT else signum)
        self._seen = len(sent)

    def _watch(self) -> None:
        while not self._done.wait(POLL_S):
            self.poll()

    def __enter__(self) -> RemoteRuns:
        self.poll()  # a task that starts after a stop does not start its run
        threading.Thread(target=self._watch, daemon=True).start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()


def _start_over_if_ours(job: Job, token: str) -> None:
    """A run folder that an earlier attempt of this sweep left before its first checkpoint: emptied, so the
    retry starts the run again (all it had were the rows since the start). Anything else is left as it is."""
    paths = RunPaths(job.run_dir)
    log = paths.sweep_log
    ours = log.is_file() and f"sweep {token}:" in log.read_text(errors="replace")
    if not ours or paths.has_checkpoint() or paths.holds_nothing():
        return
    lock = wait_for_lock(paths.lock, time.monotonic() + BUSY_WAIT_S, BUSY_POLL_S)  # the earlier attempt ending
    if lock is None:
        return  # attempt() says the folder is in use
    try:
        if not paths.has_checkpoint():
            for item in job.run_dir.iterdir():
                if item != paths.lock:
                    shutil.rmtree(item) if item.is_dir() else item.unlink()
    finally:
        lock.release()


def remote_attempt(job: Job, overrides: Sequence[str], threads: int, events: Any, token: str) -> Outcome:
    """The Ray task: one attempt at ``job`` on whichever node Ray chose."""
    import ray

    node, node_id = ray.util.get_node_ip_address(), ray.get_runtime_context().get_node_id()
    out = job.run_dir.parent
    token_file = out / SWEEP_ID
    if not token_file.is_file() or token_file.read_text().strip() != token:
        return Outcome(job.name, "refused", 0, error=f"{out} on node {node} is not the driver's "
                       f"folder: --out must be storage that every node shares")
    _start_over_if_ours(job, token)
    with RunPaths(job.run_dir).sweep_log.open("a") as log:
        log.write(f"sweep {token}: attempt on node {node} ({node_id[:8]}), worker pid {os.getpid()}, "
                  f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n")

    told: list[Any] = []

    def on_event(kind: str, detail: str) -> None:  # fire and forget: the task does not wait on Ray while it runs
        told.append(events.event.remote(job.name, kind, detail, node, node_id, os.getpid()))

    with RemoteRuns(out / SIGNALS) as runs:
        try:
            return attempt(job, overrides, threads, runs, on_event)
        except KeyboardInterrupt:  # SIGINT to the worker (a terminal's Ctrl-C): its run has stopped
            return Outcome(job.name, "stopped", steps_done(job.run_dir))
        finally:  # the run is over: the events reach the actor before the driver can see the outcome
            _settle_events(ray, told)


def _settle_events(ray: Any, told: list[Any]) -> None:
    """Wait until the task's events reached the actor; never raise (a second Ctrl-C, a worker shutting
    down): the task's outcome matters more than the lines the events would have made."""
    if not told:
        return
    with contextlib.suppress(Exception, KeyboardInterrupt):
        ray.wait(told, num_returns=len(told), timeout=EVENTS_WAIT_S)


class DriverSignals(SignalScope):
    """SIGINT and SIGTERM to the driver, noted here and written to ``OUT/.sweep-signals`` by the driver's loop."""

    def __init__(self) -> None:
        self.signals: list[int] = []

    @property
    def signum(self) -> int | None:
        return self.signals[-1] if self.signals else None

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        what = "passed on: the runs stop at once" if self.signals else "waiting for the runs to checkpoint"
        self.signals.append(signum)
        os.write(1, f"sweep: {signal.Signals(signum).name}: {what}\n".encode())


def _import_ray(local: bool) -> Any:
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if local:  # a local instance (or a cluster) that listens on the loopback interface only
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise SweepError(f"--backend ray needs Ray, which is not installed: {INSTALL_RAY}") from None
    return ray


def start_ray(address: str | None) -> Any:
    """Join the cluster at ``address``, or (``None``) start a local instance sized to this machine. A cluster that
    refuses the driver's token (or its lack of one) is one line: Ray's own warning about it is left out."""
    loopback_only = address is not None and check_reachable(address)  # before Ray reads its settings
    ray = _import_ray(local=address is None or loopback_only)
    common = {"log_to_driver": False, "logging_level": "warning"}
    try:
        if address is None:
            ray.init(address="local", num_cpus=usable_cores(), object_store_memory=OBJECT_STORE_BYTES,  # not another's
                     include_dashboard=False, **common)  # cluster on this machine, which Ray would join otherwise
        else:
            with stderr_without(TOKEN_REFUSED):
                ray.init(address=address, **common)
    except (ConnectionError, ValueError, RuntimeError) as exc:  # ray.exceptions.AuthenticationError too
        raise SweepError(f"cannot start or join Ray at {address or 'a local instance'}: {exc}") from None
    return ray


def write_token(out: Path) -> str:
    """A new token in ``OUT/.sweep-id`` and no signals yet in ``OUT/.sweep-signals``: the check that --out is
    writable, and what a task reads to know it sees the driver's folder."""
    token = uuid.uuid4().hex
    try:
        (out / SIGNALS).write_text("")
        tmp = out / f"{SWEEP_ID}.tmp"
        tmp.write_text(token + "\n")
        os.replace(tmp, out / SWEEP_ID)
    except OSError as exc:
        raise SweepError(f"cannot write in {out}: {exc}") from None
    return token


def _to_start(jobs: Sequence[Job], overrides: Sequence[str], threads: int, report: Report) -> list[Job]:
    """The jobs that need a task: those at their target and those that cannot go on are said here."""
    todo = []
    for job in jobs:
        args = next_command(job, overrides, threads)
        if isinstance(args, Outcome):
            report.outcome(job, args)
        else:
            todo.append(job)
    return todo


def run_sweep_ray(
    jobs: Sequence[Job], overrides: Sequence[str], threads: int, out: Path, address: str | None = None,
    retries: int = 3, parallel: int = 0, retry_failed: bool = False,
) -> int:
    """Run the jobs as Ray tasks (at most ``parallel`` at once, 0: as many as the cluster fits); the exit
    status, as ``run_sweep``'s."""
    threads = max(threads, 1)
    lock = lock_sweep_folder(out)
    report = Report(out, "ray")
    todo = _to_start(report.to_run(jobs, retry_failed), overrides, threads, report)
    signum = None
    if todo:
        token = write_token(out)
        address = address or os.environ.get("RAY_ADDRESS") or None
        ray = start_ray(address)
        try:
            signum = _drive(ray, todo, overrides, threads, token, retries, parallel or len(todo), report, out,
                            local=address is None)
        finally:
            ray.shutdown()
    lock.release()
    return report.exit_status(len(jobs), signum)


def _largest_node(ray: Any) -> tuple[float, float]:
    nodes = [n["Resources"] for n in ray.nodes() if n.get("Alive")]
    return max((n.get("CPU", 0.0) for n in nodes), default=0.0), max((n.get("memory", 0.0) for n in nodes), default=0.0)


def _lost(exc: Exception, ray: Any, retries: int) -> str:
    if isinstance(exc, ray.exceptions.RayTaskError):
        return f"the task raised {exc.cause!r}" if getattr(exc, "cause", None) else f"the task raised: {exc}"
    return f"lost its worker or node on each of {retries + 1} attempts ({type(exc).__name__})"


class _Driver:
    """Submits the tasks (at most ``parallel`` at once), reports what they tell and how they end."""

    def __init__(self, ray: Any, overrides: Sequence[str], threads: int, token: str, retries: int,
                 report: Report, out: Path, local: bool) -> None:
        self.ray, self.overrides, self.threads, self.token, self.retries = ray, overrides, threads, token, retries
        self.local = local  # a local instance: no node will join it
        self.report, self.signals = report, out / SIGNALS
        self.events = ray.remote(num_cpus=0)(SweepEvents).options(resources={"node:__internal_head__": 0.001}).remote()
        self.task = ray.remote(remote_attempt)
        self.cpus, self.memory = _largest_node(ray)
        self.running: dict[Any, Job] = {}
        self.seen = 0

    def submit(self, job: Job) -> None:
        need = memory_request(job, self.overrides)
        if need > self.memory or self.threads > self.cpus:
            what = (f"{job.name} needs {self.threads} CPUs and {need / 2**30:.1f} GiB; the largest node has "
                    f"{self.cpus:g} and {self.memory / 2**30:.1f} GiB")
            if self.local:  # nothing will come to run it
                self.report.outcome(job, Outcome(job.name, "refused", steps_done(job.run_dir), error=what))
                return
            self.report.say(f"warning  {what}: it waits for a node that fits (an autoscaler's)")
        options = {"num_cpus": self.threads, "memory": need, "max_retries": self.retries,
                   "retry_exceptions": False, "name": job.name}
        ref = self.task.options(**options).remote(job, list(self.overrides), self.threads, self.events, self.token)
        self.running[ref] = job

    def pass_on(self, signals: Sequence[int]) -> None:
        with self.signals.open("a") as f:
            f.write("".join(f"{signum}\n" for signum in signals))

    def watch(self) -> None:
        """Wait up to ``POLL_S`` for a task to end; say the events that came and the tasks that ended (a task's
        events before its end: a task returns once its events reached the actor)."""
        ray = self.ray
        ready, _ = ray.wait(list(self.running), num_returns=1, timeout=POLL_S) if self.running else ([], [])
        new = ray.get(self.events.since.remote(self.seen))
        self.seen += len(new)
        names = {job.name: job for job in self.running.values()}
        for name, kind, detail, node, node_id, pid in new:
            if name in names:
                self.report.event(names[name], kind, detail, node, node_id=node_id, worker_pid=pid)
        for ref in ready:
            job = self.running.pop(ref)
            try:
                outcome = ray.get(ref)
            except ray.exceptions.RayError as exc:
                outcome = Outcome(job.name, "failed", steps_done(job.run_dir), error=_lost(exc, ray, self.retries))
            self.report.outcome(job, outcome)


def _drive(ray: Any, todo: Sequence[Job], overrides: Sequence[str], threads: int, token: str, retries: int,
           parallel: int, report: Report, out: Path, local: bool) -> int | None:
    """Run the tasks until every one has ended; the signal that stopped the sweep."""
    driver = _Driver(ray, overrides, threads, token, retries, report, out, local)
    queue = deque(todo)
    sent = 0
    refreshed = time.monotonic()
    with DriverSignals() as signals:
        while queue or driver.running:
            if signals.signals[sent:]:
                driver.pass_on(signals.signals[sent:])
                sent = len(signals.signals)
                queue.clear()  # the runs not yet started stay pending
            while queue and len(driver.running) < parallel:
                driver.submit(queue.popleft())
            driver.watch()
            if time.monotonic() - refreshed > REFRESH_S:
                report.refresh_steps(todo)
                refreshed = time.monotonic()
    sys.stdout.flush()
    return signals.signum
