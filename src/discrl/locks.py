"""Folder locks: one writer per run folder (``discrl train``) and per sweep folder (``discrl sweep``).

A lock is ``flock`` on a small file that also names its holder (pid, host, since when), so that
the one refused can say who holds it. The kernel releases it when the holder's process ends,
however it ends (a SIGKILL included), so a lock is never left stale. On NFSv4 ``flock`` is
honoured across clients; where ``fcntl`` is missing (Windows) there is no lock.
"""

from __future__ import annotations

import contextlib
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["FolderLock", "FolderBusy", "EXIT_BUSY", "wait_for_lock"]

EXIT_BUSY = 75  # EX_TEMPFAIL: the folder is in use; trying again later may succeed


class FolderBusy(Exception):
    """Another process holds the lock; ``holder`` says who (as it wrote it)."""

    def __init__(self, path: Path, holder: str) -> None:
        super().__init__(f"{path.parent} is in use by {holder or 'another process'}")
        self.path = path
        self.holder = holder


class FolderLock:
    """``with FolderLock(path):`` holds the lock file ``path`` or raises ``FolderBusy`` at once."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._handle: IO[str] | None = None

    def acquire(self) -> FolderLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = self.path.open("a+")
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            self._handle = handle
            return self
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip()
            handle.close()
            raise FolderBusy(self.path, holder) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%dT%H:%M:%S%z')}\n")
        handle.flush()
        self._handle = handle
        return self

    def release(self) -> None:
        if self._handle is not None:
            with contextlib.suppress(OSError):
                self._handle.close()  # closing the file releases the flock
            self._handle = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def wait_for_lock(path: Path, deadline: float, poll_s: float, give_up: Callable[[], bool] = lambda: False,
                  ) -> FolderLock | None:
    """The lock ``path``, held, once its holder lets go; ``None`` if ``time.monotonic()`` passes ``deadline``
    or ``give_up()`` says so first."""
    while True:
        try:
            return FolderLock(path).acquire()
        except FolderBusy:
            if time.monotonic() >= deadline or give_up():
                return None
            time.sleep(poll_s)
