"""``OUT/sweep.json``: what a sweep knows of each of its runs, rewritten atomically as it changes.

Each run: ``state`` (``pending``, ``running``, ``done``, ``stopped``, ``failed``, ``refused``),
``attempts`` (processes started for it, over every sweep of the folder), ``node`` (where the last one
ran), ``last_step`` (its metrics.csv), ``error`` (why it failed or was refused) and ``updated``. A
sweep run again reads it: a run marked failed (its process failed) stays failed unless asked to retry
it, a refused one (its folder could not be continued with the sweep's arguments, or its ``discrl train``
refused the command: exit status 2) is looked at again, and the attempts add up.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

__all__ = ["Manifest", "MANIFEST_NAME", "STATES", "EXIT_REFUSED", "refused_by_an_old_sweep"]

MANIFEST_NAME = "sweep.json"
EXIT_REFUSED = 2  # discrl train's status for a command it refuses (its folder, its arguments), as argparse's
MANIFEST_FORMAT = 1
STATES = ("pending", "running", "done", "stopped", "failed", "refused")


class Manifest:
    """The runs of one sweep folder; ``update`` changes one and writes the file (thread-safe)."""

    def __init__(self, out: Path, backend: str) -> None:
        self.path = out / MANIFEST_NAME
        self.backend = backend
        self.runs: dict[str, dict[str, Any]] = self.read(out)
        self._lock = threading.Lock()

    @staticmethod
    def read(out: Path) -> dict[str, dict[str, Any]]:
        """The runs recorded in ``out/sweep.json`` (none if it is missing or unreadable)."""
        try:
            data = json.loads((out / MANIFEST_NAME).read_text())
        except (OSError, ValueError):
            return {}
        runs = data.get("runs") if isinstance(data, dict) else None
        return {k: dict(v) for k, v in runs.items() if isinstance(v, dict)} if isinstance(runs, dict) else {}

    def add(self, name: str, **fields: Any) -> None:
        """A run of this sweep: the fields it was planned with, its record so far kept."""
        with self._lock:
            record = self.runs.setdefault(name, {"state": "pending", "attempts": 0, "node": None,
                                                 "last_step": 0, "error": None})
            record.update(fields)
            self._write()

    def get(self, name: str) -> dict[str, Any]:
        with self._lock:
            return dict(self.runs.get(name, {}))

    def update(self, name: str, **fields: Any) -> None:
        with self._lock:
            record = self.runs.setdefault(name, {"attempts": 0})
            if fields.pop("attempt", False):
                record["attempts"] = int(record.get("attempts") or 0) + 1
            record.update(fields, updated=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
            self._write()

    def _write(self) -> None:
        """Write to a temporary file, flush it to disk, rename it over the old one: never half a file."""
        data = {"format": MANIFEST_FORMAT, "backend": self.backend, "runs": self.runs}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            with tmp.open("w") as f:
                json.dump(data, f, indent=1, sort_keys=True)
                f.write("\n")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:  # a full disk, an interrupt: the old file stays, and no partial one beside it
            tmp.unlink(missing_ok=True)
            raise


def refused_by_an_old_sweep(entry: dict[str, Any]) -> bool:
    """An entry that a discrl from before the ``refused`` state marked failed for a refusal (exit status 2)."""
    return entry.get("state") == "failed" and str(entry.get("error") or "").startswith(f"exit {EXIT_REFUSED}:")
