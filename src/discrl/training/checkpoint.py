"""Checkpoint files: a dictionary written atomically, checksummed, and read back with its format checked.

What goes into the dictionary is the trainer's business (``Trainer.state_dict``); this module
knows only the file. A write goes to a temporary file, is flushed to the disk (fsync), keeps the
checkpoint it replaces as ``previous`` (when asked), and is renamed into place, with the folder
synced, so that a crash at any moment leaves the old or the new checkpoint whole. The file ends
with the SHA-256 of its bytes, so a file cut short or with a flipped bit is caught on reading.
Both ways the file is streamed, never held in memory whole: a replay buffer of gigabytes costs
its own size once, not once per copy of the file's bytes.

Opening a file runs no code. From format 4 on a checkpoint holds only data (tensors, NumPy arrays,
numbers, strings, lists and dicts), and every file is read with ``torch.load(weights_only=True)``,
which builds nothing else; a file that holds anything more is refused (``UntrustedCheckpoint``)
unless the caller says the file is trusted. Formats 1-3 held Python pickles (MuJoCo's ``MjData``,
an SB3 model, VecNormalize), so they too are read only when trusted, and are then migrated.
Format versions: 1 (no checksum, no environment state), 2 (no sampling log, never packed), 3 (the
simulator and the SB3 peers' parts as pickles) are migrated on reading; a discrl that reads up to 3
refuses a format-4 file.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import pickle
import shutil
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import torch

from discrl.training.data_only import SAFE_GLOBALS_LOCK, numpy_globals, skip_data_loads

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "FORMAT_VERSION", "CheckpointError", "UntrustedCheckpoint", "write_checkpoint", "read_checkpoint",
    "first_good_checkpoint", "newest_checkpoint",
]

FORMAT_VERSION = 5
DATA_ONLY = 4  # the first format whose files hold only data
FOOTER = b"\ndiscrl-sha256:"  # then 64 hex digits and a newline
_FOOTER_LEN = len(FOOTER) + 64 + 1
CHUNK = 1 << 22  # bytes read at a time for the checksum
READ_BUFFER = 1 << 18  # torch.load's reads of small records; large ones bypass the buffer


def _to_v2(state: dict[str, Any]) -> dict[str, Any]:
    note = "it was written by a discrl before checkpoint format 2, without the environments' state"
    return {**state, "rollout": None, "rollout_note": note}


def _to_v3(state: dict[str, Any]) -> dict[str, Any]:
    return {**state, "sampling_log": state.get("sampling_log")}  # ff23b79 wrote format 2 with a log already


def _to_v4(state: dict[str, Any]) -> dict[str, Any]:
    """The pickled parts as data: each MuJoCo simulator's ``MjData`` as arrays (``envs.mjdata_state``);
    an SB3 peer's are left for ``peers`` to convert as it loads them (it needs SB3 to read them)."""
    rollout = state.get("rollout")
    if not rollout or not rollout.get("envs"):
        return state
    from discrl.training.env_state import mjdata_state

    envs = []
    for env in rollout["envs"]:
        if isinstance(env.get("mjdata"), bytes):
            data = pickle.loads(env["mjdata"])  # trusted: read_checkpoint migrates only a trusted file
            env = {**env, "mjdata": mjdata_state(data.model, data)}
        envs.append(env)
    return {**state, "rollout": {**rollout, "envs": envs}}


def _to_v5(state: dict[str, Any]) -> dict[str, Any]:
    """Nothing to convert: format 5 adds the off-policy peers' replay logs (an SB3 buffer's ``log``, SQL's
    replay ``segments``), which a packed peer checkpoint needs; a format-4 peer's replay has none and loads
    as before, refusing only to pack."""
    return state


# version -> the function that turns that version's dictionary into the next version's
MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {1: _to_v2, 2: _to_v3, 3: _to_v4, 4: _to_v5}


class CheckpointError(ValueError):
    """A file that is not a checkpoint this discrl can read; the message says which and why."""


class UntrustedCheckpoint(CheckpointError):
    """A file that only Python's pickle can read (which can run any code), opened without being trusted.

    Not a damaged file: a caller never falls back from it to an older checkpoint, it asks the user."""

    def __init__(self, path: Path, why: str) -> None:
        super().__init__(f"{path} {why}, which can run code when opened: open it only if you trust where it came "
                         f"from, with --trust (trusted=True in Python)")


