"""``discrl tune``: a hyperparameter search over settings with Optuna, each trial a discrl run folder."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from discrl.algorithms import ALGORITHMS
from discrl.cli.common import UsageError, non_negative, positive, positive_steps, writable_folder

__all__ = ["add_tune_parser", "cmd_tune"]


def _check(args: argparse.Namespace) -> tuple[object, list]:
    """The spec and the space, checked before anything is opened; ``UsageError`` for each mistake."""
    from discrl.algorithms import settings_class
    from discrl.common.config import SettingsError
    from discrl.sweeps.tune_space import TuneSpec, check_space, parse_param
    from discrl.training.envs import EnvError, check_task

    if args.backend == "local" and args.address:
        raise UsageError("--address is for --backend ray")
    cls = settings_class(args.algo)
    space = check_space([parse_param(p) for p in args.param or []], cls, args.set or [])
    spec = TuneSpec(args.algo, args.env, args.timesteps, tuple(dict.fromkeys(args.seeds)), args.objective,
                    tuple(args.set or []))
    try:
        settings = spec.settings({}, spec.seeds[0], args.threads)
        check_task(args.env, settings)  # as the trials' trainer will
    except (SettingsError, EnvError) as exc:
        raise UsageError(str(exc)) from None
    if getattr(settings, "eval_interval", 1) == 0:
        raise UsageError("eval_interval=0: a trial is measured by its evaluations; keep them on")
    return spec, space


def cmd_tune(args: argparse.Namespace) -> int:
    from discrl.sweeps.tune import Tuning, default_storage, open_study, run_local, run_tune
    from discrl.sweeps.tune_results import write_best, write_figures, write_manifest, write_table
    from discrl.sweeps.tune_space import TuneInputError
    from discrl.sweeps.tune_store import hide_password, import_optuna, make_pruner

    try:
        import_optuna()
        spec, space = _check(args)
        out = Path(args.out)
        writable_folder(out, "--out")
        out = out.resolve()
        url = args.storage or default_storage(out)
        storage, study = open_study(url, args.study, spec, space, make_pruner(args.pruner, spec.timesteps))
    except TuneInputError as exc:
        raise UsageError(str(exc)) from None
    tuning = Tuning(storage, study, url, spec, space, out, args.trials, args.jobs, args.threads, args.pruner)
    run, where = run_local, ""
    if args.backend == "ray":
        from discrl.sweeps.sweep import SweepError
        from discrl.sweeps.tune_ray import run_ray

        def run(t: Tuning) -> int | None:
            try:
                return run_ray(t, args.address, args.retries)
            except SweepError as exc:
                raise UsageError(str(exc)) from None

        cluster = args.address or os.environ.get("RAY_ADDRESS") or "a local instance"
        where = f"as Ray tasks on {cluster}, {args.jobs} at a time, {args.retries} retries"
    print(f"tune: {spec.algo} on {spec.env_id}, {spec.timesteps:,} steps, seeds {' '.join(map(str, spec.seeds))}; "
          f"storage {hide_password(url)}", flush=True)
    code = run_tune(tuning, run, where)
    names = [p.name for p in space]
    print(write_table(study, out, names))
    write_manifest(study, out)
    best = write_best(study, out, args.threads)
    for note in write_figures(study, out):
        print(f"tune: {note}")
    if best is not None:
        print(f"tune: best settings: {best} (discrl train --config {best} --out RUN)")
    return code


PARAM_HELP = ("a setting to search: NAME=LOW:HIGH (uniform), NAME=LOW:HIGH:log (log-uniform), NAME=LOW:HIGH:int "
              "(whole numbers; :int:log too) or NAME=a,b,c (a choice); repeatable")


def add_tune_parser(sub: argparse._SubParsersAction) -> None:
    tune = sub.add_parser(
        "tune", help="search settings with Optuna: each trial a run folder; the same command again goes on",
        description="A hyperparameter search: trials of discrl train into OUT/trial_NNNN (OUT/trial_NNNN/sSEED with "
                    "several seeds), pruned on their evaluation curves, until --trials have finished. The study "
                    "lives in --storage (default OUT/tune.db); the same command again continues it, and a trial "
                    "whose process died is run again from its checkpoint. At the end: OUT/trials.md and .csv, "
                    "OUT/tune.json, OUT/best.toml (for discrl train --config) and OUT/figures/. Needs "
                    "pip install 'discrl[tune]'.")
    tune.add_argument("--algo", required=True, choices=tuple(ALGORITHMS))
    tune.add_argument("--env", required=True, metavar="ENV", help="as for train")
    tune.add_argument("--timesteps", required=True, type=positive_steps, help="each trial's schedule")
    tune.add_argument("--out", required=True, help="folder of the trials' run folders, tables, figures and best.toml")
    tune.add_argument("--param", action="append", required=True, metavar="SPEC", help=PARAM_HELP)
    tune.add_argument("--trials", type=positive, default=20, help="finished trials to reach in all (default 20)")
    tune.add_argument("--jobs", type=positive, default=1, help="trials at a time (default 1)")
    tune.add_argument("--seeds", nargs="+", type=non_negative, default=[0], metavar="SEED",
                      help="each trial's seeds: its objective is the mean over them (default 0)")
    tune.add_argument("--storage", metavar="URL", help="an SQLAlchemy URL of the study's database, e.g. "
                      "postgresql://user:pass@host/db for a study shared by several drivers (default: "
                      "sqlite:///OUT/tune.db)")
    tune.add_argument("--study", default="discrl", metavar="NAME", help="the study's name in the storage "
                                                                        "(default discrl)")
    tune.add_argument("--pruner", choices=("median", "hyperband", "none"), default="median",
                      help="stop poor trials early: median (after 5 trials, past the first tenth of the schedule; "
                           "the default), hyperband, or none")
    tune.add_argument("--objective", choices=("max-average", "final"), default="max-average",
                      help="a run's measure: its best evaluation (the paper's max average return; the default) "
                           "or its last")
    tune.add_argument("--set", action="append", metavar="KEY=VALUE", help="a setting for every trial (repeatable)")
    tune.add_argument("--threads", type=non_negative, default=1, help="torch threads per trial (default 1)")
    tune.add_argument("--backend", choices=("local", "ray"), default="local",
                      help="local: processes on this machine (default); ray: one Ray task per trial")
    tune.add_argument("--address", default=None, help="Ray cluster to join (as for sweep)")
    tune.add_argument("--retries", type=non_negative, default=3,
                      help="Ray: times a trial's task is retried after its worker or node died (default 3)")
    tune.set_defaults(func=cmd_tune)
