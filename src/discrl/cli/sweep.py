"""``discrl sweep``: every algorithm x task x seed as runs of ``discrl train``, here or on Ray."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from discrl.algorithms import ALGORITHMS, settings_class
from discrl.cli.common import (
    CONFIG_HELP,
    TRUST_HELP,
    UsageError,
    non_negative,
    non_negative_steps,
    positive_steps,
    writable_folder,
)
from discrl.cli.config_file import apply_config
from discrl.training.run_folder import RunPaths


def _refuse_bad_input(args: argparse.Namespace) -> None:
    """Bad settings, a task that cannot be built or a tracker's missing package: refused once, before any run."""
    from discrl.common.config import SettingsError, parse_overrides
    from discrl.training.envs import EnvError, check_task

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
    if args.track:  # a tracker's package must be there before any run starts
        from discrl.trackers import TrackerMissing, make_trackers

        try:
            make_trackers(args.track)
        except TrackerMissing as exc:
            raise UsageError(str(exc)) from None


def cmd_sweep(args: argparse.Namespace) -> int:
    from discrl.analysis.report import summarize_runs
    from discrl.analysis.runs import read_eval
    from discrl.common.threads import usable_cores
    from discrl.sweeps.sweep import SweepError, plan, run_sweep

    apply_config(args, sweep=True)
    missing = [flag for flag, value in (("--algo", args.algo), ("--env", args.env), ("--out", args.out)) if not value]
    if missing:
        raise UsageError(f"sweep needs {', '.join(missing)} (on the command line or in --config FILE)")
    defaults = {"seeds": [0], "threads": 1, "jobs": 0, "stop_after": 0, "backend": "local", "retries": 3}
    for name, value in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    if args.jobs < 0 or args.threads < 0:
        raise UsageError("--jobs and --threads must be >= 0 (0: one run per core; automatic threads)")
    if args.backend == "local" and args.address:
        raise UsageError("--address is for --backend ray")
    if args.timesteps and args.stop_after > args.timesteps:  # without --timesteps each task's budget caps it
        raise UsageError(f"--stop-after {args.stop_after} is past the schedule of {args.timesteps} steps (--timesteps)")
    _refuse_bad_input(args)
    writable_folder(Path(args.out), "--out")
    out = Path(args.out).resolve() if args.backend == "ray" else Path(args.out)  # Ray's workers have other cwds
    jobs = plan(args.algo, args.env, args.seeds, out, args.timesteps, args.stop_after or None, trusted=args.trust,
                track=args.track or ())
    parallel = args.jobs or usable_cores()
    where = f"{parallel} at a time"
    if args.backend == "ray":
        cluster = args.address or os.environ.get("RAY_ADDRESS") or "a local instance"
        where = f"as Ray tasks on {cluster}, {args.jobs or 'as many as fit'} at a time, {args.retries} retries"
    runs = f"{len(jobs)} run{'s' if len(jobs) != 1 else ''}"
    print(f"sweep: {runs}, {where}, {args.threads or 'automatic'} torch thread(s) each, into {args.out}", flush=True)
    try:
        if args.backend == "ray":
            from discrl.sweeps.cluster import run_sweep_ray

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


def add_sweep_parser(sub: argparse._SubParsersAction) -> None:
    sweep = sub.add_parser(
        "sweep", help="train every algorithm x task x seed, a few runs at a time; the same command again goes on",
        description="Every (algorithm, task, seed) as a discrl train into OUT/ALGO_ENV_sSEED, logged to "
                    "OUT/ALGO_ENV_sSEED.log. Again with the same arguments, runs at their target are skipped and "
                    "the others resumed from checkpoints/latest.pt. Ctrl-C or SIGTERM is passed on to the runs, "
                    "which stop after their iteration with a checkpoint (a second one: at once).")
    sweep.add_argument("--algo", nargs="+", choices=tuple(ALGORITHMS), help="needed unless --config names them")
    sweep.add_argument("--env", nargs="+", metavar="ENV", help="needed unless --config names them")
    sweep.add_argument("--seeds", nargs="+", type=non_negative, default=None, metavar="SEED", help="(default 0)")
    sweep.add_argument("--timesteps", type=positive_steps, default=None,
                       help="the schedule (default: the paper's budget for its tasks, 1M steps otherwise)")
    sweep.add_argument("--stop-after", type=non_negative_steps, default=0, metavar="STEPS", help="as for train")
    sweep.add_argument("--set", action="append", metavar="KEY=VALUE", help="a setting for every run (repeatable)")
    sweep.add_argument("--jobs", type=int, default=0, help="runs at a time (default: one per core; with --backend ray, "
                                                                   "as many as the cluster fits)")
    sweep.add_argument("--threads", type=int, default=None, help="torch threads per run (default 1)")
    sweep.add_argument("--out", help="(needed unless --config names it) folder of the run folders "
                                     "(OUT/ALGO_ENV_sSEED), their logs and sweep.json (on a cluster: storage "
                                     "every node shares)")
    sweep.add_argument("--backend", choices=("local", "ray"), default=None,
                       help="local: a pool of processes on this machine (default); ray: one Ray task per run")
    sweep.add_argument("--address", default=None,
                       help="Ray cluster to join (host:port, or auto; default $RAY_ADDRESS, else a local instance)")
    sweep.add_argument("--retries", type=non_negative, default=None,
                       help="Ray: times a run is retried after its worker or node died (default 3)")
    sweep.add_argument("--retry-failed", action="store_true",
                       help="run again the runs that sweep.json says failed by themselves (default: leave them)")
    sweep.add_argument("--trust", action="store_true", help="the runs it resumes: " + TRUST_HELP)
    sweep.add_argument("--track", action="append", choices=("mlflow", "wandb"), metavar="TRACKER",
                       help="each run also logs to mlflow or wandb, as with train --track (repeatable)")
    sweep.add_argument("--config", metavar="FILE", help=CONFIG_HELP.replace("(algo, env, seed,", "(algo, env, seeds,"))
    sweep.set_defaults(func=cmd_sweep)
