"""``discrl.trackers.MLflow``: a run's settings, metrics rows, evaluations and files in an MLflow tracking
store (a local file or SQLite store, or an ``mlflow server``), through ``MlflowClient`` so that runs trained
side by side in one process never share MLflow's global active run."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from discrl.trackers.base import Tracker, TrackerMissing, flat_params
from discrl.training.protocols import Model

__all__ = ["MLflow"]

_PARAMS_PER_CALL = 100  # MLflow's limit on parameters in one log_batch


def _client_class() -> Any:
    try:
        from mlflow.tracking import MlflowClient
    except ImportError:
        raise TrackerMissing("MLflow tracking needs MLflow: pip install 'discrl[mlflow]'") from None
    return MlflowClient


class MLflow(Tracker):
    """Log a run to MLflow: the resolved settings as parameters, every metrics row at its global step (an
    evaluation's return as ``eval_return``), and at the end ``config.json`` and the learning curve as
    artefacts. The MLflow run's id is kept in the run folder's ``tracking.json``, so a resumed run logs to
    the same MLflow run.

    Args:
        tracking_uri: where the store is: a URL (``http://127.0.0.1:5000``), ``sqlite:///mlflow.db`` or a
            folder; by default ``MLFLOW_TRACKING_URI`` or MLflow's own default.
        experiment: the experiment's name; by default ``MLFLOW_EXPERIMENT_NAME`` or ``discrl``.
        run_name: by default the run folder's name (or ``ALGO_TASK_sSEED`` without a folder).
        tags: added to the MLflow run.
    """

    name = "mlflow"

    def __init__(self, tracking_uri: str | None = None, experiment: str | None = None, run_name: str | None = None,
                 tags: dict[str, str] | None = None) -> None:
        super().__init__()
        import os

        _client_class()  # the package is there, or TrackerMissing now rather than mid-run (no store opened yet)
        self.tracking_uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI")
        self.experiment = experiment or os.environ.get("MLFLOW_EXPERIMENT_NAME") or "discrl"
        self.run_name, self.tags = run_name, dict(tags or {})
        self.client: Any = None
        self.run_id: str | None = None

    def start(self, model: Model, record: dict[str, Any] | None) -> dict[str, Any]:
        self.client = _client_class()(tracking_uri=self.tracking_uri)
        if record and record.get("run_id"):
            self.client.update_run(record["run_id"], status="RUNNING")
            self.run_id = record["run_id"]
            return record
        found = self.client.get_experiment_by_name(self.experiment)
        experiment_id = found.experiment_id if found is not None else self.client.create_experiment(self.experiment)
        s = model.settings
        name = self.run_name or (model.run_dir.name if model.run_dir else f"{s.algo}_{model.env_id}_s{s.seed}")
        tags = {"discrl.run_dir": str(model.run_dir or ""), **self.tags}
        self.run_id = self.client.create_run(experiment_id, run_name=name, tags=tags).info.run_id
        self._log_params(flat_params(model.run_config()))
        return {"run_id": self.run_id, "tracking_uri": self.client.tracking_uri, "experiment": self.experiment}

    def _log_params(self, params: dict[str, str]) -> None:
        from mlflow.entities import Param

        items = [Param(key, value) for key, value in params.items()]
        for at in range(0, len(items), _PARAMS_PER_CALL):
            self.client.log_batch(self.run_id, params=items[at:at + _PARAMS_PER_CALL])

    def log(self, metrics: dict[str, float], step: int) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self.client.log_batch(self.run_id, metrics=[Metric(key, value, now, step) for key, value in metrics.items()])

    def store(self, path: Path) -> None:
        self.client.log_artifact(self.run_id, str(path))

    def finish(self, schedule_done: bool) -> None:
        self.client.set_terminated(self.run_id, status="FINISHED" if schedule_done else "KILLED")
