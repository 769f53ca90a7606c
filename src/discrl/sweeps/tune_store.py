"""The study of ``discrl tune`` in an Optuna RDB storage (an SQLite file, or PostgreSQL for a shared study).

The storage is the one source of truth that every worker shares: what each trial tried, its state,
its run folder and which process runs it. A trial that was running when its process died is failed
and retried: found by its process id where it ran on this machine, by its heartbeat (older than
``GRACE_S``) wherever it ran. The retry is a new trial with the same parameters and the same run
folder, which goes on from the folder's ``checkpoints/latest.pt``.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from discrl.common.locks import process_alive
from discrl.sweeps.tune_space import TuneInputError

__all__ = ["INSTALL_OPTUNA", "HEARTBEAT_S", "GRACE_S", "MAX_ATTEMPTS", "import_optuna", "open_storage", "with_driver",
           "hide_password", "make_pruner", "trial_id", "fail_for_retry", "recover_dead_trials", "Tally", "tally",
           "heartbeat", "quiet_optuna"]

INSTALL_OPTUNA = "pip install 'discrl[tune]'"
HEARTBEAT_S = 10  # how often a trial's process tells the storage it is alive
GRACE_S = 120  # a running trial whose last heartbeat is older than this has lost its process
MAX_ATTEMPTS = 4  # a trial whose process died this often is failed for good (it may be what kills them)
PRUNERS = ("median", "hyperband", "none")


def import_optuna() -> Any:
    """Optuna, or a ``TuneInputError`` that names the extra to install."""
    try:
        import optuna
    except ImportError:
        raise TuneInputError(f"discrl tune needs Optuna, which is not installed: {INSTALL_OPTUNA}") from None
    optuna.logging.set_verbosity(optuna.logging.WARNING)  # the driver says one line per trial itself
    return optuna


@contextlib.contextmanager
def quiet_optuna() -> Iterator[None]:
    """Optuna's experimental-feature warnings (the heartbeat, stale trials) left out: they are not the user's."""
    optuna = import_optuna()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage")  # ours beats from the trial's process
        yield


def hide_password(url: str) -> str:
    """The URL as it may be printed: a password replaced by ``***``."""
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # not a URL at all: it has no password to hide
        return url


def with_driver(url: str) -> str:
    """``postgresql://...`` with the driver that is installed: SQLAlchemy 2.1 takes psycopg 3 for a URL that names
    none, ``discrl[tune]`` brings psycopg2; a URL that names its driver is left as it is."""
    import importlib.util

    bare = url.startswith("postgresql://") and importlib.util.find_spec("psycopg") is None
    if bare and importlib.util.find_spec("psycopg2") is not None:
        return "postgresql+psycopg2://" + url[len("postgresql://"):]
    return url


def open_storage(url: str) -> Any:
    """The RDB storage at ``url`` with heartbeats on; ``TuneInputError`` in one line if it cannot be opened."""
    optuna = import_optuna()
    url = with_driver(url)
    engine: dict[str, Any] = {"connect_args": {"timeout": 60}} if url.startswith("sqlite") else {"pool_pre_ping": True}
    for attempt in range(_OPEN_ATTEMPTS):
        try:
            with quiet_optuna():
                return optuna.storages.RDBStorage(url, engine_kwargs=engine, heartbeat_interval=HEARTBEAT_S,
                                                  grace_period=GRACE_S, heartbeat_stale_trial_callback=_retry)
        except Exception as exc:  # a bad URL, no driver, no server, no permission: SQLAlchemy's many errors
            if _lost_a_race(exc) and attempt + 1 < _OPEN_ATTEMPTS:  # another driver made the tables meanwhile
                time.sleep(0.5 * (attempt + 1))
                continue
            reason = " ".join(str(exc).split("\n")[0].split()) or type(exc).__name__
            raise TuneInputError(f"--storage {hide_password(url)} cannot be opened: {reason}") from None
    raise AssertionError("unreachable")


_OPEN_ATTEMPTS = 5


def _lost_a_race(exc: Exception) -> bool:
    """Whether opening failed because another driver created Optuna's tables in the same moment (two drivers
    started together on a new database: PostgreSQL's unique index on a type or table name)."""
    text = f"{type(exc).__name__} {exc}"
    return any(word in text for word in ("IntegrityError", "UniqueViolation", "already exists"))


