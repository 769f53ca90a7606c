"""Observers of the training loop: the run folder's rows, the checkpoint cadence, the progress bar, callbacks.

``Trainer.learn`` runs the iterations and hands every finished metrics row to its observers in
order; what is done with a row (written to metrics.csv, shown on a progress bar, passed to the
user's callback) and between iterations (a checkpoint) lives here, not in the loop.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from discrl.callbacks import CallbackLike, as_callback
from discrl.run_folder import METRIC_COLUMNS, RunLogger, RunPaths

if TYPE_CHECKING:
    from discrl.trainer import Trainer

__all__ = ["Observer", "RunFolderRows", "Checkpoints", "ProgressBar", "UserCallback", "run_folder_observers"]


class Observer:
    """Hooks of one ``learn`` call; every one optional."""

    def on_start(self, model: Trainer) -> None:
        """Before the first iteration."""

    def on_row(self, model: Trainer, row: dict[str, Any], episode_returns: list[float] | None) -> bool | None:
        """A finished row (rows come in iteration order, up to two late); ``False`` stops training."""
        return None

    def settle(self, model: Trainer) -> bool:
        """Whether every evaluation must be in before ``after_iteration`` of this iteration."""
        return False

    def after_iteration(self, model: Trainer) -> None:
        """After the rows that this iteration completed."""

    def on_end(self, model: Trainer) -> None:
        """After the last row, when training reached its target or was stopped."""

    def on_exit(self, model: Trainer) -> None:
        """When ``learn`` leaves, also by an exception."""


class RunFolderRows(Observer):
    """metrics.csv, eval.csv, TensorBoard and config.json of a run folder; open until ``close``."""

    def __init__(self, paths: RunPaths, tensorboard: bool) -> None:
        self.paths = paths
        self.tensorboard = tensorboard
        self.resume_at: tuple[int, int] | None = None  # (iteration, step) of a checkpoint loaded into the folder
        self.logger: RunLogger | None = None

    def on_start(self, model: Trainer) -> None:
        if self.logger is None:  # a new logger writes config.json and cuts rows past resume_at, once
            columns = getattr(model, "metric_columns", METRIC_COLUMNS)  # a peer's are its own
            self.logger = RunLogger(self.paths.root, model.run_config(), self.tensorboard, resume_at=self.resume_at,
                                    columns=columns)
            self.resume_at = None
        else:  # a later learn() may have stretched the schedule
            self.logger.write_config(model.run_config())

    def on_row(self, model: Trainer, row: dict[str, Any], episode_returns: list[float] | None) -> None:
        assert self.logger is not None
        self.logger.log(row, episode_returns)

    def close(self) -> None:
        if self.logger is not None:
            self.logger.close()
            self.logger = None


class Checkpoints(Observer):
    """``latest.pt`` (with the replay store, for ``--resume``) every ``every`` iterations and at the end;
    ``final.pt`` at the end. A checkpoint is written after its iteration's rows, with no evaluation
    in flight, so resuming from it loses no row."""

    def __init__(self, paths: RunPaths) -> None:
        self.paths = paths
        self.saved_at = -1  # the iteration of the last latest.pt written in this learn() call

    def on_start(self, model: Trainer) -> None:
        self.saved_at = -1

    def settle(self, model: Trainer) -> bool:
        every = model.settings.checkpoint_interval
        return bool(every) and model.iteration % every == 0

    def after_iteration(self, model: Trainer) -> None:
        if self.settle(model):
            self._save_latest(model)

    def on_end(self, model: Trainer) -> None:
        if self.saved_at != model.iteration:
            self._save_latest(model)
        model.save(self.paths.final)

    def _save_latest(self, model: Trainer) -> None:
        model.save(self.paths.latest, include_replay=True, previous=self.paths.previous)
        self.saved_at = model.iteration


class ProgressBar(Observer):
    """A tqdm bar over the steps of this ``learn`` call, with the latest evaluation return."""

    def __init__(self) -> None:
        self.bar: Any = None

    def on_start(self, model: Trainer) -> None:
        from tqdm.auto import tqdm

        samples = model.settings.n_steps * model.settings.num_envs
        iterations = -(-(model.target_timesteps - model.num_timesteps) // samples)  # whole iterations run
        self.bar = tqdm(total=model.num_timesteps + iterations * samples, initial=model.num_timesteps, unit="step",
                        dynamic_ncols=True, desc=f"{model.settings.algo} {model.env_id}")

    def on_row(self, model: Trainer, row: dict[str, Any], episode_returns: list[float] | None) -> None:
        if row["eval_return"] is not None:
            self.bar.set_postfix(eval_return=f"{row['eval_return']:.1f}", refresh=False)

    def after_iteration(self, model: Trainer) -> None:
        self.bar.update(model.num_timesteps - self.bar.n)

    def on_exit(self, model: Trainer) -> None:
        if self.bar is not None:
            self.bar.close()


class UserCallback(Observer):
    """The ``callback`` argument of ``learn``: a ``discrl.Callback``, a function or a list of them."""

    def __init__(self, callback: CallbackLike) -> None:
        self.callback = as_callback(callback)

    def on_start(self, model: Trainer) -> None:
        self.callback.on_training_start(model)

    def on_row(self, model: Trainer, row: dict[str, Any], episode_returns: list[float] | None) -> bool | None:
        return self.callback.on_iteration(model, row)

    def on_end(self, model: Trainer) -> None:
        self.callback.on_training_end(model)


def run_folder_observers(run_dir: str | Path, tensorboard: bool) -> tuple[RunFolderRows, Checkpoints]:
    """The two observers that a trainer keeps while its run folder is open."""
    paths = RunPaths(Path(run_dir))
    return RunFolderRows(paths, tensorboard), Checkpoints(paths)
