"""The paper's evaluation protocol's share of the wall time, for trained checkpoints of any task.

Usage: python bench/eval_share.py CHECKPOINT [CHECKPOINT ...] [--iterations 10] [--rounds 3] [--out FILE]

For each checkpoint (a ``latest.pt`` with its replay store, so DISC trains on with the store it had):
training goes on for ``--iterations`` iterations after one warm-up, with evaluation off and with the
paper's protocol in the background (the default), the two alternating in every round. Share =
(t_background - t_off) / t_background from the medians. ``bench/speed.py`` measures the same on
Hopper only; on tasks with long episodes (HalfCheetah's are always 1,000 steps, 10,000 evaluation
steps per 2,048 trained) the evaluation is a larger part of the work.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import shlex
import statistics
import sys
from pathlib import Path

import torch

_spec = importlib.util.spec_from_file_location("speed", Path(__file__).with_name("speed.py"))
speed = importlib.util.module_from_spec(_spec)  # type: ignore[arg-type]
_spec.loader.exec_module(speed)  # type: ignore[union-attr]

MODES = (("off", {"eval_interval": 0}), ("background", {"eval_async": True, "eval_interval": 1}))


def measure(path: Path, iterations: int, rounds: int) -> dict:
    walls: dict[str, list[float]] = {mode: [] for mode, _ in MODES}
    for _ in range(rounds):
        for mode, overrides in MODES:
            walls[mode].append(speed.seconds_per_iteration(path, iterations, overrides))
    med = {m: statistics.median(v) for m, v in walls.items()}
    return {"s_per_iteration": walls, "median": med, "share": (med["background"] - med["off"]) / med["background"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="also write the Markdown here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    info = speed.machine_info()
    from discrl import Trainer

    rows = []
    for path in args.checkpoints:
        model = Trainer.load(path)
        name = f"{model.settings.algo} {model.env_id} (step {model.num_timesteps:,}, {len(model.store)} stored batches)"
        model.close()
        res = measure(path, args.iterations, args.rounds)
        per_round = ", ".join(f"{100 * (b - o) / b:.0f}" for b, o in zip(res["s_per_iteration"]["background"],
                                                                            res["s_per_iteration"]["off"]))
        rows.append([name, speed.fmt(res["median"]["off"], 2), speed.fmt(res["median"]["background"], 2),
                     f"{100 * res['share']:.0f}%", per_round])
        print(f"{name}: {res}", flush=True)
    command = shlex.join(["python", *(sys.argv if argv is None else ["bench/eval_share.py", *argv])])
    md = [
        "# Evaluation share under the paper's protocol",
        "",
        f"- date: {datetime.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- command: `{command}`",
        f"- machine: {info['platform']}, {info['cpu']}, os.cpu_count() = {info['cpu_count']}, torch {info['torch']}"
        + (f", discrl commit {info['git_commit']}" if info["git_commit"] else ""),
        f"- {args.iterations} iterations after one warm-up, median of {args.rounds} alternating rounds; "
        "torch threads as in the run's own settings",
        "",
        *speed.table(["checkpoint", "s/iteration, eval off", "s/iteration, background", "eval share",
                      "per round (%)"], rows),
    ]
    print("\n".join(md))
    if args.out is not None:
        args.out.write_text("\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
