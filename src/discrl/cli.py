"""The ``discrl`` command: train, resume, sweep, evaluate, plot, tabulate and pack runs.

This module is over 400 lines because each subcommand's checks and refusals sit beside its
arguments, where a reader of ``--help`` looks for them; the work itself is in the modules below.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import shutil
import signal
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

from discrl.algorithms import ALGORITHMS, settings_class
from discrl.locks import EXIT_BUSY
from discrl.run_folder import RunPaths, config_to_start_over, last_step, runs_below, write_error
from discrl.signals import GracefulStop, Interrupted, SignalScope, end_with_parent

__all__ = ["main", "GracefulStop", "Interrupted", "SignalScope"]



class UsageError(Exception):
    """A user mistake: printed as one line on stderr, exit status 2."""


class RunFailed(Exception):
    """Training stopped on its own (it diverged): printed as one line on stderr, exit status 1."""


def _learn(model, steps: int, **kwargs) -> int | None:  # noqa: ANN001 - a Trainer, imported lazily
    """Train, closing the model in any case; the signal number if a signal ended it before its target."""
    from discrl.config import SettingsError
    from discrl.envs import EnvFailure
    from discrl.trainer import TrainingDiverged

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


def _one_line(message: str) -> str:
    """``message`` on one line, whatever line breaks the user's input brought into it."""
    return " ".join(message.splitlines())


def _fail(message: str) -> int:
    print(f"discrl: error: {_one_line(message)}", file=sys.stderr)
    return 2


