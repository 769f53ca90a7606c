"""Checkpoint files: a dictionary written atomically and read back with its format version checked.

What goes into the dictionary is the trainer's business (``Trainer.state_dict``); this module
knows only the file: the temporary file and rename that keep the old checkpoint whole if a save
is interrupted, the format version every checkpoint carries, and the migrations that bring an
older version's dictionary up to date, so that long runs resume across upgrades.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

__all__ = ["FORMAT_VERSION", "CheckpointError", "write_checkpoint", "read_checkpoint"]

FORMAT_VERSION = 1

# version -> the function that turns that version's dictionary into the next version's
MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {}


class CheckpointError(ValueError):
    """A file that is not a checkpoint this discrl can read; the message says which and why."""


def write_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Write ``state`` with the format version, atomically: a crash never leaves half a checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save({"format_version": FORMAT_VERSION, **state}, tmp)
        os.replace(tmp, path)
    except BaseException:  # a full disk, an interrupt: the old checkpoint stays, no half-written file beside it
        tmp.unlink(missing_ok=True)
        raise


def read_checkpoint(path: Path, mmap: bool = False) -> dict[str, Any]:
    """The dictionary of ``path``, migrated to ``FORMAT_VERSION``; ``mmap`` reads tensors lazily.

    Raises ``FileNotFoundError`` for a missing file and ``CheckpointError`` for one that is not a
    checkpoint or comes from a newer discrl.
    """
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False, mmap=mmap)
    except Exception as exc:  # truncated, not a torch file, unpickling failed
        raise CheckpointError(f"{path} cannot be read as a checkpoint: {type(exc).__name__}: {exc}") from None
    if not isinstance(state, dict) or not isinstance(state.get("format_version"), int):
        raise CheckpointError(f"{path} is not a discrl checkpoint (no format version)")
    version = state["format_version"]
    if version > FORMAT_VERSION:
        raise CheckpointError(f"{path} has checkpoint format {version}; this discrl reads up to {FORMAT_VERSION}: "
                              f"upgrade discrl")
    while version < FORMAT_VERSION:
        state = MIGRATIONS[version](state)
        version = state["format_version"] = version + 1
    return state
