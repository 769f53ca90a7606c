"""``discrl tune --backend ray``: each trial one Ray task, the study shared through the storage.

The rules are ``discrl sweep --backend ray``'s (``cluster``): a task asks Ray for ``--threads`` CPUs
and the memory its run needs; one whose worker or node dies is retried (``--retries``) and goes on
from the trial's checkpoint, after waiting for an earlier attempt's process to let go of the run
folder; SIGINT or SIGTERM to the driver reaches the trials through ``OUT/.sweep-signals``; a task
that does not see the driver's token in ``--out`` is refused (``--out`` must be shared storage). The
storage must be one that every node reaches: PostgreSQL, or an SQLite file on shared storage.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any

from discrl.common.locks import wait_for_lock
from discrl.sweeps.cluster import SIGNALS, SWEEP_ID, DriverSignals, RemoteRuns, memory_request, start_ray, write_token
from discrl.sweeps.sweep import BUSY_POLL_S, BUSY_WAIT_S, Job
from discrl.sweeps.tune import Tuning, workers
from discrl.sweeps.tune_trial import STORAGE_ENV, run_dir_of
from discrl.training.run_folder import RunPaths

__all__ = ["remote_trial", "run_ray", "EXIT_REFUSED_NODE"]

EXIT_REFUSED_NODE = -2  # the task's node does not see the driver's --out


def remote_trial(url: str, command: list[str], out: str, run_dirs: list[str], log: str, token: str) -> int:
    """The Ray task: trial ``command``'s process on whichever node Ray chose; its exit status."""
    folder = Path(out)
    token_file = folder / SWEEP_ID
    if not token_file.is_file() or token_file.read_text().strip() != token:
        return EXIT_REFUSED_NODE
    for run_dir in run_dirs:  # an earlier attempt's process, still ending, holds its folder
        lock = wait_for_lock(RunPaths(Path(run_dir)).lock, time.monotonic() + BUSY_WAIT_S, BUSY_POLL_S)
        if lock is not None:
            lock.release()
    os.environ[STORAGE_ENV] = url
    with RemoteRuns(folder / SIGNALS) as runs, Path(log).open("a") as f, runs.start(command, f) as proc:
        if proc is None:
            return -1
        return int(proc.wait())


def _memory(tuning: Tuning, params: dict[str, Any]) -> int:
    """What one of the trial's runs needs, as ``discrl sweep`` asks for a run (its runs go one after another)."""
    spec = tuning.spec
    overrides = [*spec.overrides, *(f"{k}={v}" for k, v in params.items())]
    job = Job(spec.algo, spec.env_id, spec.seeds[0], spec.timesteps, spec.timesteps, tuning.out)
    return memory_request(job, overrides)


def _pass_on(signals: DriverSignals, file: Path, done: threading.Event) -> None:
    """The driver's signals written to ``OUT/.sweep-signals`` as they come, for the tasks to read."""
    sent = 0
    while not done.wait(0.2):
        if signals.signals[sent:]:
            with file.open("a") as f:
                f.write("".join(f"{s}\n" for s in signals.signals[sent:]))
            sent = len(signals.signals)


def run_ray(tuning: Tuning, address: str | None, retries: int) -> int | None:
    """The trials as Ray tasks, ``tuning.jobs`` at a time; the signal that stopped the driver, if one did."""
    token = write_token(tuning.out)
    address = address or os.environ.get("RAY_ADDRESS") or None
    ray = start_ray(address)
    task = ray.remote(remote_trial)
    threads = max(tuning.threads, 1)
    try:
        with DriverSignals() as signals:
            done = threading.Event()
            passer = threading.Thread(target=_pass_on, args=(signals, tuning.out / SIGNALS, done), daemon=True)
            passer.start()

            def run_one(number: int) -> tuple[int | None, str]:
                frozen = tuning.storage.get_trial(_tid(tuning, number))
                dirs = [str(run_dir_of(tuning.out, frozen.user_attrs["run_dir"], s, tuning.spec.seeds))
                        for s in tuning.spec.seeds]
                options = {"num_cpus": threads, "memory": _memory(tuning, frozen.params), "max_retries": retries,
                           "retry_exceptions": False, "name": f"trial_{number}"}
                ref = task.options(**options).remote(tuning.url, tuning.command(number), str(tuning.out), dirs,
                                                     str(tuning.log_of(number)), token)
                try:
                    code = int(ray.get(ref))
                except ray.exceptions.RayError as exc:
                    return None, f"its task was lost on each of {retries + 1} attempts ({type(exc).__name__})"
                if code == EXIT_REFUSED_NODE:
                    return code, f"its node does not see {tuning.out}: --out must be storage that every node shares"
                return code, "stopped by a signal" if signals.signum is not None else ""

            workers(tuning, run_one, lambda: signals.signum is not None)
            done.set()
            passer.join(timeout=5)
    finally:
        ray.shutdown()
    return signals.signum


def _tid(tuning: Tuning, number: int) -> int:
    from discrl.sweeps.tune_store import trial_id

    return trial_id(tuning.storage, tuning.study, number)
