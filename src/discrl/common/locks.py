"""Folder locks: one writer per run folder (``discrl train``) and per sweep folder (``discrl sweep``).

A lock is ``flock`` on a small file that also names its holder (pid, host, since when), so that
the one refused can say who holds it. The kernel releases it when the holder's process ends,
however it ends (a SIGKILL included), so a lock is never left stale. On NFSv4 ``flock`` is
honoured across clients; where ``fcntl`` is missing (Windows) only this process's holds count.

Within one process the holds are also kept in a table: a model's ``learn`` holds its run folder, and
a folder that ``discrl train`` holds already is lent to the model that it builds (``nests=True``, in
the holder's thread), which ``flock`` alone would refuse; any other second hold in the process (from
another thread included) is refused by the table,
also where ``flock`` is emulated with POSIX locks (NFS), which do not conflict within a process.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["FolderLock", "FolderBusy", "EXIT_BUSY", "wait_for_lock", "process_alive"]

EXIT_BUSY = 75  # EX_TEMPFAIL: the folder is in use; trying again later may succeed


class FolderBusy(Exception):
    """Another process holds the lock; ``holder`` says who (as it wrote it)."""

    def __init__(self, path: Path, holder: str) -> None:
        super().__init__(f"{path.parent} is in use by {holder or 'another process'}")
        self.path = path
        self.holder = holder


_HELD_HERE: dict[str, FolderLock] = {}  # the lock files this process holds, by real path, and their holders
_HELD_HERE_GUARD = threading.Lock()


class FolderLock:
    """``with FolderLock(path):`` holds the lock file ``path`` or raises ``FolderBusy`` at once.

    ``nests``: a later ``acquire`` of ``path`` in the thread that holds it succeeds inside this hold
    (and its ``release`` leaves the hold alone) instead of being refused.
    """

    def __init__(self, path: Path, nests: bool = False) -> None:
        self.path = path
        self.nests = nests
        self.holder = ""  # what the holder wrote into the lock file
        self._handle: IO[str] | None = None
        self._nested = False
        self._key = ""
        self._thread: threading.Thread | None = None  # the thread that holds it, the one a nesting hold is lent to

    def acquire(self) -> FolderLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        key = self._key = os.path.realpath(self.path)
        with _HELD_HERE_GUARD:
            held = _HELD_HERE.get(key)
            if held is not None and not (held.nests and held._thread is threading.current_thread()):
                raise FolderBusy(self.path, held.holder)
            if held is not None:
                self._nested = True
                return self
            self._hold_file()
            self._thread = threading.current_thread()  # the object, not its id: a new thread may reuse an id
            _HELD_HERE[key] = self
        return self

    def _hold_file(self) -> None:
        handle = self.path.open("a+")
        try:
            import fcntl
        except ImportError:  # pragma: no cover - Windows
            self._handle = handle
            return
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip()
            handle.close()
            raise FolderBusy(self.path, holder) from None
        self.holder = f"pid {os.getpid()} on {socket.gethostname()} since {time.strftime('%Y-%m-%dT%H:%M:%S%z')}"
        handle.seek(0)
        handle.truncate()
        handle.write(self.holder + "\n")
        handle.flush()
        self._handle = handle

    def release(self) -> None:
        if self._nested:
            self._nested = False
            return
        with _HELD_HERE_GUARD:
            if self._handle is None:
                return
            if _HELD_HERE.get(self._key) is self:
                del _HELD_HERE[self._key]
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


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` of this machine runs: not gone, and not a zombie that nobody reaped yet (a
    container's first process may never reap an orphan). Another user's process counts as running."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    with contextlib.suppress(OSError, IndexError):
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat[stat.rindex(")") + 2] not in "ZX"
    return True
