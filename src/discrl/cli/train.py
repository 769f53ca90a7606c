"""``discrl train`` (new runs, resumes, runs started over), ``eval`` and ``pack``: the commands that open a model."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from discrl.algorithms import ALGORITHMS, settings_class
from discrl.cli.common import (
    CONFIG_HELP,
    TRUST_HELP,
    FolderInUse,
    RunFailed,
    UsageError,
    non_negative,
    non_negative_steps,
    positive,
    positive_steps,
    writable_folder,
)
from discrl.cli.config_file import apply_config
from discrl.common.signals import GracefulStop
from discrl.training.run_folder import RunPaths, config_to_start_over, last_step, write_error


def _trackers(names: list[str] | None, run_dir: Path | None = None) -> list:
    """``--track``'s trackers, and on a resume also those that the run folder's tracking.json names, so that
    the run goes on logging to the same tracker runs; a tracker whose package is missing is one line."""
    from discrl.trackers import TRACKERS, TrackerMissing, make_trackers
    from discrl.trackers.base import read_record

    kept = [name for name in read_record(run_dir) if name in TRACKERS] if run_dir is not None else []
    try:
        return make_trackers([*(names or []), *kept])
    except TrackerMissing as exc:
        raise UsageError(str(exc)) from None


def _learn(model, steps: int, **kwargs) -> int | None:  # noqa: ANN001 - a Trainer, imported lazily
    """Train, closing the model in any case; the signal number if a signal ended it before its target."""
    from discrl.common.config import SettingsError
    from discrl.training.envs import EnvFailure
    from discrl.training.trainer import TrainingDiverged

    try:
        with GracefulStop(model) as stop:
            model.learn(steps, **kwargs)
    except (TrainingDiverged, EnvFailure) as exc:
        what = "training diverged" if isinstance(exc, TrainingDiverged) else "the environment failed"
        _error_txt(model, exc)
        raise RunFailed(f"{what}: {exc}") from None
    except SettingsError as exc:  # refused before it trained (the folder, as it stands)
        raise UsageError(str(exc)) from None
    except Exception as exc:
        _error_txt(model, exc)
        raise
    finally:
        model.close()
    return stop.signum if model.num_timesteps < model.target_timesteps else None  # a late signal changes nothing


def _error_txt(model, exc: BaseException) -> None:  # noqa: ANN001 - a Trainer
    if model.run_dir is not None:
        write_error(RunPaths(model.run_dir), model.num_timesteps, model.iteration + 1, exc)


def _stopped(model, run_dir: Path, signum: int) -> int:  # noqa: ANN001 - a Trainer
    print(f"discrl: stopped at step {model.num_timesteps} of {model.target_timesteps}; "
          f"continue with: discrl train --resume {run_dir}", file=sys.stderr)
    return 128 + signum  # the shell's convention for a process ended by a signal


def _default_out(algo: str, env_id: str, seed: int) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{algo}_{env_id}_s{seed}_{stamp}"


def _open_for_resume(run_dir: Path, trusted: bool = False):  # noqa: ANN202 - a Trainer, imported lazily
    """The run's trainer from ``latest.pt``, or from ``previous.pt`` (with a warning) if that one is damaged."""
    from discrl.common.config import SettingsError
    from discrl.training.checkpoint import CheckpointError, first_good_checkpoint
    from discrl.training.envs import EnvError
    from discrl.training.trainer import Trainer

    paths = RunPaths(run_dir)
    if not paths.has_checkpoint():
        raise UsageError(f"{run_dir} has no {paths.latest.relative_to(run_dir)} to resume from")
    for partial in paths.checkpoints.glob("*.tmp"):  # a write that a kill cut short
        partial.unlink(missing_ok=True)
    try:
        path, state, skipped = first_good_checkpoint(paths.resumable, trusted=trusted)
    except CheckpointError as exc:
        raise UsageError(str(exc)) from None
    for line in skipped:
        print(f"discrl: warning: {line}; resuming from {path}", file=sys.stderr)
    if path != paths.latest and paths.latest.is_file():  # else the next save would keep it as previous.pt
        os.replace(paths.latest, paths.latest.with_name(paths.latest.name + ".damaged"))
    if paths.config.is_file():
        config = json.loads(paths.config.read_text())
        ran, held = (config.get("algo"), config.get("env_id")), (state.get("algo"), state.get("env_id"))
        if ran != held:
            raise UsageError(f"{path} holds {held[0]} on {held[1]}, but {run_dir} is a run of {ran[0]} on {ran[1]}")
    try:
        return Trainer.from_state_dict(state, run_dir=run_dir, source=path)
    except (SettingsError, EnvError, ValueError) as exc:  # e.g. a run trained on a GPU, resumed without one
        raise UsageError(f"{path}: {exc}") from None


