"""``discrl tune``: a hyperparameter search with Optuna, each trial a normal discrl run folder.

The driver asks the study for trials until ``--trials`` have finished (complete, pruned, or failed
by themselves), ``--jobs`` at a time, and runs each as a process of its own (``tune_trial``) here or
as a Ray task (``tune_ray``). Workers share nothing but the storage, so two drivers on two machines
can work on one PostgreSQL study, and the same command again continues a study. A trial whose
process died is failed and retried (``tune_store``); its retry goes on from its run folder's checkpoint.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import IO, Any

from discrl.common.signals import SignalScope
from discrl.sweeps.sweep import Processes
from discrl.sweeps.tune_space import Param, TuneInputError, TuneSpec, distributions, space_to_attr
from discrl.sweeps.tune_store import import_optuna, open_storage, quiet_optuna, recover_dead_trials, tally, trial_id
from discrl.sweeps.tune_trial import STORAGE_ENV, trial_command

__all__ = ["Tuning", "open_study", "default_storage", "run_tune", "run_local", "workers", "settle", "describe_params"]


def default_storage(out: Path) -> str:
    """An SQLite file in the output folder."""
    return f"sqlite:///{(out / 'tune.db').resolve()}"


def _differences(stored: dict[str, Any], wanted: dict[str, Any]) -> str:
    return ", ".join(f"{k} {stored.get(k)!r} (this command: {wanted.get(k)!r})"
                     for k in sorted(set(stored) | set(wanted)) if stored.get(k) != wanted.get(k))


def open_study(url: str, name: str, spec: TuneSpec, space: list[Param], pruner: Any) -> tuple[Any, Any]:
    """``(storage, study)``: the study ``name`` at ``url``, made if new; ``TuneInputError`` for one that searches
    another space, or trains another task, schedule, seeds, objective or ``--set``."""
    optuna = import_optuna()
    storage = open_storage(url)
    try:
        study = optuna.create_study(storage=storage, study_name=name, direction="maximize", load_if_exists=True,
                                    pruner=pruner)
    except Exception as exc:  # the database refused (a read-only file, a lost connection)
        raise TuneInputError(f"study {name}: cannot be opened or made: {' '.join(str(exc).split())}") from None
    if study.direction != optuna.study.StudyDirection.MAXIMIZE:
        raise TuneInputError(f"study {name} minimises; discrl tune maximises the return: give another --study")
    wanted = json.loads(json.dumps({"discrl": spec.to_attr(), "space": space_to_attr(space)}))
    attrs = study.user_attrs
    if "space" not in attrs:
        if study.get_trials(deepcopy=False):
            raise TuneInputError(f"study {name} has trials but no discrl search space: give another --study")
        for key, value in wanted.items():
            study.set_user_attr(key, value)
        return storage, study
    if attrs["space"] != wanted["space"]:
        before = "; ".join(Param(**{**p, "choices": tuple(p["choices"])}).describe() for p in attrs["space"])
        raise TuneInputError(f"study {name} searches another space ({before}): give the same --param as when it "
                             f"started, or another --study")
    if attrs.get("discrl") != wanted["discrl"]:
        raise TuneInputError(f"study {name} was started with other options: "
                             f"{_differences(attrs.get('discrl') or {}, wanted['discrl'])}; give the same, or "
                             f"another --study")
    return storage, study


def describe_params(params: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in sorted(params.items()))


@dataclass
class Tuning:
    """A driver's study and what it was asked: ``trials`` finished in all, ``jobs`` at a time, into ``out``."""

    storage: Any
    study: Any
    url: str
    spec: TuneSpec
    space: list[Param]
    out: Path
    trials: int
    jobs: int
    threads: int
    pruner: str

    def __post_init__(self) -> None:
        self._asking = threading.Lock()
        self._said = threading.Lock()

    def say(self, message: str) -> None:
        with self._said:
            print(message, flush=True)

    def next_trial(self) -> int | None:
        """A new trial (or a retry waiting), marked as this driver's; None once the budget is met or taken."""
        with self._asking:
            for number in recover_dead_trials(self.storage, self.study):
                self.say(f"retry    trial {number}: its process died (a retry goes on from its checkpoint)")
            count = tally(self.study)
            if count.finished >= self.trials or (not count.waiting and count.finished + count.running >= self.trials):
                return None
            with quiet_optuna():
                trial = self.study.ask(distributions(self.space))
            if not trial.user_attrs.get("run_dir"):
                trial.set_user_attr("run_dir", f"trial_{trial.number:04d}")
            trial.set_user_attr("host", socket.gethostname())
            trial.set_user_attr("driver_pid", os.getpid())
            self.storage.record_heartbeat(trial_id(self.storage, self.study, trial.number))
            retry = trial.user_attrs.get("retry_of")
            again = f", again (trial {retry}'s retry)" if retry is not None else ""
            self.say(f"start    trial {trial.number} in {trial.user_attrs['run_dir']}{again}: "
                     f"{describe_params(trial.params)}")
            return int(trial.number)

    def command(self, number: int) -> list[str]:
        return trial_command(self.study.study_name, number, self.out, self.threads, self.pruner)

    def log_of(self, number: int) -> Path:
        frozen = self.storage.get_trial(trial_id(self.storage, self.study, number))
        return self.out / f"{frozen.user_attrs.get('run_dir') or f'trial_{number:04d}'}.log"


