"""What every tracker shares: a ``Callback`` whose failures never stop training, the tracker run's id kept in
the run folder (``tracking.json``) so that a resumed run logs to the same tracker run, and the run's
parameters, metrics and artefacts as the trackers take them."""

from __future__ import annotations

import json
import math
import tempfile
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from discrl.training.callbacks import Callback
from discrl.training.protocols import Model
from discrl.training.run_folder import RunPaths

__all__ = ["Tracker", "TrackerMissing", "flat_params", "numeric_metrics", "read_record", "write_record"]


class TrackerMissing(ImportError):
    """A tracker's package is not installed: the message names the extra that installs it."""


def read_record(run_dir: Path | None) -> dict[str, dict[str, Any]]:
    """The run folder's ``tracking.json``: each tracker's name and what finds its run again (empty without one)."""
    if run_dir is None or not RunPaths(run_dir).tracking.is_file():
        return {}
    try:
        record = json.loads(RunPaths(run_dir).tracking.read_text())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def write_record(run_dir: Path | None, name: str, entry: dict[str, Any]) -> None:
    """Keep ``entry`` (a tracker run's id and where it lives) under ``name`` in ``tracking.json``."""
    if run_dir is None:
        return
    record = read_record(run_dir)
    record[name] = entry
    path = RunPaths(run_dir).tracking
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(path)


def flat_params(config: dict[str, Any]) -> dict[str, str]:
    """The resolved settings of ``run_config()`` as a tracker's parameters: ``algo``, ``env_id``,
    ``schedule_timesteps`` and each setting by name (values as text, as MLflow keeps them)."""
    params = {key: str(config[key]) for key in ("algo", "env_id", "schedule_timesteps") if key in config}
    for key, value in config.get("settings", {}).items():
        params[key] = json.dumps(value) if isinstance(value, (dict, list)) else str(value)
    return params


def numeric_metrics(row: dict[str, Any]) -> dict[str, float]:
    """A metrics row's finite numbers (a row without an evaluation has no ``eval_return``)."""
    out = {}
    for key, value in row.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if math.isfinite(value):
            out[key] = float(value)
    return out


class Tracker(Callback):
    """A callback that logs a run to an experiment tracker; ``discrl.trackers.MLflow`` and ``WandB`` are two.

    A subclass implements ``start`` (open or reopen the tracker run, given its record in ``tracking.json`` or
    ``None``; return the record to keep), ``log`` (one row's metrics at its global step), ``store`` (a
    file as an artefact) and ``finish`` (told whether the run reached the end of its schedule, or stopped
    before it, by a signal or ``--stop-after``, to go on later). Whatever one of them raises is one
    warning, after which the tracker is off for the rest of the ``learn`` call: training and the run
    folder's CSVs go on as if there were no tracker.
    """

    name = "tracker"

    def __init__(self) -> None:
        self.failed = False

    def start(self, model: Model, record: dict[str, Any] | None) -> dict[str, Any]:
        raise NotImplementedError

    def log(self, metrics: dict[str, float], step: int) -> None:
        raise NotImplementedError

    def store(self, path: Path) -> None:
        raise NotImplementedError

    def finish(self, schedule_done: bool) -> None:
        raise NotImplementedError

    def _safely(self, what: str, fn: Callable[[], Any]) -> Any:
        if self.failed:
            return None
        try:
            return fn()
        except Exception as exc:
            self.failed = True
            warnings.warn(f"discrl: {self.name} tracking stopped ({what}: {type(exc).__name__}: {exc}); training "
                          f"goes on and the run folder's CSVs stay complete", RuntimeWarning, stacklevel=2)
            return None

    def on_training_start(self, model: Model) -> None:
        self.failed = False
        record = read_record(model.run_dir).get(self.name)
        entry = self._safely("starting its run", lambda: self.start(model, record))
        if entry is not None:
            self._safely("keeping its run id", lambda: write_record(model.run_dir, self.name, entry))

    def on_iteration(self, model: Model, metrics: dict[str, Any]) -> bool | None:
        step = int(metrics.get("global_step", model.num_timesteps))
        self._safely(f"logging step {step}", lambda: self.log(numeric_metrics(metrics), step))
        return None

    def on_training_end(self, model: Model) -> None:
        if model.run_dir is not None:
            for path in _artefacts(model.run_dir):
                self._safely(f"storing {path.name}", lambda p=path: self.store(p))
        self._safely("finishing its run", lambda: self.finish(model.num_timesteps >= model.schedule_timesteps))


def _artefacts(run_dir: Path) -> Iterator[Path]:
    """config.json and the learning curve, drawn from the run folder's CSVs as ``discrl plot`` draws it."""
    paths = RunPaths(run_dir)
    if paths.config.is_file():
        yield paths.config
    with _curve(run_dir) as curve:
        if curve is not None:
            yield curve


@contextmanager
def _curve(run_dir: Path) -> Iterator[Path | None]:
    from discrl.analysis.plotting import plot_runs

    with tempfile.TemporaryDirectory() as tmp:
        try:
            curve = plot_runs([run_dir], Path(tmp) / "curve.png")
        except Exception as exc:  # a run without an evaluation yet has no curve
            warnings.warn(f"discrl: no learning curve to store ({type(exc).__name__}: {exc})", RuntimeWarning,
                          stacklevel=2)
            curve = None
        yield curve