def cmd_train(args: argparse.Namespace) -> int:
    """Train a new run or resume one, holding the run folder's lock all the while (one writer per folder)."""
    from discrl.common.locks import FolderBusy, FolderLock

    if args.resume:
        given = [flag for flag, value in (("--algo", args.algo), ("--env", args.env), ("--seed", args.seed),
                                          ("--timesteps", args.timesteps), ("--set", args.set),
                                          ("--threads", args.threads), ("--out", args.out),
                                          ("--config", args.config)) if value is not None]
        if given:
            raise UsageError(f"--resume keeps the run's own settings; it takes --stop-after and --no-progress only "
                             f"(given: {' '.join(given)})")
        if not Path(args.resume).is_dir():
            raise UsageError(f"{args.resume} has no {RunPaths(Path('.')).latest} to resume from (no such folder)")
    apply_config(args, sweep=False)
    if not args.resume and (args.algo is None or args.env is None):
        raise UsageError("train needs --algo and --env (or --resume RUN, or --config FILE that names them)")
    if not args.resume and args.trust:
        raise UsageError("--trust opens the checkpoint of --resume RUN; a new run opens none")
    folder = Path(args.resume or args.out or _default_out(args.algo, args.env, args.seed or 0))
    paths = RunPaths(folder)
    created = not folder.exists()
    if not args.resume:
        writable_folder(folder, "output folder")
        if not paths.holds_nothing():
            raise UsageError(f"output folder {folder} exists and is not empty (use --resume to continue a run)")
    had_lock = paths.lock.exists()
    try:
        lock = FolderLock(paths.lock, nests=True).acquire()  # the model built below trains inside this hold
    except FolderBusy as exc:
        raise FolderInUse(f"{exc} (another discrl train writes it): wait for it to end, or stop it") from None
    try:
        return _resume(args, folder) if args.resume else _train(args, folder, created)
    finally:
        if created and paths.holds_nothing():  # refused before it wrote anything: leave no folder behind
            shutil.rmtree(folder, ignore_errors=True)
        elif not had_lock and paths.holds_nothing():  # nor a lock file in a folder that was there, empty
            paths.lock.unlink(missing_ok=True)
        lock.release()


def _start_over(args: argparse.Namespace, run_dir: Path, config: dict) -> int:
    """A run stopped before its first checkpoint (``config_to_start_over``): it trains again from its
    config.json, whose seed repeats the rows it had (on the same CPU kernels), so a kill in the first
    ``checkpoint_interval`` iterations loses time, not the run. Its rows go once the model is built,
    which writes nothing."""
    from discrl.algorithms import trainer_class
    from discrl.common.config import SettingsError
    from discrl.training.envs import EnvError

    paths = RunPaths(run_dir)
    trackers = _trackers(args.track, run_dir)
    schedule = int(config["schedule_timesteps"])
    target = args.stop_after or int(config.get("target_timesteps") or schedule)  # its own --stop-after, if said
    if target > schedule:
        raise UsageError(f"--stop-after {target} is past the run's schedule of {schedule} steps")
    try:
        settings = settings_class(config["algo"]).from_dict(config["settings"])
        model = trainer_class(config["algo"])(config["env_id"], settings=settings, run_dir=run_dir)
    except (KeyError, SettingsError, EnvError) as exc:
        raise UsageError(f"{run_dir} has no checkpoint, and its config.json cannot start it over: {exc}") from None
    print(f"discrl: warning: {run_dir} stopped before its first checkpoint (at step {last_step(paths.metrics)}): "
          f"starting it over from its config.json, to step {target}", file=sys.stderr)
    for item in (paths.metrics, paths.eval, paths.error):
        item.unlink(missing_ok=True)
    shutil.rmtree(paths.tensorboard, ignore_errors=True)
    signum = _learn(model, target, progress_bar=not args.no_progress, schedule_timesteps=schedule,
                    callback=trackers)
    return _stopped(model, run_dir, signum) if signum else 0


