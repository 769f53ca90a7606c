"""The paper's evaluation protocol's share of the wall time, for trained checkpoints of any task.

    python -m bench.eval_share CHECKPOINT [CHECKPOINT ...] [--iterations 10] [--rounds 3] [--out FILE]

For each checkpoint (a ``latest.pt`` with its replay store, so DISC trains on with the store it had):
training goes on for ``--iterations`` iterations after one warm-up, with evaluation off and with the
paper's protocol in the background (the default), the two alternating in every round. Share =
(t_background - t_off) / t_background from the medians. ``bench.speed`` measures the same on
Hopper only; on tasks with long episodes (HalfCheetah's are always 1,000 steps, 10,000 evaluation
steps per 2,048 trained) the evaluation is a larger part of the work.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import torch

from bench.harness import command_line, fmt, machine_info, now, table
from bench.sections.evaluation import alternating
from discrl import Trainer

MODES = (("off", {"eval_interval": 0}), ("background", {"eval_async": True, "eval_interval": 1}))


def measure(path: Path, iterations: int, rounds: int) -> dict[str, Any]:
    """Seconds per iteration with evaluation off and in the background, alternating, and the share."""
    walls, med = alternating(path, iterations, rounds, MODES)
    return {"s_per_iteration": walls, "median": med, "share": (med["background"] - med["off"]) / med["background"]}


def describe(path: Path) -> str:
    """The checkpoint's algorithm, task, step count and stored batches, for its row."""
    model = Trainer.load(path)
    try:
        return f"{model.settings.algo} {model.env_id} (step {model.num_timesteps:,}, {len(model.store)} stored batches)"
    finally:
        model.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.eval_share", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", type=Path, default=None, help="also write the Markdown here")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    info = machine_info()
    rows = []
    for path in args.checkpoints:
        name = describe(path)
        res = measure(path, args.iterations, args.rounds)
        walls = res["s_per_iteration"]
        per_round = ", ".join(f"{100 * (b - o) / b:.0f}" for b, o in zip(walls["background"], walls["off"]))
        rows.append([name, fmt(res["median"]["off"], 2), fmt(res["median"]["background"], 2),
                     f"{100 * res['share']:.0f}%", per_round])
        print(f"{name}: {res}", flush=True)
    md = [
        "# Evaluation share under the paper's protocol",
        "",
        f"- date: {now()}",
        f"- command: `{command_line('bench.eval_share', argv)}`",
        f"- machine: {info['platform']}, {info['cpu']}, os.cpu_count() = {info['cpu_count']}, torch {info['torch']}"
        + (f", discrl commit {info['git_commit']}" if info["git_commit"] else ""),
        f"- {args.iterations} iterations after one warm-up, median of {args.rounds} alternating rounds; "
        "torch threads as in the run's own settings",
        "",
        *table(["checkpoint", "s/iteration, eval off", "s/iteration, background", "eval share", "per round (%)"],
               rows),
    ]
    print("\n".join(md))
    if args.out is not None:
        args.out.write_text("\n".join(md) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
