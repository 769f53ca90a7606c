"""Speed benchmarks for discrl, side by side with Stable-Baselines3, in one process.

    python -m bench.speed [--quick] [--out docs] [--sections NAME ...]

writes ``OUT/benchmarks.md`` (tables, each row with its target and whether it is met) and
``OUT/benchmarks.json`` (every raw figure). Sections (``bench/sections``):

1. raw environment step rate with random actions (the ceiling for sampling);
2. Stable-Baselines3 PPO with settings matched to ours;
3. discrl PPO and DISC: steps/s, per-phase split, ratio to SB3, sampling rate against section 1;
4. the update's arithmetic rate against the machine's sgemm rate, and the per-iteration
   recomputation over L stored batches;
5. GAE-V alone over 64 x 2048 steps;
6. evaluation's share of the wall time under the paper's protocol, also beside a two-thread update;
7. sampling with the optional EnvPool sampler against Gymnasium.

Everything runs on one torch thread unless a section says otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from bench.harness import N_STEPS, Section, command_line, load_average, machine_info, machine_line, now, write_report
from bench.sections.envpool import section_envpool
from bench.sections.evaluation import section_eval
from bench.sections.gae import section_gae_v
from bench.sections.raw_env import section_raw_env
from bench.sections.sb3 import section_sb3
from bench.sections.training import measure_training, section_discrl
from bench.sections.update import section_update

# name -> what it needs first; sections 2 and 3 share one set of alternating runs
SECTIONS = {"raw_env": (), "sb3_ppo": (), "discrl": ("raw_env", "sb3_ppo"), "update": (), "gae_v": (),
            "evaluation": (), "envpool": ("raw_env",)}


def header(info: dict[str, Any], date: str, command: str, quick: bool, total: float) -> list[str]:
    versions = (f"torch {info['torch']}, numpy {info['numpy']}, gymnasium {info['gymnasium']}, "
                f"mujoco {info['mujoco']}, stable-baselines3 {info['stable_baselines3']}, envpool {info['envpool']}, "
                f"discrl {info['discrl']}"
                + (f" (commit {info['git_commit']})" if info["git_commit"] else ""))
    start, end = info["load_average_start"], info["load_average_end"]
    load = (f"{', '.join(f'{x:.2f}' for x in start)} / {', '.join(f'{x:.2f}' for x in end)}"
            if start is not None and end is not None else "unavailable")
    return [
        "# Speed benchmarks",
        "",
        f"- date: {date}",
        f"- command: `{command}`" + (" (quick mode: 1 iteration, fewer repeats)" if quick else ""),
        f"- machine: {machine_line(info)}",
        f"- versions: {versions}",
        "- torch threads: 1 (`torch.set_num_threads(1)`) unless a section says otherwise",
        f"- load average (1, 5, 15 min) at start / end: {load}",
        f"- total benchmark time: {total:.0f} s",
        "",
        'Timings use `time.perf_counter`; "median" is over repeats within this one process. Every row states its '
        "target and whether it is met; rows without a target are reference figures.",
        "",
    ]


def plan(quick: bool, timesteps: int, results: dict[str, Any]) -> dict[str, Callable[[], Section]]:
    """Each section's call, in the report's order; later ones read earlier ones' ``results``."""
    training: dict[str, Any] = {}

    def runs() -> dict[str, Any]:  # SB3, PPO and DISC in alternating rounds, once for sections 2 and 3
        if not training:
            training.update(measure_training(timesteps, 1 if quick else 3))
        return training

    return {
        "raw_env": lambda: section_raw_env(3_000 if quick else 20_000),
        "sb3_ppo": lambda: section_sb3(runs(), timesteps),
        "discrl": lambda: section_discrl(runs(), timesteps, results["raw_env"], results["sb3_ppo"]),
        "update": lambda: section_update(quick),
        "gae_v": section_gae_v,
        "evaluation": lambda: section_eval(2 if quick else 5, 1 if quick else 3, 1 if quick else 2),
        "envpool": lambda: section_envpool(results["raw_env"], 3 if quick else 7),
    }


def wanted(names: list[str] | None) -> list[str]:
    """The sections to run: ``names`` and what they need, in the report's order (all when ``names`` is None)."""
    if not names:
        return list(SECTIONS)
    chosen = set(names)
    for name in names:
        chosen |= set(SECTIONS[name])
    return [name for name in SECTIONS if name in chosen]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.speed", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1 training iteration and fewer repeats (< 3 minutes)")
    parser.add_argument("--out", default="docs", help="folder for benchmarks.md and benchmarks.json (default: docs)")
    parser.add_argument("--sections", nargs="+", choices=list(SECTIONS), default=None,
                        help="run only these sections (and those they need); default: all")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    started = time.perf_counter()
    command, date, info = command_line("bench.speed", argv), now(), machine_info()
    timesteps = N_STEPS * (1 if args.quick else 3)
    results: dict[str, Any] = {}
    markdown: list[str] = []
    calls = plan(args.quick, timesteps, results)
    for name in wanted(args.sections):
        t0 = time.perf_counter()
        results[name], md = calls[name]()
        markdown += md
        print(f"[{time.perf_counter() - started:6.1f}s] {name} done in {time.perf_counter() - t0:.1f}s", flush=True)

    info["load_average_end"] = load_average()
    total = time.perf_counter() - started
    payload = {"date": date, "command": command, "quick": args.quick, "timesteps": timesteps, "machine": info,
               "total_s": total, **results}
    md_path, json_path = write_report(Path(args.out), "benchmarks",
                                      header(info, date, command, args.quick, total) + markdown, payload)
    print(f"wrote {md_path} and {json_path} in {total:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
