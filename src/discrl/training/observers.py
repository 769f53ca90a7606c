"""Observers of the training loop: the run folder's rows, the checkpoint cadence, the progress bar, callbacks.

``Trainer.learn`` runs the iterations and hands every finished metrics row to its observers in
order; what is done with a row (written to metrics.csv, shown on a progress bar, passed to the
user's callback) and between iterations (a checkpoint) lives here, not in the loop. ``PendingRows``
holds the rows back until their evaluations are in, so they reach the observers in order.
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from discrl.common.config import SettingsError
from discrl.common.locks import FolderLock
from discrl.training.background import BackgroundEvaluator, Evaluations, refuse_training_in_a_spawned_import
from discrl.training.callbacks import CallbackLike, as_callback
from discrl.training.evaluation import EvalResult
from discrl.training.folder_checks import another_run
from discrl.training.protocols import Model
from discrl.training.run_folder import METRIC_COLUMNS, RunLogger, RunPaths, last_step

__all__ = ["Observer", "RunFolderRows", "Checkpoints", "ProgressBar", "UserCallback", "run_folder_observers",
           "ObservedLoop", "MAX_WAITING_ROWS"]

MAX_WAITING_ROWS = 2  # background evaluations may lag training by this many rows


class Observer:
    """Hooks of one ``learn`` call; every one optional."""

    def on_start(self, model: Model) -> None:
        """Before the first iteration."""

    def on_row(self, model: Model, row: dict[str, Any], episode_returns: list[float] | None) -> bool | None:
        """A finished row (rows come in iteration order, up to two late); ``False`` stops training."""
        return None

    def settle(self, model: Model) -> bool:
        """Whether every evaluation must be in before ``after_iteration`` of this iteration."""
        return False

    def after_iteration(self, model: Model) -> None:
        """After the rows that this iteration completed."""

    def on_end(self, model: Model) -> None:
        """After the last row, when training reached its target or was stopped."""

    def on_exit(self, model: Model) -> None:
        """When ``learn`` leaves, also by an exception."""


class RunFolderRows(Observer):
    """metrics.csv, eval.csv, TensorBoard and config.json of a run folder; open until ``close``."""

    def __init__(self, paths: RunPaths, tensorboard: bool) -> None:
        self.paths = paths
        self.tensorboard = tensorboard
        self.resume_at: tuple[int, int] | None = None  # (iteration, step) of a checkpoint loaded into the folder
        self.logger: RunLogger | None = None
        self.written_to = 0  # the step of the last row in metrics.csv while this model holds it open

    def on_start(self, model: Model) -> None:
        config, s = model.run_config(), model.settings
        if self.logger is None:  # a new logger writes config.json and cuts rows past resume_at, once
            refused = another_run(self.paths, config, model.num_timesteps, s.n_steps * s.num_envs,
                                  loaded=self.resume_at is not None)
            if refused:
                raise SettingsError(f"{refused}: {self._how_to_go_on()}")
            columns = getattr(model, "metric_columns", METRIC_COLUMNS)  # a peer's are its own
            self.logger = RunLogger(self.paths.root, config, self.tensorboard, resume_at=self.resume_at,
                                    columns=columns)
            self.resume_at, self.written_to = None, last_step(self.paths.metrics)
            return
        rows_to = last_step(self.paths.metrics)
        if rows_to != self.written_to:  # between two learn() calls another writer came
            raise SettingsError(f"{self.paths.root} has rows to step {rows_to} that another writer added since this "
                                f"model's last learn (it wrote to step {self.written_to}): {self._how_to_go_on()}")
        self.logger.write_config(config)  # a later learn() may have stretched the schedule

    def _how_to_go_on(self) -> str:
        saved = next((p for p in (self.paths.latest, self.paths.final) if p.is_file()), None)
        go_on = f"discrl.Trainer.load('{saved}', run_dir='{self.paths.root}'); " if saved else ""
        return f"to go on with the folder's run, load its checkpoint into it ({go_on}discrl train --resume), or give " \
               f"this model another run_dir"

    def on_row(self, model: Model, row: dict[str, Any], episode_returns: list[float] | None) -> None:
        assert self.logger is not None
        self.logger.log(row, episode_returns)
        self.written_to = int(row["global_step"])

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
        # the step of the last latest.pt written in this learn() call: a peer's learn ends between two rows,
        # at its target, so the step, not the iteration, says whether latest.pt is the end
        self.saved_at = -1

    def on_start(self, model: Model) -> None:
        self.saved_at = -1

    def settle(self, model: Model) -> bool:
        every = model.settings.checkpoint_interval
        return bool(every) and model.iteration % every == 0

    def after_iteration(self, model: Model) -> None:
        if self.settle(model):
            self._save_latest(model)

    def on_end(self, model: Model) -> None:
        if self.saved_at != model.num_timesteps:
            self._save_latest(model)
        model.save(self.paths.final)

    def _save_latest(self, model: Model) -> None:
        model.save(self.paths.latest, include_replay=True, previous=self.paths.previous)
        self.saved_at = model.num_timesteps


class ProgressBar(Observer):
    """A tqdm bar over the steps of this ``learn`` call, with the latest evaluation return."""

    def __init__(self) -> None:
        self.bar: Any = None

    def on_start(self, model: Model) -> None:
        from tqdm.auto import tqdm

        samples = model.settings.n_steps * model.settings.num_envs
        iterations = -(-(model.target_timesteps - model.num_timesteps) // samples)  # whole iterations run
        self.bar = tqdm(total=model.num_timesteps + iterations * samples, initial=model.num_timesteps, unit="step",
                        dynamic_ncols=True, desc=f"{model.settings.algo} {model.env_id}")

    def on_row(self, model: Model, row: dict[str, Any], episode_returns: list[float] | None) -> None:
        if row["eval_return"] is not None:
            self.bar.set_postfix(eval_return=f"{row['eval_return']:.1f}", refresh=False)

    def after_iteration(self, model: Model) -> None:
        self.bar.update(model.num_timesteps - self.bar.n)

    def on_exit(self, model: Model) -> None:
        if self.bar is not None:
            self.bar.close()


class UserCallback(Observer):
    """The ``callback`` argument of ``learn``: a ``discrl.Callback``, a function or a list of them."""

    def __init__(self, callback: CallbackLike) -> None:
        self.callback = as_callback(callback)
        self.said_stop = False  # once it returned False it sees no more rows (those in flight still reach the CSVs)

    def on_start(self, model: Model) -> None:
        self.said_stop = False
        self.callback.on_training_start(model)

    def on_row(self, model: Model, row: dict[str, Any], episode_returns: list[float] | None) -> bool | None:
        if self.said_stop:
            return False
        self.said_stop = self.callback.on_iteration(model, row) is False
        return False if self.said_stop else None

    def on_end(self, model: Model) -> None:
        self.callback.on_training_end(model)


def run_folder_observers(run_dir: str | Path, tensorboard: bool) -> tuple[RunFolderRows, Checkpoints]:
    """The two observers that a trainer keeps while its run folder is open."""
    paths = RunPaths(Path(run_dir))
    return RunFolderRows(paths, tensorboard), Checkpoints(paths)


class PendingRows:
    """The trainer's metrics rows in iteration order, each held back until its evaluation is in.

    Rows leave in order, with their evaluation's per-episode returns (``None`` for a row without an
    evaluation), so metrics.csv and eval.csv never skip or reorder an iteration.
    """

    def __init__(self) -> None:
        self._rows: deque[list[Any]] = deque()  # [row, waiting for its evaluation, episode returns]

    def __len__(self) -> int:
        return len(self._rows)

    def add(self, row: dict[str, Any], waiting: bool, episode_returns: list[float] | None = None) -> None:
        self._rows.append([row, waiting, episode_returns])

    def complete(
        self, background: BackgroundEvaluator | None, block: bool
    ) -> list[tuple[dict[str, Any], list[float] | None]]:
        """Fill in the finished evaluations; the rows now complete, oldest first. ``block`` waits for all.

        The time spent waiting (or running queued episodes meanwhile) is added to the newest row's
        ``time_eval_wait``.
        """
        if background is not None:
            for eval_id, result in background.collect(block=False):
                self._fill(eval_id, result)
            if block and background.in_flight:
                waited = time.perf_counter()
                while background.in_flight:
                    for eval_id, result in background.collect(block=True):
                        self._fill(eval_id, result)
                if self._rows:
                    self._rows[-1][0]["time_eval_wait"] += time.perf_counter() - waited
        done = []
        while self._rows and not self._rows[0][1]:
            row, _, returns = self._rows.popleft()
            done.append((row, returns))
        return done

    def _fill(self, eval_id: int, result: EvalResult) -> None:
        mean, returns, steps = result
        for entry in self._rows:
            if entry[0]["iteration"] == eval_id:
                entry[0].update(eval_return=mean, eval_steps=steps)
                entry[1], entry[2] = False, returns
                return
        raise RuntimeError(f"evaluation result for unknown iteration {eval_id}")


class ObservedLoop:
    """What ``Trainer`` and ``PeerTrainer`` share around their iterations: the run folder's observers
    while it is open, the rows on their way to the observers (in order, each once its evaluation is
    in), the wall clock over ``learn`` calls and resumes, and the graceful stop.

    A subclass sets ``run_dir``, ``tensorboard`` and ``evaluations`` and calls ``_init_loop`` when built.
    """

    run_dir: Path | None
    tensorboard: bool
    evaluations: Evaluations
    env_id: str
    settings: Any
    num_timesteps: int
    _frozen_policy: Callable[[], Any]  # the deterministic policy, frozen, as the evaluator runs it

    def _init_loop(self) -> None:
        self._run_folder: RunFolderRows | None = None  # the open run folder's writer and checkpoint cadence
        self._checkpoints: Checkpoints | None = None
        self._resume_at: tuple[int, int] | None = None  # (iteration, step) of a checkpoint loaded into the folder
        self._pending = PendingRows()  # rows whose evaluation is still running
        self._wall_offset = 0.0  # wall time of earlier learn() calls (and of the run before a resume)
        self._clock_start: float | None = None  # perf_counter() at which this learn()'s wall time is 0
        self._stop_requested = False
        self.last_metrics: dict[str, Any] = {}

    def _refuse_learn_arguments(self, total_timesteps: int) -> None:
        """What every ``learn`` refuses first: a call from a module that a spawned process imports (its
        ``if __name__ == "__main__":`` guard missing), and a negative number of steps."""
        refuse_training_in_a_spawned_import()
        if total_timesteps < 0:
            raise SettingsError(f"total_timesteps: must be 0 or more; got {total_timesteps}")

    def _open_run_folder(self) -> None:
        """The run folder's observers, for ``self.run_dir`` as it is now (kept open until ``close``)."""
        if self.run_dir is None or (self._run_folder is not None and self._run_folder.paths.root == self.run_dir):
            return
        if self._run_folder is not None:
            self._run_folder.close()
        self._run_folder, self._checkpoints = run_folder_observers(self.run_dir, self.tensorboard)
        self._run_folder.resume_at, self._resume_at = self._resume_at, None

    def _observers_for(self, progress_bar: bool, callback: CallbackLike) -> list[Observer]:
        """Rows reach metrics.csv, then a due checkpoint is written, then the bar and the callback see them."""
        return [o for o in (self._run_folder, self._checkpoints, ProgressBar() if progress_bar else None,
                            UserCallback(callback)) if o is not None]

    def _learn_observed(self, observers: list[Observer], train: Callable[[], None],
                        keep_rows_on: tuple[type[BaseException], ...] = ()) -> None:
        """``train()`` between the observers' ``on_start`` and ``on_end``, with the wall clock running,
        holding the run folder's lock all the while (``FolderBusy`` if another model or process writes it).

        The rows still waiting for evaluations go to the observers when ``train`` returns; when it
        raises one of ``keep_rows_on``, to the run folder only (its good rows reach the CSV), then on.
        """
        lock = FolderLock(RunPaths(self.run_dir).lock) if self.run_dir is not None else contextlib.nullcontext()
        with lock:
            self._run_observed(observers, train, keep_rows_on)

    def _run_observed(self, observers: list[Observer], train: Callable[[], None],
                      keep_rows_on: tuple[type[BaseException], ...]) -> None:
        self._clock_start = time.perf_counter() - self._wall_offset
        try:
            for o in observers:
                o.on_start(self)
            train()
            self._publish_rest(observers)
        except keep_rows_on:
            self._publish_rest([self._run_folder] if self._run_folder else [])
            raise
        finally:
            self._wall_offset, self._clock_start = self.wall_time, None
            for o in observers:
                o.on_exit(self)
        for o in reversed(observers):  # the callback's on_training_end first, then the final checkpoints
            o.on_end(self)

    def _publish(self, observers: list[Observer]) -> bool:
        """Hand the finished rows to the observers, waiting for evaluations when a checkpoint is due or
        too many rows wait; whether an observer asked to stop."""
        block = any(o.settle(self) for o in observers) or len(self._pending) > MAX_WAITING_ROWS
        rows = self._pending.complete(self.evaluations.background, block)
        self.last_metrics = rows[-1][0] if rows else self.last_metrics
        stop = False
        for o in observers:  # one observer at a time, so a checkpoint comes after the rows and before callbacks
            stop |= any([o.on_row(self, done, returns) is False for done, returns in rows])
            o.after_iteration(self)
        return stop

    def _publish_rest(self, observers: list[Observer]) -> None:
        """Every row still waiting, once its evaluation is in."""
        for done, returns in self._pending.complete(self.evaluations.background, block=True):
            self.last_metrics = done
            for o in observers:
                o.on_row(self, done, returns)

    def evaluate(self, episodes: int | None = None, video_folder: str | Path | None = None,
                 seed: int | None = None) -> EvalResult:
        """Deterministic policy, frozen observation statistics: ``(mean, returns, env steps)``.

        Any number of episodes gets the protocol's per-episode cap, ``eval_max_steps // eval_episodes``.
        Episode i starts from ``reset(seed + i)``: with the same ``seed``, every model is evaluated from
        the same starts; by default from the run's next evaluation seed, as the protocol's next evaluation
        would be. ``video_folder``: each episode is filmed there too, as
        ``ALGO_TASK_sSEED_stepN-episode-i.mp4`` (needs ``discrl[video]``).
        """
        s = self.settings
        video = None
        if video_folder is not None:
            video = (video_folder, f"{s.algo}_{self.env_id.split(':')[-1].replace('/', '-')}_s{s.seed}"
                                   f"_step{self.num_timesteps}")
        return self.evaluations.run(self._frozen_policy(), episodes or s.eval_episodes, video, seed)

    def request_stop(self) -> None:
        """Make ``learn`` return after the current iteration, a peer's after its current row (safe from a
        signal handler or another thread).

        The iteration is logged and, in a run folder, ``latest.pt`` is written as at the end of a run.
        """
        self._stop_requested = True

    @property
    def wall_time(self) -> float:
        """Seconds of training so far, over every ``learn`` call (and the run before a resume)."""
        return self._wall_offset if self._clock_start is None else time.perf_counter() - self._clock_start