def _resume(args: argparse.Namespace, run_dir: Path) -> int:
    paths = RunPaths(run_dir)
    if not paths.has_checkpoint() and paths.config.is_file() and not paths.final.is_file():
        try:
            config = config_to_start_over(paths)
        except ValueError as exc:
            raise UsageError(f"{run_dir} has no {paths.latest.relative_to(run_dir)} to resume from, and is not "
                             f"started over: {exc}") from None
        return _start_over(args, run_dir, config)
    trackers = _trackers(args.track, run_dir)
    model = _open_for_resume(run_dir, args.trust)
    target = args.stop_after or model.target_timesteps  # --stop-after moves the target along the schedule
    if target > model.schedule_timesteps:
        raise UsageError(f"--stop-after {target} is past the run's schedule of {model.schedule_timesteps} steps")
    remaining = target - model.num_timesteps
    if remaining <= 0:
        more = model.num_timesteps < model.schedule_timesteps
        hint = f" (--stop-after up to {model.schedule_timesteps} goes on along its schedule)" if more else ""
        raise UsageError(f"{run_dir} already reached {model.num_timesteps} steps{hint}")
    print(f"resuming {run_dir} at step {model.num_timesteps} of {target}", file=sys.stderr)
    signum = _learn(model, remaining, progress_bar=not args.no_progress, reset_num_timesteps=False,
                    callback=trackers)
    return _stopped(model, run_dir, signum) if signum else 0


def _train(args: argparse.Namespace, out: Path, created: bool) -> int:
    from discrl.algorithms import trainer_class
    from discrl.common.config import SettingsError, parse_overrides
    from discrl.training.envs import EnvError

    if not RunPaths(out).holds_nothing():  # a run that held the lock before us wrote into it
        raise UsageError(f"output folder {out} exists and is not empty (use --resume to continue a run)")
    args.seed = 0 if args.seed is None else args.seed
    args.timesteps = args.timesteps or 1_000_000
    if args.stop_after > args.timesteps:
        raise UsageError(f"--stop-after {args.stop_after} is past the run's schedule of {args.timesteps} steps "
                         f"(--timesteps)")
    settings_cls = settings_class(args.algo)
    trackers = _trackers(args.track)
    try:
        overrides = parse_overrides(args.set or [], settings_cls)
        if "seed" in overrides:  # it would be overwritten by --seed (default 0) without a word
            raise SettingsError("seed: give it as --seed")
        overrides["seed"] = args.seed
        if args.threads:
            overrides["torch_threads"] = args.threads
        settings = settings_cls(**overrides)
        model = trainer_class(args.algo)(args.env, settings=settings, run_dir=out)
    except (SettingsError, EnvError) as exc:
        raise UsageError(str(exc)) from None
    steps = args.stop_after or args.timesteps
    iteration = model.settings.n_steps * model.settings.num_envs
    if not args.algo.startswith("sb3-") and args.timesteps < iteration:
        print(f"discrl: warning: --timesteps {args.timesteps} is less than one iteration ({iteration:,} steps: "
              f"n_steps x num_envs); the run trains one whole iteration", file=sys.stderr)
    try:
        signum = _learn(model, steps, progress_bar=not args.no_progress, schedule_timesteps=args.timesteps,
                        callback=trackers)
    except BaseException:
        if created and not RunPaths(out).metrics.exists():  # it ended before its first row: nothing to resume
            shutil.rmtree(out, ignore_errors=True)
        raise
    if signum:
        return _stopped(model, out, signum)
    print(f"run folder: {out}")
    return 0