def _writable_folder(folder: Path, what: str) -> None:
    """Refuse in one line an output folder that is a file or cannot be made (made here, with its parents)."""
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{what} {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{what} {folder} cannot be made: {exc.strerror or exc}") from None


@contextlib.contextmanager
def _output_folder(folder: Path, what: str) -> Iterator[None]:
    """``_writable_folder`` for a command that may still refuse after it: the folders made for it are
    removed again, if still empty, when the command fails."""
    made = [p for p in (folder, *folder.parents) if not p.exists()]  # the deepest first
    _writable_folder(folder, what)
    try:
        yield
    except BaseException:
        for path in made:
            with contextlib.suppress(OSError):
                path.rmdir()
        raise


def _default_out(algo: str, env_id: str, seed: int) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{algo}_{env_id}_s{seed}_{stamp}"


def _open_for_resume(run_dir: Path, trusted: bool = False):  # noqa: ANN202 - a Trainer, imported lazily
    """The run's trainer from ``latest.pt``, or from ``previous.pt`` (with a warning) if that one is damaged."""
    from discrl.checkpoint import CheckpointError, first_good_checkpoint
    from discrl.config import SettingsError
    from discrl.envs import EnvError
    from discrl.trainer import Trainer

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


class FolderInUse(Exception):
    """The run folder's lock is held by another ``discrl train``: one line, exit status ``EXIT_BUSY``."""


def cmd_train(args: argparse.Namespace) -> int:
    """Train a new run or resume one, holding the run folder's lock all the while (one writer per folder)."""
    from discrl.locks import FolderBusy, FolderLock

    if args.resume:
        given = [flag for flag, value in (("--algo", args.algo), ("--env", args.env), ("--seed", args.seed),
                                          ("--timesteps", args.timesteps), ("--set", args.set),
                                          ("--threads", args.threads), ("--out", args.out)) if value is not None]
        if given:
            raise UsageError(f"--resume keeps the run's own settings; it takes --stop-after and --no-progress only "
                             f"(given: {' '.join(given)})")
        if not Path(args.resume).is_dir():
            raise UsageError(f"{args.resume} has no {RunPaths(Path('.')).latest} to resume from (no such folder)")
    elif args.algo is None or args.env is None:
        raise UsageError("train needs --algo and --env (or --resume RUN)")
    folder = Path(args.resume or args.out or _default_out(args.algo, args.env, args.seed or 0))
    paths = RunPaths(folder)
    created = not folder.exists()
    if not args.resume:
        _writable_folder(folder, "output folder")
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
    from discrl.config import SettingsError
    from discrl.envs import EnvError
    from discrl.trainer import trainer_class

    paths = RunPaths(run_dir)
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
    signum = _learn(model, target, progress_bar=not args.no_progress, schedule_timesteps=schedule)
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
    signum = _learn(model, remaining, progress_bar=not args.no_progress, reset_num_timesteps=False)
    return _stopped(model, run_dir, signum) if signum else 0


def _train(args: argparse.Namespace, out: Path, created: bool) -> int:
    from discrl.config import SettingsError, parse_overrides
    from discrl.envs import EnvError
    from discrl.trainer import trainer_class

    if not RunPaths(out).holds_nothing():  # a run that held the lock before us wrote into it
        raise UsageError(f"output folder {out} exists and is not empty (use --resume to continue a run)")
    args.seed = 0 if args.seed is None else args.seed
    args.timesteps = args.timesteps or 1_000_000
    if args.stop_after > args.timesteps:
        raise UsageError(f"--stop-after {args.stop_after} is past the run's schedule of {args.timesteps} steps "
                         f"(--timesteps)")
    settings_cls = settings_class(args.algo)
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
        signum = _learn(model, steps, progress_bar=not args.no_progress, schedule_timesteps=args.timesteps)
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
    from discrl.checkpoint import CheckpointError
    from discrl.folder_checks import checkpoint_at

    if not path.exists():
        raise UsageError(f"no run folder or checkpoint at {path}")
    try:
        return checkpoint_at(path, trusted)
    except (CheckpointError, FileNotFoundError) as exc:
        raise UsageError(str(exc)) from None


def cmd_eval(args: argparse.Namespace) -> int:
    from discrl.config import SettingsError
    from discrl.envs import EnvError, EnvFailure
    from discrl.trainer import Trainer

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
    from discrl.checkpoint import CheckpointError
    from discrl.resample import PackError, pack_run_folder

    run, out = Path(args.run), Path(args.out)
    if not RunPaths(run).latest.is_file():
        raise UsageError(f"{run}: no {RunPaths(run).latest.relative_to(run)} to pack (a discrl run folder has one "
                         f"while it can go on)")
    try:
        state, size = pack_run_folder(run, out, trusted=args.trust)
    except (PackError, CheckpointError) as exc:
        raise UsageError(f"{run}: cannot pack: {exc}") from None
    except OSError as exc:
        raise UsageError(f"{out}: {exc.strerror or exc}") from None
    stored = len(state["replay_digests"])
    print(f"{run} at step {state['num_timesteps']:,} packed into {out} ({size / 2**20:.1f} MiB, "
          f"{RunPaths(run).latest.stat().st_size / 2**20:.1f} MiB unpacked): `discrl train --resume {out}` samples "
          f"its {stored} stored batch{'es' if stored != 1 else ''} again and goes on")
    return 0


def _run_folders(paths: list[str]) -> list[Path]:
    """The run folders named, or below a folder named; those without an evaluation yet left out with a warning."""
    from discrl.runs import read_eval

    runs: list[Path] = []
    for r in map(Path, paths):  # a run folder, or one that holds run folders (a sweep's --out, docs/results)
        if not r.exists():
            raise UsageError(f"{r}: no such file or folder")
        is_run = RunPaths(r).eval.is_file() or RunPaths(r).config.is_file()
        below = [] if is_run or not r.is_dir() else runs_below(r, lambda p: p.config)
        if not is_run and not below:
            raise UsageError(f"{r} is not a run folder (no eval.csv, no config.json) and holds none")
        runs += [r] if is_run else below
    runs = list(dict.fromkeys(runs))
    ready = [r for r in runs if RunPaths(r).eval.is_file() and len(read_eval(r)[0])]
    for r in sorted(set(runs) - set(ready)):
        print(f"discrl: warning: {r} has no evaluation yet; left out", file=sys.stderr)
    if not ready:
        raise UsageError("none of the runs has an evaluation yet")
    return ready


def cmd_plot(args: argparse.Namespace) -> int:
    from matplotlib.backend_bases import FigureCanvasBase

    from discrl.plotting import plot_runs
    from discrl.report import ReportError

    kinds = FigureCanvasBase.get_supported_filetypes()
    if Path(args.output).suffix.lower().lstrip(".") not in kinds:
        raise UsageError(f"-o {args.output}: a figure file ends in one of .{', .'.join(sorted(kinds))}")
    try:
        with _output_folder(Path(args.output).parent, "-o's folder"):
            out = plot_runs(_run_folders(args.runs), Path(args.output), window=args.window, title=args.title,
                            against=tuple(dict.fromkeys(args.against)), each_seed=args.each_seed)
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    print(f"figure: {out}")
    return 0


def cmd_table(args: argparse.Namespace) -> int:
    from discrl.report import ReportError, summarize_runs

    try:
        print(summarize_runs(_run_folders(args.runs), at_steps=args.at_steps))
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from discrl.report import ReportError, write_report
    from discrl.runs import find_runs

    runs = find_runs([Path(p) for p in args.runs])
    if not runs:
        raise UsageError(f"no run folders (with eval.csv and config.json) in {' '.join(args.runs)}")
    try:
        with _output_folder(Path(args.out), "--out"):
            written = write_report(runs, Path(args.out), at_steps=args.at_steps)
    except ReportError as exc:
        raise UsageError(str(exc)) from None
    for path in written:
        print(f"wrote {path}")
    print((Path(args.out) / "table1.md").read_text(), end="")
    return 0


def cmd_status(args: argparse.Namespace) -> int:
    from discrl.status import find_run_folders, run_status, status_json, status_markdown

    runs = find_run_folders([Path(p) for p in args.runs])
    if not runs:
        raise UsageError(f"no run folders in {' '.join(args.runs)} (below a folder, status finds those that "
                         f"discrl train made: config.json, metrics.csv and checkpoints/; copies of a run's CSVs "
                         f"alone are read by table, plot and report)")
    print((status_json if args.json else status_markdown)([run_status(r) for r in runs]))
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from discrl.config import SettingsError, parse_overrides
    from discrl.envs import EnvError, check_task
    from discrl.report import summarize_runs
    from discrl.runs import read_eval
    from discrl.sweep import SweepError, plan, run_sweep
    from discrl.threads import usable_cores

    if args.jobs < 0 or args.threads < 0:
        raise UsageError("--jobs and --threads must be >= 0 (0: one run per core; automatic threads)")
    if args.backend == "local" and args.address:
        raise UsageError("--address is for --backend ray")
    if args.timesteps and args.stop_after > args.timesteps:  # without --timesteps each task's budget caps it
        raise UsageError(f"--stop-after {args.stop_after} is past the schedule of {args.timesteps} steps (--timesteps)")
    try:  # refuse bad input once, before any run starts
        for algo in args.algo:
            overrides = parse_overrides(args.set or [], settings_class(algo))
            for key, flag in (("seed", "--seeds"), ("torch_threads", "--threads")):
                if key in overrides:
                    raise SettingsError(f"{key}: give it as {flag}")
            settings = settings_class(algo)(**overrides)
            if hasattr(settings, "sb3"):  # a peer: its package must be there before any run starts
                settings.sb3()
            for env_id in args.env:
                check_task(env_id, settings)  # as discrl train's trainer will
    except (SettingsError, EnvError) as exc:
        raise UsageError(f"{algo}: {exc}") from None
    _writable_folder(Path(args.out), "--out")
    out = Path(args.out).resolve() if args.backend == "ray" else Path(args.out)  # Ray's workers have other cwds
    jobs = plan(args.algo, args.env, args.seeds, out, args.timesteps, args.stop_after or None, trusted=args.trust)
    parallel = args.jobs or usable_cores()
    where = f"{parallel} at a time"
    if args.backend == "ray":
        cluster = args.address or os.environ.get("RAY_ADDRESS") or "a local instance"
        where = f"as Ray tasks on {cluster}, {args.jobs or 'as many as fit'} at a time, {args.retries} retries"
    runs = f"{len(jobs)} run{'s' if len(jobs) != 1 else ''}"
    print(f"sweep: {runs}, {where}, {args.threads or 'automatic'} torch thread(s) each, into {args.out}", flush=True)
    try:
        if args.backend == "ray":
            from discrl.cluster import run_sweep_ray

            code = run_sweep_ray(jobs, args.set or [], threads=args.threads, out=out, address=args.address,
                                 retries=args.retries, parallel=args.jobs, retry_failed=args.retry_failed)
        else:
            code = run_sweep(jobs, args.set or [], parallel=parallel, threads=args.threads, out=Path(args.out),
                             retry_failed=args.retry_failed)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    finished = [job.run_dir for job in jobs if RunPaths(job.run_dir).eval.is_file() and len(read_eval(job.run_dir)[0])]
    if finished:
        print(summarize_runs(finished))
    return code


def _steps_value(text: str, what: str = "a number of steps") -> float:
    """A finite number of steps as written: 1000000, 1e6, 1M or 300k."""
    lowered = text.strip().lower()
    scale = {"k": 1_000, "m": 1_000_000}.get(lowered[-1:], 1)
    try:
        steps = float(lowered[:-1] if scale > 1 else lowered) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {what} (such as 1000000, 1e6, 1M or 300k): {text!r}") from None
    if not math.isfinite(steps):
        raise argparse.ArgumentTypeError(f"not a finite number of steps: {text!r}")
    return steps


def _count_of_steps(text: str) -> int:
    """A whole number of steps: 1000000, 1e6, 1M or 300k."""
    steps = _steps_value(text)
    if abs(steps - round(steps)) > 1e-9 * max(1.0, abs(steps)):
        raise argparse.ArgumentTypeError(f"not a whole number of steps: {text!r}")
    return round(steps)


def _at_least(low: int, read: Callable[[str], int], said: str, kind: str) -> Callable[[str], int]:
    """An argparse type: ``read(text)``, refused below ``low`` with "must be SAID"; argparse calls a text
    that ``read`` refuses an "invalid KIND value"."""
    def check(text: str) -> int:
        value = read(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"must be {said}, not {text}")
        return value

    check.__name__ = kind
    return check


_positive = _at_least(1, int, "a positive whole number", "whole number")
_non_negative = _at_least(0, int, "0 or more", "whole number")
_positive_steps = _at_least(1, _count_of_steps, "a positive number of steps", "number of steps")
_non_negative_steps = _at_least(0, _count_of_steps, "0 or more steps", "number of steps")


class _Parser(argparse.ArgumentParser):
    """argparse, with a mistake in the arguments said in one line (as every other refusal is)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"discrl: error: {_one_line(message)} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from discrl import __version__

    parser = _Parser(prog="discrl", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--version", action="version", version=f"discrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    train = sub.add_parser("train", help="train DISC, PPO, PPO-AMBER or an SB3 peer (sb3-*) into a run folder")
    train.add_argument("--algo", choices=tuple(ALGORITHMS), help="needed unless --resume")
    train.add_argument("--env", help="Gymnasium id with a Box action space, e.g. Hopper-v5 (needed unless --resume)")
    train.add_argument("--seed", type=_non_negative, default=None, help="(default 0)")
    train.add_argument("--timesteps", type=_positive_steps, default=None,
                       help="the schedule (default 1,000,000; 1e6, 1M and 300k are read too)")
    train.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting (repeatable)")
    train.add_argument("--out", help="run folder (default runs/ALGO_ENV_sSEED_TIME)")
    train.add_argument("--resume", metavar="RUN",
                       help="continue a run folder from checkpoints/latest.pt (one stopped before its first "
                            "checkpoint: start it over from its config.json), to its target or to --stop-after")
    train.add_argument("--threads", type=int, default=None,
                       help="torch threads, the torch_threads setting (0: automatic; give 1 when runs share cores)")
    train.add_argument("--stop-after", type=_non_negative_steps, default=0, metavar="STEPS",
                       help="stop after STEPS, keeping the learning-rate schedule of --timesteps "
                            "(with --resume: the new total along the run's schedule)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.add_argument("--trust", action="store_true", help="with --resume: " + TRUST_HELP)
    train.set_defaults(func=cmd_train)

    sweep = sub.add_parser(
        "sweep", help="train every algorithm x task x seed, a few runs at a time; the same command again goes on",
        description="Every (algorithm, task, seed) as a discrl train into OUT/ALGO_ENV_sSEED, logged to "
                    "OUT/ALGO_ENV_sSEED.log. Again with the same arguments, runs at their target are skipped and "
                    "the others resumed from checkpoints/latest.pt. Ctrl-C or SIGTERM is passed on to the runs, "
                    "which stop after their iteration with a checkpoint (a second one: at once).")
    sweep.add_argument("--algo", nargs="+", choices=tuple(ALGORITHMS), required=True)
    sweep.add_argument("--env", nargs="+", required=True, metavar="ENV")
    sweep.add_argument("--seeds", nargs="+", type=_non_negative, default=[0], metavar="SEED", help="(default 0)")
    sweep.add_argument("--timesteps", type=_positive_steps, default=None,
                       help="the schedule (default: the paper's budget for its tasks, 1M steps otherwise)")
    sweep.add_argument("--stop-after", type=_non_negative_steps, default=0, metavar="STEPS", help="as for train")
    sweep.add_argument("--set", action="append", metavar="KEY=VALUE", help="a setting for every run (repeatable)")
    sweep.add_argument("--jobs", type=int, default=0, help="runs at a time (default: one per core; with --backend ray, "
                                                                   "as many as the cluster fits)")
    sweep.add_argument("--threads", type=int, default=1, help="torch threads per run (default 1)")
    sweep.add_argument("--out", required=True, help="folder of the run folders (OUT/ALGO_ENV_sSEED), their logs and "
                                                    "sweep.json (on a cluster: storage every node shares)")
    sweep.add_argument("--backend", choices=("local", "ray"), default="local",
                       help="local: a pool of processes on this machine (default); ray: one Ray task per run")
    sweep.add_argument("--address", default=None,
                       help="Ray cluster to join (host:port, or auto; default $RAY_ADDRESS, else a local instance)")
    sweep.add_argument("--retries", type=_non_negative, default=3,
                       help="Ray: times a run is retried after its worker or node died (default 3)")
    sweep.add_argument("--retry-failed", action="store_true",
                       help="run again the runs that sweep.json says failed by themselves (default: leave them)")
    sweep.add_argument("--trust", action="store_true", help="the runs it resumes: " + TRUST_HELP)
    sweep.set_defaults(func=cmd_sweep)

    _add_view_parsers(sub)
    _add_pack_parser(sub)
    return parser


TRUST_HELP = ("open checkpoints that hold Python pickles (those of a discrl before checkpoint format 4, or made by "
              "another program): a pickle can run any code, so give it only for files whose origin you trust")


AT_STEPS_HELP = ("cut every run at N environment steps (1000000, 1e6, 1M, 300k) or, with 'common', at the fewest "
                 "steps any run of its task and learning-rate schedule reached, so runs still going compare on one "
                 "budget")


def _at_steps(text: str) -> int | str:
    """``--at-steps``: 'common', or a positive number of steps (a k or M suffix allowed)."""
    text = text.strip().lower()
    if text == "common":
        return text
    steps = _steps_value(text, "a number of steps or 'common'")
    if round(steps) < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1 step: {text!r}")
    return round(steps)


def _add_pack_parser(sub: argparse._SubParsersAction) -> None:
    pack = sub.add_parser(
        "pack", help="a run folder's copy without its replay store, to go on elsewhere (sampled again on resume)",
        description="Copy RUN's config.json, metrics.csv and eval.csv (their rows to the checkpoint's) into OUT "
                    "with its latest.pt packed: the replay store's samples left out (most of a DISC checkpoint), the "
                    "policies that sampled them kept, with a digest of each batch. `discrl train --resume OUT` (or a "
                    "sweep over OUT) samples the store again and checks it against the digests: the run goes on "
                    "bit-identical on a machine with the same CPU kernels, and says so where it cannot. For runs of "
                    "DISC, PPO and PPO-AMBER on tasks whose simulator can be saved (MuJoCo's).")
    pack.add_argument("run", metavar="RUN")
    pack.add_argument("out", metavar="OUT")
    pack.add_argument("--trust", action="store_true",
                      help=TRUST_HELP + "; the packed copy is data only, and opens without --trust")
    pack.set_defaults(func=cmd_pack)


def _add_view_parsers(sub: argparse._SubParsersAction) -> None:
    """``eval``, ``plot``, ``table``, ``report`` and ``status``: commands that read run folders."""
    ev = sub.add_parser("eval", help="evaluate a run folder or checkpoint deterministically")
    ev.add_argument("run", metavar="RUN_OR_CHECKPOINT")
    ev.add_argument("--episodes", type=_positive, default=10, help="(default 10)")
    ev.add_argument("--seed", type=_non_negative, default=None,
                    help="episode i starts from reset(seed=SEED + i): runs evaluated with one SEED start alike "
                         "(default: the run's next evaluation seeds)")
    ev.add_argument("--video", metavar="FOLDER", default=None,
                    help="also film each episode into FOLDER as an MP4 (needs discrl[video]; on Linux without a "
                         "display MuJoCo renders with EGL unless MUJOCO_GL says otherwise)")
    ev.add_argument("--trust", action="store_true", help=TRUST_HELP)
    ev.set_defaults(func=cmd_eval)

    plot = sub.add_parser("plot", help="learning curves of runs (seeds of one algorithm are averaged)")
    plot.add_argument("runs", nargs="+")
    plot.add_argument("--output", "-o", default="curve.png", help="the figure file (default curve.png)")
    plot.add_argument("--window", type=_positive, default=10,
                      help="moving-average window in evaluation points (default 10)")
    plot.add_argument("--title", default=None)
    plot.add_argument("--against", nargs="+", choices=("steps", "wall"), default=["steps"],
                      help="x-axes: training steps, wall-clock minutes, or both (a panel each)")
    plot.add_argument("--each-seed", action="store_true",
                      help="a curve for each seed of a group instead of the seeds' mean and spread")
    plot.set_defaults(func=cmd_plot)

    table = sub.add_parser("table", help="max average return (Tables 1-2) of runs, grouped by algorithm")
    table.add_argument("runs", nargs="+")
    table.add_argument("--at-steps", type=_at_steps, default=None, metavar="N|common", help=AT_STEPS_HELP)
    table.set_defaults(func=cmd_table)

    report = sub.add_parser("report", help="Table 1 (sample std, full-window averages) and IQM / P(improvement) "
                                           "across tasks, as Markdown, CSV and a performance profile")
    report.add_argument("runs", nargs="+")
    report.add_argument("--out", default="report", help="folder for table1.md/.csv, aggregate.md, the figures and "
                                                        "profile.png (for runs of the paper's tasks)")
    report.add_argument("--at-steps", type=_at_steps, default=None, metavar="N|common",
                        help=AT_STEPS_HELP + "; the figures show the whole runs")
    report.set_defaults(func=cmd_report)

    status = sub.add_parser("status", help="where runs stand: running, done or stopped, steps, speed, time to go",
                            description="Each run folder in RUNS (or below them): running (a process on this machine "
                                        "holds its lock), done, stopped (a checkpoint to resume from), stopped (no "
                                        "checkpoint), failed, not started, or held on HOST (another machine's "
                                        "lock); its steps against its target, its speed over the last rows and, "
                                        "while it runs, the time to its target; its last and best evaluations.")
    status.add_argument("runs", nargs="+")
    status.add_argument("--json", action="store_true",
                        help="a JSON list, an object per run (run, algo, env_id, state, steps, target, "
                             "steps_per_second, eta_s, last_eval, best_eval, last_row_age_s), for scripts")
    status.set_defaults(func=cmd_status)


_ANSI = re.compile(r"\x1b\[[0-9;]*m")  # Gymnasium's logger colours its warnings for a terminal


def _one_line_warning(message: Warning | str, category: type[Warning], *args: object, **kwargs: object) -> str:
    return f"discrl: warning: {_ANSI.sub('', _one_line(str(message)))}\n"


READERS = ("eval", "plot", "table", "report", "status")  # commands that only print what they read


def main(argv: list[str] | None = None) -> int:
    end_with_parent()  # a run a sweep started ends (gracefully) with the process that started it
    with contextlib.suppress(OSError):  # a folder deleted under the shell has no path
        if os.getcwd() not in sys.path:  # `--env module:EnvId` finds the module here, as `python -m` would (last,
            sys.path.append(os.getcwd())  # so that nothing in the folder shadows an installed package)
    warnings.formatwarning = _one_line_warning  # type: ignore[assignment]  # a run's log reads one line each
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a mistake already said in one line
        return int(exc.code or 0)
    try:
        code = int(args.func(args))
        if args.command in READERS:
            sys.stdout.flush()  # a reader of the output that left shows here, where it is caught, not at exit
        return code
    except UsageError as exc:
        return _fail(str(exc))
    except FolderInUse as exc:
        print(f"discrl: error: {_one_line(str(exc))}", file=sys.stderr)
        return EXIT_BUSY
    except RunFailed as exc:  # a run left unattended: one line, not a traceback
        print(f"discrl: {_one_line(str(exc))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # Ctrl-C before training started, or a second signal during it
        return 128 + getattr(exc, "signum", signal.SIGINT)
    except BrokenPipeError:
        if args.command not in READERS:  # a pipe of training or a sweep: not the reader of a table leaving
            raise
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # else the flush at exit raises again
        return 128 + signal.SIGPIPE  # `discrl table ... | head`: quiet, as a shell's tools are


if __name__ == "__main__":
    sys.exit(main())
