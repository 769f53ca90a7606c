"""One trial of ``discrl tune``, in a process of its own (``python -m discrl.sweeps.tune_trial``).

It trains one run folder per seed through the normal trainer (so ``config.json`` holds the trial's
settings), going on from a folder's ``checkpoints/latest.pt`` where an earlier attempt left one.
During the first seed's run a callback reports each evaluation to the study and asks the pruner: a
pruned run stops after that iteration's row and its checkpoint, as any callback's stop does. Then it
tells the study the objective (the mean over the seeds), ``PRUNED``, ``FAIL`` (the run failed by
itself) or, stopped by a signal, fails the trial for a retry. The storage URL comes in the environment
(``STORAGE_ENV``), so that a password never shows in a process list.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import socket
import sys
from pathlib import Path
from typing import Any

from discrl.training.callbacks import Callback

__all__ = ["STORAGE_ENV", "EXIT_STOPPED", "PruningCallback", "objective_of", "run_dir_of", "trial_command", "main"]

STORAGE_ENV = "DISCRL_TUNE_STORAGE"
EXIT_STOPPED = 3  # stopped by a signal, its trial failed for a retry
REPORTS = 100  # the schedule's grid of pruning steps: trials with other n_steps still report at the same steps


def objective_of(returns: list[float], objective: str) -> float:
    """A run's objective from its evaluation returns: their maximum (``max-average``) or the last (``final``)."""
    if not returns:
        return math.nan
    return float(max(returns)) if objective == "max-average" else float(returns[-1])


def run_dir_of(out: Path, name: str, seed: int, seeds: tuple[int, ...]) -> Path:
    """A trial's run folder for ``seed``: ``OUT/trial_0007``, or ``OUT/trial_0007/s1`` with several seeds."""
    return out / name if len(seeds) == 1 else out / name / f"s{seed}"