def make_pruner(name: str, timesteps: int) -> Any:
    """The pruner: ``median`` (after 5 trials, not in the first tenth of the schedule), ``hyperband`` (over
    the schedule's steps) or ``none``."""
    optuna = import_optuna()
    if name == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=5, n_warmup_steps=timesteps // 10)
    if name == "hyperband":
        return optuna.pruners.HyperbandPruner(min_resource=max(1, timesteps // 27), max_resource=timesteps)
    if name == "none":
        return optuna.pruners.NopPruner()
    raise TuneInputError(f"--pruner {name}: one of {', '.join(PRUNERS)}")


def trial_id(storage: Any, study: Any, number: int) -> int:
    """The storage's id of trial ``number`` of ``study``."""
    study_id = storage.get_study_id_from_name(study.study_name)
    return int(storage.get_trial_id_from_study_id_trial_number(study_id, number))


def _retry(study: Any, frozen: Any) -> None:
    """A new trial with ``frozen``'s parameters and run folder (a failed attempt's retry), unless it was tried
    ``MAX_ATTEMPTS`` times."""
    attempt = int(frozen.user_attrs.get("attempt", 1))
    if attempt >= MAX_ATTEMPTS:
        return
    attrs = {"run_dir": frozen.user_attrs.get("run_dir"), "retry_of": frozen.number, "attempt": attempt + 1}
    study.enqueue_trial(frozen.params, user_attrs=attrs)


def fail_for_retry(storage: Any, study: Any, frozen: Any, why: str) -> bool:
    """Fail a running trial whose process died or stopped, and enqueue its retry; False if another process
    finished it first (then that one retries it)."""
    optuna = import_optuna()
    tid = trial_id(storage, study, frozen.number)
    try:
        storage.set_trial_user_attr(tid, "error", why)
        if not storage.set_trial_state_values(tid, optuna.trial.TrialState.FAIL):
            return False
    except optuna.exceptions.UpdateFinishedTrialError:
        return False
    _retry(study, frozen)
    return True


def recover_dead_trials(storage: Any, study: Any) -> list[int]:
    """Fail and retry the running trials whose process is gone: by heartbeat anywhere, by process id on this
    machine; the numbers of those found here."""
    optuna = import_optuna()
    with quiet_optuna():
        optuna.storages.fail_stale_trials(study)
    host, found = socket.gethostname(), []
    for frozen in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        attrs = frozen.user_attrs
        pid = attrs.get("pid") or attrs.get("driver_pid")
        dead = attrs.get("host") == host and isinstance(pid, int) and not process_alive(pid)
        if dead and fail_for_retry(storage, study, frozen, f"its process ({pid} on {host}) died"):
            found.append(frozen.number)
    return found


@dataclass(frozen=True)
class Tally:
    """Trials by what they mean for the budget: ``finished`` count towards ``--trials``."""

    finished: int
    running: int
    waiting: int


def tally(study: Any) -> Tally:
    """Finished trials (complete, pruned, failed for good: a failure that was retried does not count),
    running ones, and retries waiting for a worker."""
    state = import_optuna().trial.TrialState
    trials = study.get_trials(deepcopy=False)
    retried = {t.user_attrs.get("retry_of") for t in trials}
    finished = sum(1 for t in trials if t.state in (state.COMPLETE, state.PRUNED)
                   or (t.state == state.FAIL and t.number not in retried))
    return Tally(finished, sum(t.state == state.RUNNING for t in trials), sum(t.state == state.WAITING for t in trials))


@contextlib.contextmanager
def heartbeat(storage: Any, tid: int) -> Iterator[None]:
    """Tell the storage every ``HEARTBEAT_S`` that trial ``tid``'s process is alive, while the block runs."""
    done = threading.Event()

    def beat() -> None:
        while True:
            with contextlib.suppress(Exception):  # a lost connection: the next beat tries again
                storage.record_heartbeat(tid)
            if done.wait(HEARTBEAT_S):
                return

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(timeout=5)
