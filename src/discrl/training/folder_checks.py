"""What a run folder offers to a model: its newest checkpoint, and whether the model may write there.

A folder holds one run. ``checkpoint_at`` picks the checkpoint to load from it; ``another_run`` tells
a model that is about to write its rows whether the rows already there are another run's.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from discrl.training.run_folder import RunPaths, last_step

__all__ = ["checkpoint_at", "another_run"]


def checkpoint_at(path: Path, trusted: bool = False) -> tuple[Path, dict[str, Any]]:
    """A checkpoint file and its dictionary; for a run folder, of latest.pt, final.pt and previous.pt the
    readable one that trained longest (a run resumed after its final.pt has a newer latest.pt), the first
    of them on a tie: latest.pt holds the replay store and the episodes, to go on exactly.

    ``trusted`` as for ``read_checkpoint``. Raises ``FileNotFoundError`` (nothing there) or ``CheckpointError``
    (none reads; ``UntrustedCheckpoint`` for one that needs trust)."""
    from discrl.training.checkpoint import newest_checkpoint, read_checkpoint

    if not path.is_dir():
        return path, read_checkpoint(path, trusted=trusted)
    paths = RunPaths(path)
    candidates = [c for c in (paths.latest, paths.final, paths.previous) if c.is_file()]
    if not candidates:
        raise FileNotFoundError(f"{path} holds no {paths.final.relative_to(path)} or {paths.latest.relative_to(path)}")
    return newest_checkpoint(candidates, trusted)


def _whose(config: dict[str, Any]) -> dict[str, Any]:
    """What names a run in its config.json: the algorithm, the task, the seed (``None`` where missing)."""
    return {"algo": config.get("algo"), "env_id": config.get("env_id"),
            "seed": (config.get("settings") or {}).get("seed")}


def another_run(paths: RunPaths, config: dict[str, Any], step: int, row_steps: int, loaded: bool) -> str | None:
    """Why a model (its ``config``, at ``step``, a row every ``row_steps``) must not write into ``paths``: the
    folder has rows of another run (another algorithm, task or seed), or, for a model not ``loaded`` from a
    checkpoint into the folder, rows that do not end where the model stands. ``None``: the folder is its own."""
    rows_to = last_step(paths.metrics)
    if not rows_to:
        return None
    try:
        held = json.loads(paths.config.read_text())
    except (OSError, ValueError):
        held = {}  # no evidence of whose the rows are
    theirs, mine = _whose(held), _whose(config)
    if any(value is not None and value != mine[key] for key, value in theirs.items()):
        return (f"{paths.root} holds a run of {theirs['algo']} on {theirs['env_id']} (seed {theirs['seed']}) with "
                f"rows to step {rows_to}, and this model is {mine['algo']} on {mine['env_id']} (seed {mine['seed']})")
    if not loaded and not 0 <= step - rows_to < row_steps:
        return f"{paths.root} holds rows to step {rows_to}, and this model stands at step {step}"
    return None