def _load_data(stream: io.BufferedReader, window: _Window, trusted: bool, path: Path) -> Any:
    """``torch.load`` of a file's payload with nothing but data built; a file that holds more is refused, or,
    when ``trusted``, read again with pickle's full powers (a file of formats 1-3 or of another program)."""
    try:
        with SAFE_GLOBALS_LOCK, torch.serialization.safe_globals(list(numpy_globals())):
            return torch.load(stream, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        refused = "weights_only" in str(exc) or "Weights only" in str(exc)
        if not refused or (not trusted and "GLOBAL" not in str(exc)):
            raise  # no pickle that asks for an object (random bytes, a damaged file): read as damaged, by the caller
        if not trusted:
            raise UntrustedCheckpoint(path, "holds Python objects beyond data (tensors, arrays, numbers, text)") \
                from None
    window.seek(0)
    return torch.load(io.BufferedReader(window, READ_BUFFER), map_location="cpu", weights_only=False)


def _sha256(f: BinaryIO, length: int) -> str:
    """The SHA-256 of ``f``'s first ``length`` bytes, read a chunk at a time."""
    digest = hashlib.sha256()
    f.seek(0)
    while length > 0:
        chunk = f.read(min(CHUNK, length))
        if not chunk:
            break
        digest.update(chunk)
        length -= len(chunk)
    return digest.hexdigest()


def _write_file(path: Path, state: dict[str, Any]) -> None:
    """``torch.save`` straight into the file (tensors go from their memory to the disk), then the
    checksum of what it wrote, read back a chunk at a time, and fsync."""
    with path.open("wb+") as f:
        torch.save(state, f)
        f.flush()
        length = f.tell()
        digest = _sha256(f, length)
        f.seek(length)
        f.write(FOOTER + digest.encode() + b"\n")
        f.flush()
        _sync(f.fileno())


class _Window(io.RawIOBase):
    """The first ``length`` bytes of an open file, as a file of their own (the payload before the checksum)."""

    def __init__(self, f: BinaryIO, length: int) -> None:
        self.f, self.length, self.pos = f, length, 0
        self.error: OSError | None = None  # a failed read of the disk, which torch.load would report as something else

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self.pos

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        if whence not in (io.SEEK_SET, io.SEEK_CUR, io.SEEK_END):
            raise ValueError(f"invalid whence ({whence})")
        pos = {io.SEEK_SET: 0, io.SEEK_CUR: self.pos, io.SEEK_END: self.length}[whence] + offset
        if pos < 0:
            raise ValueError(f"negative seek position {pos}")
        self.pos = pos
        return self.pos

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer).cast("B")
        n = max(0, min(len(view), self.length - self.pos))
        try:
            self.f.seek(self.pos)
            got = self.f.readinto(view[:n]) if n else 0
        except OSError as exc:
            self.error = exc
            raise
        self.pos += got
        return got


def _sync(fd: int) -> None:
    """Flush a file to the disk itself: on macOS ``F_FULLFSYNC``, since its fsync leaves the data in the
    drive's cache (a power cut could still lose it); fsync elsewhere, or where the file system refuses it."""
    full = getattr(fcntl, "F_FULLFSYNC", None) if fcntl is not None else None
    if full is not None:
        try:
            fcntl.fcntl(fd, full)
            return
        except OSError:
            pass
    os.fsync(fd)


def _sync_folder(folder: Path) -> None:
    with contextlib.suppress(OSError):  # not every platform or file system syncs a folder
        fd = os.open(folder, os.O_RDONLY)
        try:
            _sync(fd)
        finally:
            os.close(fd)


def _replace(src: Path, dst: Path, attempts: int = 20, wait_s: float = 0.25) -> None:
    """``os.replace``; on Windows, where a reader's open handle refuses the rename for a moment
    (``discrl eval`` or a sweep reading latest.pt while the run writes it), tried again for a few seconds."""
    for attempt in range(attempts):
        try:
            os.replace(src, dst)
            return
        except PermissionError:
            if os.name != "nt" or attempt == attempts - 1:
                raise
            time.sleep(wait_s)


