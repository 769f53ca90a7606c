"""Soak test of exact resume: kill a ``discrl train`` run with SIGKILL many times, resume it each time,
and compare the result with the same run never interrupted (docs/reliability.md).

    python experiments/soak.py --env Hopper-v5 --timesteps 200000 --kills 50 --out /tmp/soak

The kill times are drawn uniformly from ``--min-wait``..``--max-wait`` seconds after each start
(so kills land in every phase: start-up, sampling, recomputation, update, evaluation, checkpoint
writing); ``--kill-seed`` fixes the draw, ``--seed`` is the training seed of both runs. The
report (JSON and a Markdown line) says how many kills there were, how many iterations each one
cost (the rows logged after the last checkpoint, which the resume cut and ran again), and whether
metrics.csv and eval.csv equal the uninterrupted run's in every column but the clock's.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

CLOCK = {"wall_time", "steps_per_second", "time_sample", "time_prepare", "time_update", "time_eval", "time_eval_wait"}


def rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open() as f:
        return [{k: v for k, v in r.items() if k not in CLOCK} for r in csv.DictReader(f)]


def train_command(args: argparse.Namespace, out: Path) -> list[str]:
    command = [sys.executable, "-m", "discrl.cli", "train", "--algo", args.algo, "--env", args.env, "--seed",
               str(args.seed), "--timesteps", str(args.timesteps), "--threads", "1", "--no-progress", "--out", str(out)]
    return command + [x for item in args.set for x in ("--set", item)]


def run_to_end(command: list[str], log: Path) -> int:
    with log.open("a") as f:
        return subprocess.run(command, stdout=f, stderr=subprocess.STDOUT, env=_env()).returncode


def _env() -> dict[str, str]:
    return {**os.environ, "OMP_NUM_THREADS": "1"}


def checkpoint_iteration(run: Path) -> int:
    """The iteration of the run's latest.pt (0 if none), read without loading the store into a trainer."""
    from discrl.training.checkpoint import CheckpointError, first_good_checkpoint

    try:
        _, state, _ = first_good_checkpoint([run / "checkpoints" / "latest.pt", run / "checkpoints" / "previous.pt"],
                                              trusted=True)  # the soak's own run
    except CheckpointError:
        return 0
    return int(state["iteration"])


def next_command(args: argparse.Namespace, out: Path) -> list[str]:
    """``discrl train --resume OUT``, or the run started over where a kill came before its first checkpoint
    (then it may not even have its config.json yet)."""
    resume = (out / "checkpoints" / "latest.pt").is_file() or (out / "checkpoints" / "previous.pt").is_file()
    if not resume and out.exists():
        import shutil

        shutil.rmtree(out)
    return ([sys.executable, "-m", "discrl.cli", "train", "--resume", str(out), "--no-progress"] if resume
            else train_command(args, out))


def killed_run(args: argparse.Namespace, out: Path, log: Path) -> list[dict]:
    """Start, kill and resume ``args.kills`` times; each kill's time, rows before it and iterations lost."""
    rng = random.Random(args.kill_seed)
    kills: list[dict] = []
    while len(kills) < args.kills:
        command = next_command(args, out)
        wait = rng.uniform(args.min_wait, args.max_wait)
        with log.open("a") as f:
            proc = subprocess.Popen(command, stdout=f, stderr=subprocess.STDOUT, env=_env(), start_new_session=True)
            try:
                proc.wait(timeout=wait)
                break  # it finished before the kill
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)  # the trainer and its evaluator, as a lost node would
                proc.wait()
        logged = len(rows(out / "metrics.csv"))
        kills.append({"after_s": round(wait, 2), "rows_logged": logged,
                      "iterations_lost": max(0, logged - checkpoint_iteration(out))})
        print(f"kill {len(kills)}: after {wait:.1f} s, {logged} rows, {kills[-1]['iterations_lost']} to redo",
              flush=True)
    return kills


def compare(run: Path, reference: Path) -> list[str]:
    """The differences, as lines (none: bit-identical but the clock)."""
    out = []
    for name in ("metrics.csv", "eval.csv"):
        got, want = rows(run / name), rows(reference / name)
        if [r["iteration"] for r in got] != [r["iteration"] for r in want]:
            out.append(f"{name}: iterations {len(got)} against {len(want)} (missing or repeated rows)")
        out += [f"{name} iteration {w['iteration']}: {k}" for g, w in zip(got, want) for k in w if g.get(k) != w[k]]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algo", default="disc")
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--seed", type=int, default=0, help="the training seed (both runs)")
    parser.add_argument("--kill-seed", type=int, default=0, help="the seed of the kill times")
    parser.add_argument("--timesteps", type=int, default=200_000)
    parser.add_argument("--kills", type=int, default=50)
    parser.add_argument("--min-wait", type=float, default=3.0)
    parser.add_argument("--max-wait", type=float, default=40.0)
    parser.add_argument("--set", action="append", default=["checkpoint_interval=5"])
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "soak.log"
    started = time.time()
    reference = args.out / f"reference_s{args.seed}"  # the uninterrupted run of the same seed and settings
    if not (reference / "checkpoints" / "final.pt").is_file():
        assert run_to_end(train_command(args, reference), log) == 0, f"the uninterrupted run failed; see {log}"
    reference_s = time.time() - started
    killed = args.out / f"killed_s{args.seed}_k{args.kill_seed}"
    kills = killed_run(args, killed, log)
    assert run_to_end(next_command(args, killed), log) in (0, 2), f"the last resume failed; see {log}"  # 2: done
    differences = compare(killed, reference)
    report = {
        "command": " ".join([sys.executable, *sys.argv]), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "env": args.env, "algo": args.algo, "timesteps": args.timesteps, "settings": args.set, "kills": len(kills),
        "iterations_lost": [k["iterations_lost"] for k in kills], "kill_times_s": [k["after_s"] for k in kills],
        "reference_minutes": reference_s / 60, "total_minutes": (time.time() - started) / 60,
        "bit_identical": not differences, "differences": differences[:20],
    }
    (args.out / "soak.json").write_text(json.dumps(report, indent=2) + "\n")
    lost = report["iterations_lost"]
    print(f"{len(kills)} kills over {args.timesteps:,} steps of {args.algo} {args.env}: iterations redone "
          f"{sum(lost)} (at most {max(lost, default=0)} per kill); "
          f"{'bit-identical to the uninterrupted run' if not differences else f'{len(differences)} differences'}")
    return 0 if not differences else 1


if __name__ == "__main__":
    sys.exit(main())