def _newest_checkpoint(path: Path, trusted: bool = False) -> tuple[Path, dict]:
    """``folder_checks.checkpoint_at``: a checkpoint file, or a run folder's newest; what is missing or
    unreadable as one ``UsageError``."""
    from discrl.training.checkpoint import CheckpointError
    from discrl.training.folder_checks import checkpoint_at

    if not path.exists():
        raise UsageError(f"no run folder or checkpoint at {path}")
    try:
        return checkpoint_at(path, trusted)
    except (CheckpointError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None


def cmd_eval(args: argparse.Namespace) -> int:
    from discrl.common.config import SettingsError
    from discrl.training.envs import EnvError, EnvFailure
    from discrl.training.trainer import Trainer

    ckpt, state = _newest_checkpoint(Path(args.run), args.trust)
    try:
        model = Trainer.from_state_dict(state, source=ckpt)
    except (SettingsError, EnvError, ValueError) as exc:
        raise UsageError(f"{ckpt}: {exc}") from None
    try:
        mean, returns, steps = model.evaluate(args.episodes, video_folder=args.video, seed=args.seed)
    except EnvError as exc:  # --video: no MoviePy, videos of this run there already, a task that cannot render
        raise UsageError(str(exc)) from None
    except EnvFailure as exc:  # the task failed, or could not render or write its video
        gl = f" (filming with MUJOCO_GL={os.environ['MUJOCO_GL']}: another value may render here)" if (
            args.video and "MUJOCO_GL" in os.environ) else ""
        raise RunFailed(f"error: {exc}{gl}") from exc
    finally:
        model.close()
    print(f"{model.settings.algo} {model.env_id} step {model.num_timesteps}: "
          f"mean return {mean:.2f} over {len(returns)} episode{'s' if len(returns) != 1 else ''} ({steps} steps)")
    print("returns: " + " ".join(f"{r:.2f}" for r in returns))
    if args.video:
        print(f"videos: {Path(args.video) / '*-episode-*.mp4'}")
    return 0


def cmd_pack(args: argparse.Namespace) -> int:
    from discrl.peers.packing import pack_checkpoint
    from discrl.training.checkpoint import CheckpointError
    from discrl.training.resample import PackError, pack_run_folder

    run, out = Path(args.run), Path(args.out)
    if not RunPaths(run).latest.is_file():
        raise UsageError(f"{run}: no {RunPaths(run).latest.relative_to(run)} to pack (a discrl run folder has one "
                         f"while it can go on)")
    try:
        state, size = pack_run_folder(run, out, trusted=args.trust, packer=pack_checkpoint)
    except (PackError, CheckpointError) as exc:
        raise UsageError(f"{run}: cannot pack: {exc}") from None
    except OSError as exc:
        raise UsageError(f"{out}: {exc.strerror or exc}") from None
    print(f"{run} at step {state['num_timesteps']:,} packed into {out} ({size / 2**20:.1f} MiB, "
          f"{RunPaths(run).latest.stat().st_size / 2**20:.1f} MiB unpacked): `discrl train --resume {out}` "
          f"{_what_a_resume_does(state)}")
    return 0


def _what_a_resume_does(state: dict[str, Any]) -> str:
    """What ``discrl train --resume`` does with a packed checkpoint, by its algorithm."""
    if "replay_digests" in state:
        stored = len(state["replay_digests"])
        return f"samples its {stored} stored batch{'es' if stored != 1 else ''} again and goes on"
    replay = state.get("replay_buffer")
    if isinstance(replay, dict) and replay.get("log") is not None:
        rows = int(replay["buffer_size"]) if replay["full"] else int(replay["pos"])
        return (f"steps the environments again with the {rows:,} logged actions to rebuild its replay "
                f"buffer, and goes on")
    sql = (state.get("model") or {}).get("replay") if state.get("algo") == "sql" else None
    if isinstance(sql, dict) and "digest" in sql:
        return (f"steps the environments again with the {len(sql['actions']):,} stored actions to rebuild its "
                f"replay, and goes on")
    return "goes on (nothing was left out)"


def add_pack_parser(sub: argparse._SubParsersAction) -> None:
    pack = sub.add_parser(
        "pack", help="a run folder's copy without its replay store, to go on elsewhere (sampled again on resume)",
        description="Copy RUN's config.json, metrics.csv and eval.csv (their rows to the checkpoint's) into OUT "
                    "with its latest.pt packed: the replay store's samples left out (most of a DISC checkpoint), the "
                    "policies that sampled them kept, with a digest of each batch. `discrl train --resume OUT` (or a "
                    "sweep over OUT) samples the store again and checks it against the digests: the run goes on "
                    "bit-identical on a machine with the same CPU kernels, and says so where it cannot. For runs of "
                    "DISC, PPO and PPO-AMBER on tasks whose simulator can be saved (MuJoCo's). An off-policy "
                    "peer's (SB3's SAC, TD3 and DDPG, and SQL) replay buffer is kept as the actions that filled it, "
                    "and rebuilt by stepping the environments again; the on-policy peers' and Trust-PCL's "
                    "checkpoints are copied as they are.")
    pack.add_argument("run", metavar="RUN")
    pack.add_argument("out", metavar="OUT")
    pack.add_argument("--trust", action="store_true",
                      help=TRUST_HELP + "; the packed copy is data only, and opens without --trust")
    pack.set_defaults(func=cmd_pack)


def add_train_parser(sub: argparse._SubParsersAction) -> None:
    train = sub.add_parser("train", help="train DISC, PPO, PPO-AMBER or an SB3 peer (sb3-*) into a run folder",
                           epilog="every setting, its default and meaning: discrl settings --algo ALGO "
                                  "(docs/settings.md)")
    train.add_argument("--algo", choices=tuple(ALGORITHMS), help="needed unless --resume")
    train.add_argument("--env", help="Gymnasium id with a Box action space, e.g. Hopper-v5, or module:EnvId (a module "
                                     "that registers it), or module:callable (a function or class that returns a "
                                     "gymnasium.Env); needed unless --resume")
    train.add_argument("--seed", type=non_negative, default=None, help="(default 0)")
    train.add_argument("--timesteps", type=positive_steps, default=None,
                       help="the schedule (default 1,000,000; 1e6, 1M and 300k are read too)")
    train.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting (repeatable)")
    train.add_argument("--out", help="run folder (default runs/ALGO_ENV_sSEED_TIME)")
    train.add_argument("--resume", metavar="RUN",
                       help="continue a run folder from checkpoints/latest.pt (one stopped before its first "
                            "checkpoint: start it over from its config.json), to its target or to --stop-after")
    train.add_argument("--threads", type=int, default=None,
                       help="torch threads, the torch_threads setting (0: automatic; give 1 when runs share cores)")
    train.add_argument("--stop-after", type=non_negative_steps, default=0, metavar="STEPS",
                       help="stop after STEPS, keeping the learning-rate schedule of --timesteps "
                            "(with --resume: the new total along the run's schedule)")
    train.add_argument("--config", metavar="FILE", help=CONFIG_HELP)
    train.add_argument("--track", action="append", choices=("mlflow", "wandb"), metavar="TRACKER",
                       help="also log the run to mlflow or wandb (repeatable; needs discrl[mlflow] or discrl[wandb]; "
                            "MLFLOW_TRACKING_URI, WANDB_PROJECT, WANDB_MODE apply); a resume goes on logging to "
                            "the tracker runs the folder's tracking.json names")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--trust", action="store_true", help="with --resume: " + TRUST_HELP)
    train.set_defaults(func=cmd_train)


def add_eval_parser(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser("eval", help="evaluate a run folder or checkpoint deterministically")
    ev.add_argument("run", metavar="RUN_OR_CHECKPOINT")
    ev.add_argument("--episodes", type=positive, default=10, help="(default 10)")
    ev.add_argument("--seed", type=non_negative, default=None,
                    help="episode i starts from reset(seed=SEED + i): runs evaluated with one SEED start alike "
                         "(default: the run's next evaluation seeds)")
    ev.add_argument("--video", metavar="FOLDER", default=None,
                    help="also film each episode into FOLDER as an MP4 (needs discrl[video]; on Linux without a "
                         "display MuJoCo renders with EGL unless MUJOCO_GL says otherwise)")
    ev.add_argument("--trust", action="store_true", help=TRUST_HELP)
    ev.set_defaults(func=cmd_eval)
