"""Signal scopes: who handles SIGINT and SIGTERM while a block runs, restored after it.

``GracefulStop`` turns a first signal into ``model.request_stop()`` (training ends after the
current iteration with its checkpoint) and a second into ``Interrupted``; the sweep passes
signals on to its runs; a child process starts with SIGINT ignored, since Ctrl-C in a
terminal is the parent's to handle.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from types import FrameType
from typing import Any

__all__ = ["SignalScope", "GracefulStop", "Interrupted", "sigint_ignored", "end_with_parent", "END_WITH_PARENT"]

# The environment variable that asks a process to be sent SIGTERM when its parent dies: the parent's pid.
END_WITH_PARENT = "DISCRL_END_WITH_PARENT"


class Interrupted(KeyboardInterrupt):
    """A second signal: training stops at once; the exit status is 128 + ``signum``."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()  # signal handlers live in the main thread


class SignalScope:
    """While the block runs, SIGINT and SIGTERM go to ``self._handle`` (main thread only), then back.

    A signal that the shell ignores for this process (a job started with ``&`` in a script) stays ignored.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self) -> Any:
        self._previous: dict[int, Any] = {}
        if _main_thread():
            for sig in self.SIGNALS:
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        raise NotImplementedError


class GracefulStop(SignalScope):
    """The first SIGINT or SIGTERM stops training after the current iteration, a second one at once.

    The first calls ``model.request_stop()``, so ``learn`` ends the usual way: the iteration is
    logged, the background evaluations are collected and ``latest.pt`` is written, and ``--resume``
    loses nothing. A cluster's SIGTERM before its SIGKILL is the case it is made for.
    """

    # A batch system that signals every process of a job, and a sweep that passes the signal on, deliver one
    # stop twice within milliseconds: a second signal this soon is the same stop, not "at once".
    SAME_STOP_S = 0.5

    def __init__(self, model: Any) -> None:
        self.model = model
        self.signum: int | None = None
        self._first_at = 0.0

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:
            if time.monotonic() - self._first_at < self.SAME_STOP_S:
                return
            raise Interrupted(signum)
        self.signum, self._first_at = signum, time.monotonic()
        self.model.request_stop()
        # os.write, not print: the handler may interrupt a write to stderr (the progress bar's)
        os.write(2, f"discrl: {signal.Signals(signum).name}: stopping after this iteration (again: at once)\n".encode())


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while a child process starts (main thread only; elsewhere nothing changes)."""
    if not _main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def end_with_parent() -> None:
    """If ``$DISCRL_END_WITH_PARENT`` names our parent, have the kernel send us SIGTERM when it dies (Linux).

    A sweep's ``discrl train`` runs in a session of its own, so nothing else would end it when the
    process that started it (a Ray worker, the sweep) is killed: it would train on beside a retry.
    SIGTERM is the graceful stop, so the run still ends with a checkpoint. A parent already gone
    before we could ask means the same: we stop before we start.
    """
    parent = os.environ.pop(END_WITH_PARENT, None)
    if not parent or not sys.platform.startswith("linux"):
        return
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})  # a Ray worker's mask is inherited
    import ctypes

    pr_set_pdeathsig = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM, 0, 0, 0)
    if str(os.getppid()) != parent:
        os.write(2, b"discrl: the process that started this one is gone: not starting\n")
        os._exit(128 + signal.SIGTERM)
