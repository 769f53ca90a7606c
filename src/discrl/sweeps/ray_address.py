"""Joining a Ray cluster: whether its address answers before Ray is asked to join it, whether it listens on the
loopback only, and Ray's own lines on stderr filtered while it joins.

Ray retries a wrong ``HOST:PORT`` for many minutes, and on Linux it joins a loopback address at the machine's
outward one unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``; ``discrl.sweeps.cluster.start_ray`` asks here first.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import threading
from collections.abc import Iterator

from discrl.sweeps.sweep import SweepError

__all__ = ["check_reachable", "stderr_without", "REACH_S", "LOOPBACK"]

REACH_S = 10.0  # how long joining waits for the address to answer at all, before Ray's own retries (minutes)
LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _answers(host: str, port: int, timeout: float) -> OSError | None:
    """``None`` where something accepts a connection at ``host:port`` within ``timeout``, else the error."""
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return None
    except OSError as exc:
        return exc


def _outward_ip() -> str | None:
    """The address other machines reach this one at (Ray's own guess: a UDP socket's, which sends nothing)."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect(("8.8.8.8", 80))
            return str(probe.getsockname()[0])
    except OSError:
        return None


def check_reachable(address: str, timeout: float = REACH_S) -> bool:
    """``SweepError`` at once where nothing answers at a ``HOST:PORT`` (or ``ray://HOST:PORT``) address, which
    Ray itself retries for many minutes; ``auto`` and the other names Ray resolves itself are left to it.

    Whether the cluster listens on the loopback only: a loopback address that answers where this machine's
    outward one does not. Ray on Linux joins a loopback address at the outward one, and waits there for minutes,
    unless ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (``start_ray`` sets it then)."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return False
    host = host.strip("[]")
    error = _answers(host, int(port), timeout)
    if error is not None:
        reason = "no answer" if isinstance(error, TimeoutError) else (error.strerror or type(error).__name__)
        raise SweepError(f"cannot join Ray at {address}: nothing answers there ({reason} within {timeout:.0f} s); "
                         f"is the head node started (ray start --head) and is this its address?")
    if host not in LOOPBACK:
        return False
    outward = _outward_ip()
    return outward is not None and outward not in LOOPBACK and _answers(outward, int(port), timeout) is not None


@contextlib.contextmanager
def stderr_without(mark: bytes) -> Iterator[None]:
    """Lines written to file descriptor 2 (Ray's C++ logs too) pass on to stderr as they come, except those with
    ``mark``. Only around a join: a process started meanwhile would keep the pipe as its stderr."""
    sys.stderr.flush()
    saved = os.dup(2)
    read, write = os.pipe()
    os.dup2(write, 2)
    os.close(write)

    def pump() -> None:
        with os.fdopen(read, "rb") as lines, contextlib.suppress(OSError):
            for line in lines:
                if mark not in line:
                    os.write(saved, line)

    thread = threading.Thread(target=pump, daemon=True)
    thread.start()
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)  # the pipe's last writer gone: the pump reads to its end
        thread.join(timeout=5)
        if not thread.is_alive():
            os.close(saved)