def write_checkpoint(state: dict[str, Any], path: Path, previous: Path | None = None) -> None:
    """Write ``state`` with the format version and a checksum, atomically; the old file becomes ``previous``.

    At every moment ``path`` is the old checkpoint or the new one, whole (``previous`` is a hard link
    to the old one, or a copy where the file system has no links).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        _write_file(tmp, {**state, "format_version": FORMAT_VERSION})
        if previous is not None and path.is_file():
            link = previous.with_name(previous.name + ".tmp")
            link.unlink(missing_ok=True)
            try:
                os.link(path, link)
            except OSError:  # no hard links here: a copy, on the disk before it takes the name
                shutil.copyfile(path, link)
                with link.open("rb+") as f:
                    _sync(f.fileno())
            _replace(link, previous)
            link.unlink(missing_ok=True)  # left when previous already was this very file (a rename to itself)
        _replace(tmp, path)
    except BaseException:  # a full disk, an interrupt: the old checkpoint stays, no half-written file beside it
        tmp.unlink(missing_ok=True)
        if previous is not None:
            previous.with_name(previous.name + ".tmp").unlink(missing_ok=True)
        raise
    _sync_folder(path.parent)


def _payload_length(path: Path, f: BinaryIO) -> tuple[int, bool]:
    """How many bytes come before the checksum, and whether a checksum was there (and matched)."""
    size = f.seek(0, io.SEEK_END)
    f.seek(max(0, size - _FOOTER_LEN))
    footer = f.read()
    if footer.startswith(FOOTER) and footer.endswith(b"\n") and size >= _FOOTER_LEN:
        length, digest = size - _FOOTER_LEN, footer[len(FOOTER) : -1]
        if _sha256(f, length).encode() != digest:
            raise CheckpointError(f"{path} is corrupt: its checksum does not match its contents")
        return length, True
    if FOOTER in footer:  # a checksum line cut short
        raise CheckpointError(f"{path} is corrupt: its checksum line is cut short")
    return size, False  # format 1, or cut short: torch.load and the version check tell


def read_checkpoint(path: Path, tensors: bool = True, trusted: bool = False) -> dict[str, Any]:
    """The dictionary of ``path``, migrated to ``FORMAT_VERSION``.

    ``tensors=False`` leaves the tensors' bytes unread (their values are then undefined): for a
    caller that wants the counters and settings of a checkpoint whose replay store or buffer is
    gigabytes. The checksum is checked either way.

    ``trusted``: the user trusts where the file came from. Without it, a file that holds more than data,
    or of a format before 4 (whose parts are pickles), raises ``UntrustedCheckpoint`` and runs nothing.

    Raises ``FileNotFoundError`` for a missing file and ``CheckpointError`` for one that is cut
    short, damaged, not a checkpoint, or of a newer format. A file whose checksum matches is not
    damaged: what ``torch.load`` raises on it (a failed allocation, a class it cannot find) goes
    up as it is, so that no caller falls back from a good checkpoint to an older one.
    """
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    skip = torch.serialization.skip_data if skip_data_loads() else None  # else every byte is read
    with path.open("rb") as f, (contextlib.nullcontext() if tensors or skip is None else skip()):
        length, checked = _payload_length(path, f)
        window = _Window(f, length)
        try:
            state = _load_data(io.BufferedReader(window, READ_BUFFER), window, trusted, path)
        except (MemoryError, UntrustedCheckpoint):
            raise
        except Exception as exc:  # cut short, not a torch file, unpickling failed
            if window.error is not None:  # the disk failed, not the file
                raise window.error from None
            if checked:  # the bytes are those written: memory ran short, or this code cannot unpickle them
                raise
            raise CheckpointError(f"{path} cannot be read as a checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(state, dict) or not isinstance(state.get("format_version"), int):
        raise CheckpointError(f"{path} is not a discrl checkpoint (no format version)")
    version = state["format_version"]
    if version < 1:
        raise CheckpointError(f"{path} has no valid checkpoint format ({version})")
    if version > FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format {version}; this discrl reads up to {FORMAT_VERSION}: "
                              f"upgrade discrl")
    if version >= 2 and not checked:
        raise CheckpointError(f"{path} is corrupt: format {version} without its checksum (cut short?)")
    if version < DATA_ONLY and not trusted:
        raise UntrustedCheckpoint(path, f"has checkpoint format {version}, whose parts are Python pickles")
    while version < FORMAT_VERSION:
        state = MIGRATIONS[version](state)
        version = state["format_version"] = version + 1
    return state


def first_good_checkpoint(candidates: Sequence[Path], tensors: bool = True, trusted: bool = False,
                          ) -> tuple[Path, dict[str, Any], list[str]]:
    """The first of ``candidates`` that reads, its dictionary, and one line for each one skipped
    (``tensors`` and ``trusted`` as for ``read_checkpoint``).

    Raises ``CheckpointError`` listing every file tried when none reads, and ``UntrustedCheckpoint`` at
    once for a file that needs trust (an older one is no way round the user's decision).
    """
    skipped: list[str] = []
    for path in candidates:
        if not path.is_file():
            continue
        try:
            return path, read_checkpoint(path, tensors, trusted), skipped
        except UntrustedCheckpoint:
            raise
        except CheckpointError as exc:
            skipped.append(str(exc))
    tried = ", ".join(str(p) for p in candidates)
    raise CheckpointError(f"no readable checkpoint among {tried}" + (f": {'; '.join(skipped)}" if skipped else ""))


def newest_checkpoint(candidates: Sequence[Path], trusted: bool = False) -> tuple[Path, dict[str, Any]]:
    """Of the readable ``candidates``, the one that has trained longest (``num_timesteps``), and its dictionary;
    one warning for each candidate file that is there but does not read, naming the file used instead.

    Raises ``CheckpointError`` with every reason when none reads, ``UntrustedCheckpoint`` at once for a file
    that needs trust (``trusted`` as for ``read_checkpoint``).
    """
    best: tuple[Path, dict[str, Any]] | None = None
    errors: list[str] = []
    unreadable: list[str] = []  # files that are there but do not read
    for path in candidates:
        try:
            state = read_checkpoint(path, trusted=trusted)
        except UntrustedCheckpoint:
            raise
        except (CheckpointError, FileNotFoundError) as exc:
            errors.append(str(exc))
            if path.is_file():  # a missing one is no news (a run before its second save has no previous.pt)
                unreadable.append(str(exc))
            continue
        if best is None or state["num_timesteps"] > best[1]["num_timesteps"]:
            best = (path, state)  # one state in memory at a time besides the one being read
        del state
    if best is None:
        raise CheckpointError("; ".join(errors) or "no checkpoint given")
    for error in unreadable:  # a damaged file beside a good one: said, not passed over in silence
        warnings.warn(f"{error}; using {best[0]}", stacklevel=2)
    return best
