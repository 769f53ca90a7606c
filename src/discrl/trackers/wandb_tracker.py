"""``discrl.trackers.WandB``: a run's settings, metrics rows, evaluations and files in Weights & Biases
(online, or offline with ``WANDB_MODE=offline`` and ``wandb sync`` later)."""

from __future__ import annotations

import secrets
import string
from pathlib import Path
from typing import Any

from discrl.trackers.base import Tracker, TrackerMissing, flat_params
from discrl.training.protocols import Model

__all__ = ["WandB"]


def _wandb() -> Any:
    try:
        import wandb
    except ImportError:
        raise TrackerMissing("W&B tracking needs wandb: pip install 'discrl[wandb]'") from None
    return wandb


def _new_id() -> str:
    return "".join(secrets.choice(string.ascii_lowercase + string.digits) for _ in range(8))


class WandB(Tracker):
    """Log a run to Weights & Biases: the resolved settings as its config, every metrics row against
    ``global_step`` (an evaluation's return as ``eval_return``), and at the end ``config.json`` and the
    learning curve as files of the run. The W&B run's id is kept in the run folder's ``tracking.json``,
    and a resumed run continues that W&B run (``resume="allow"``).

    Args:
        project: by default ``WANDB_PROJECT`` or ``discrl``.
        entity: the team or user; by default W&B's own.
        name: by default the run folder's name (or ``ALGO_TASK_sSEED`` without a folder).
        mode: ``online``, ``offline`` or ``disabled``; by default ``WANDB_MODE`` or W&B's own.
        **init_kwargs: passed on to ``wandb.init`` (``group``, ``tags``, ``dir``, ...).
    """

    name = "wandb"

    def __init__(self, project: str | None = None, entity: str | None = None, name: str | None = None,
                 mode: str | None = None, **init_kwargs: Any) -> None:
        super().__init__()
        import os

        _wandb()  # the package is there, or TrackerMissing now rather than mid-run
        self.project = project or os.environ.get("WANDB_PROJECT") or "discrl"
        self.entity, self.run_name, self.mode, self.init_kwargs = entity, name, mode, init_kwargs
        self.run: Any = None

    def start(self, model: Model, record: dict[str, Any] | None) -> dict[str, Any]:
        wandb = _wandb()
        run_id = (record or {}).get("id") or _new_id()
        s = model.settings
        name = self.run_name or (model.run_dir.name if model.run_dir else f"{s.algo}_{model.env_id}_s{s.seed}")
        self.run = wandb.init(project=(record or {}).get("project", self.project), entity=self.entity, id=run_id,
                              name=name, mode=self.mode, resume="allow", reinit="create_new",
                              config=flat_params(model.run_config()), **self.init_kwargs)
        self.run.define_metric("global_step")
        self.run.define_metric("*", step_metric="global_step")
        return {"id": self.run.id, "project": self.run.project}

    def log(self, metrics: dict[str, float], step: int) -> None:
        self.run.log({**metrics, "global_step": step})

    def store(self, path: Path) -> None:
        self.run.save(str(path), base_path=str(path.parent), policy="now")

    def finish(self, schedule_done: bool) -> None:
        if not schedule_done:
            self.run.mark_preempting()  # stopped to go on later: W&B shows it as preempted, not as finished
        self.run.finish()
        self.run = None
