"""Experiment trackers as training callbacks: ``MLflow`` and ``WandB`` (``discrl train --track mlflow``).

    from discrl import DISC
    from discrl.trackers import MLflow

    DISC("Hopper-v5", run_dir="runs/hopper").learn(1_000_000, callback=MLflow(experiment="hopper"))
"""

from __future__ import annotations

from discrl.trackers.base import Tracker, TrackerMissing
from discrl.trackers.mlflow_tracker import MLflow
from discrl.trackers.wandb_tracker import WandB

__all__ = ["Tracker", "TrackerMissing", "MLflow", "WandB", "TRACKERS", "make_trackers"]

TRACKERS: dict[str, type[Tracker]] = {"mlflow": MLflow, "wandb": WandB}


def make_trackers(names: list[str]) -> list[Tracker]:
    """One tracker per name in ``TRACKERS`` (each once), with its defaults and environment variables.

    ``TrackerMissing`` if a tracker's package is not installed, ``KeyError`` for an unknown name.
    """
    return [TRACKERS[name]() for name in dict.fromkeys(names)]