def settle(tuning: Tuning, number: int, code: int | None, why: str = "") -> str:
    """After trial ``number``'s process ended (exit status ``code``; None: never started): a trial its process
    left running is failed for a retry. The state it ended in, said in one line."""
    from discrl.sweeps.tune_store import fail_for_retry

    state = import_optuna().trial.TrialState
    storage, study = tuning.storage, tuning.study
    frozen = storage.get_trial(trial_id(storage, study, number))
    if frozen.state == state.RUNNING:
        reason = why or (f"its process ended with exit status {code}" if code is not None else "it did not start")
        fail_for_retry(storage, study, frozen, reason)
        tuning.say(f"stopped  trial {number}: {reason} (the same command retries it)")
        return "stopped"
    if frozen.state == state.COMPLETE:
        tuning.say(f"done     trial {number}: {frozen.value:.2f}")
    elif frozen.state == state.PRUNED:
        last = max(frozen.intermediate_values, default=0)
        value = frozen.intermediate_values.get(last, float("nan"))
        tuning.say(f"pruned   trial {number} at step {last:,}: {value:.2f}")
    elif frozen.state == state.FAIL:
        tuning.say(f"FAILED   trial {number} ({frozen.user_attrs.get('error', 'see its log')})")
    return frozen.state.name.lower()


class _LocalTrials(Processes, SignalScope):
    """The trial processes of this machine: SIGINT and SIGTERM to the driver are passed on to them."""

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        first = self.forward(signum)
        what = "waiting for the trials to checkpoint" if first else "passed on: the trials stop at once"
        sys.stdout.write(f"tune: {signal.Signals(signum).name}: {what}\n")
        sys.stdout.flush()


def workers(tuning: Tuning, run_one: Callable[[int], tuple[int | None, str]], stopped: Callable[[], bool]) -> None:
    """``tuning.jobs`` threads, each asking for a trial and running it (``run_one(number) -> (exit status,
    why)``) until the budget is met or a signal came."""

    def loop() -> None:
        while not stopped():
            number = tuning.next_trial()
            if number is None:
                return
            code, why = run_one(number)
            settle(tuning, number, code, why)

    with ThreadPoolExecutor(max_workers=tuning.jobs) as pool:
        for future in [pool.submit(loop) for _ in range(tuning.jobs)]:
            future.result()


def run_local(tuning: Tuning) -> int | None:
    """The trials as processes of this machine; the signal that stopped the driver, if one did."""
    os.environ[STORAGE_ENV] = tuning.url  # the trials' processes inherit it: no password in a process list
    with _LocalTrials() as runs:

        def run_one(number: int) -> tuple[int | None, str]:
            log: IO[str]
            with tuning.log_of(number).open("a") as log, runs.start(tuning.command(number), log) as proc:
                if proc is None:
                    return None, "the driver was stopped before it started"
                code = proc.wait()
            return code, "stopped by a signal" if runs.signum is not None else ""

        workers(tuning, run_one, lambda: runs.signum is not None)
    return runs.signum


def run_tune(tuning: Tuning, run: Callable[[Tuning], int | None] = run_local, where: str = "") -> int:
    """Run the study's trials (``run``: ``run_local``, or ``tune_ray.run_ray``'s) until ``tuning.trials`` have
    finished; the exit status (128 + a signal that stopped it, else 0)."""
    count = tally(tuning.study)
    tuning.say(f"tune: study {tuning.study.study_name}: {count.finished} of {tuning.trials} trials finished, "
               f"{count.running} running elsewhere; {where or f'{tuning.jobs} at a time'}, into {tuning.out}")
    signum = run(tuning)
    count = tally(tuning.study)
    if count.finished < tuning.trials and signum is None and count.running:
        tuning.say(f"tune: {count.running} trial(s) still running in other processes")
    if signum is not None:
        tuning.say("tune: stopped; the same command goes on (each stopped trial from its checkpoint)")
        return 128 + signum
    return 0