class PruningCallback(Callback):
    """Reports the objective so far at each evaluation (on the schedule's grid of ``REPORTS`` steps) and
    stops training once the pruner says so."""

    def __init__(self, trial: Any, objective: str, timesteps: int, returns: list[float]) -> None:
        self.trial, self.objective = trial, objective
        self.grid = max(1, timesteps // REPORTS)
        self.returns = list(returns)  # an earlier attempt's evaluations, from the run folder
        self.reported = -1
        self.pruned = False

    def on_iteration(self, model: Any, metrics: dict[str, Any]) -> bool | None:
        value = metrics.get("eval_return")
        if value is None or not math.isfinite(float(value)):
            return None
        self.returns.append(float(value))
        step = int(metrics["global_step"]) // self.grid * self.grid
        if step <= self.reported:
            return None
        self.reported = step
        self.trial.report(objective_of(self.returns, self.objective), step)
        if self.trial.should_prune():
            self.pruned = True
            return False
        return None


def _model(spec: Any, params: dict[str, Any], seed: int, run_dir: Path, threads: int) -> Any:
    """The trainer of one run: from the folder's newest good checkpoint, else new (a folder that stopped before
    its first checkpoint starts over: the same seed makes the same rows)."""
    from discrl.algorithms import trainer_class
    from discrl.training.checkpoint import first_good_checkpoint
    from discrl.training.run_folder import RunPaths
    from discrl.training.trainer import Trainer

    paths = RunPaths(run_dir)
    if paths.has_checkpoint():
        for partial in paths.checkpoints.glob("*.tmp"):  # a write that a kill cut short
            partial.unlink(missing_ok=True)
        path, state, _ = first_good_checkpoint(paths.resumable)
        return Trainer.from_state_dict(state, run_dir=run_dir, source=path)
    if run_dir.exists() and not paths.holds_nothing():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    return trainer_class(spec.algo)(spec.env_id, settings=spec.settings(params, seed, threads), run_dir=run_dir)


def train_one(spec: Any, params: dict[str, Any], seed: int, run_dir: Path, threads: int,
              callback: PruningCallback | None) -> str:
    """Bring one run to the schedule's end: ``done``, ``pruned`` or ``stopped`` (by a signal)."""
    from discrl.common.signals import GracefulStop
    from discrl.training.run_folder import RunPaths

    if RunPaths(run_dir).final.is_file():
        return "done"
    model = _model(spec, params, seed, run_dir, threads)
    try:
        remaining = spec.timesteps - model.num_timesteps
        if remaining > 0:
            with GracefulStop(model) as stop:
                fresh = model.num_timesteps == 0
                model.learn(remaining, callback=callback, reset_num_timesteps=fresh, schedule_timesteps=spec.timesteps)
            if callback is not None and callback.pruned:
                return "pruned"
            if stop.signum is not None and model.num_timesteps < spec.timesteps:
                return "stopped"
    finally:
        model.close()
    return "done"


def _returns(run_dir: Path) -> list[float]:
    from discrl.analysis.runs import read_eval

    return [float(r) for r in read_eval(run_dir)[1]] if run_dir.is_dir() else []


def _run_trial(storage: Any, study: Any, number: int, out: Path, threads: int) -> int:
    """Every seed's run of trial ``number``, then what it came to told to the study; the exit status."""
    import optuna

    from discrl.sweeps.tune_space import TuneSpec
    from discrl.sweeps.tune_store import fail_for_retry, heartbeat, trial_id
    from discrl.training.envs import EnvFailure
    from discrl.training.trainer import TrainingDiverged

    spec = TuneSpec.from_attr(study.user_attrs["discrl"])
    tid = trial_id(storage, study, number)
    frozen = storage.get_trial(tid)
    if frozen.state != optuna.trial.TrialState.RUNNING:
        return 0  # finished meanwhile (an earlier attempt of a retried task told it)
    storage.set_trial_user_attr(tid, "pid", os.getpid())
    storage.set_trial_user_attr(tid, "node", socket.gethostname())
    trial = optuna.trial.Trial(study, tid)
    values = []
    with heartbeat(storage, tid):
        try:
            for i, seed in enumerate(spec.seeds):
                run_dir = run_dir_of(out, frozen.user_attrs["run_dir"], seed, spec.seeds)
                callback = PruningCallback(trial, spec.objective, spec.timesteps, _returns(run_dir)) if i == 0 else None
                ended = train_one(spec, frozen.params, seed, run_dir, threads, callback)
                if ended == "stopped":
                    fail_for_retry(storage, study, frozen, "stopped by a signal")
                    return EXIT_STOPPED
                if ended == "pruned":
                    study.tell(number, state=optuna.trial.TrialState.PRUNED)
                    return 0
                values.append(objective_of(_returns(run_dir), spec.objective))
        except (TrainingDiverged, EnvFailure) as exc:
            storage.set_trial_user_attr(tid, "error", f"{type(exc).__name__}: {exc}")
            study.tell(number, state=optuna.trial.TrialState.FAIL)
            print(f"discrl: trial {number} failed: {exc}", file=sys.stderr)
            return 1
        value = sum(values) / len(values)
        if not math.isfinite(value):
            storage.set_trial_user_attr(tid, "error", "no evaluation to measure")
            study.tell(number, state=optuna.trial.TrialState.FAIL)
            return 1
        study.tell(number, value)
    return 0


def trial_command(study_name: str, number: int, out: Path, threads: int, pruner: str) -> list[str]:
    """The command line of trial ``number``'s process (the storage URL goes in ``STORAGE_ENV``)."""
    return [sys.executable, "-m", "discrl.sweeps.tune_trial", "--study", study_name, "--trial", str(number),
            "--out", str(out), "--threads", str(threads), "--pruner", pruner]


def main(argv: list[str] | None = None) -> int:
    from discrl.common.signals import end_with_parent
    from discrl.sweeps.tune_space import TuneSpec
    from discrl.sweeps.tune_store import import_optuna, make_pruner, open_storage

    end_with_parent()  # a trial ends (with a checkpoint) with the driver that started it
    if os.getcwd() not in sys.path:  # `--env module:EnvId` finds the module here, as discrl train does
        sys.path.append(os.getcwd())
    parser = argparse.ArgumentParser(prog="discrl.sweeps.tune_trial")
    parser.add_argument("--study", required=True)
    parser.add_argument("--trial", type=int, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--pruner", default="median")
    args = parser.parse_args(argv)
    optuna = import_optuna()
    storage = open_storage(os.environ[STORAGE_ENV])
    spec = TuneSpec.from_attr(optuna.load_study(study_name=args.study, storage=storage).user_attrs["discrl"])
    study = optuna.load_study(study_name=args.study, storage=storage, pruner=make_pruner(args.pruner, spec.timesteps))
    return _run_trial(storage, study, args.trial, args.out, args.threads)


if __name__ == "__main__":
    sys.exit(main())
