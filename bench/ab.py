"""A/B timing of two revisions of discrl: training steps/s in alternating fresh processes.

    python -m bench.ab REV_A REV_B [--env Hopper-v5] [--algos disc ppo] [--rounds 5] [--iterations 3]
                       [--out FILE]

Each revision is checked out into a temporary git worktree (``.`` stands for the working tree as it
is, uncommitted changes included). Every round runs, per algorithm, one process per revision, A then
B (B then A in odd rounds, so that neither always goes first); each process is ``bench.ab_timing``
with the revision's ``src`` first on ``PYTHONPATH``: ``learn`` for ``--iterations`` iterations of
2,048 steps after a warm-up iteration, through the public API that old and new revisions share.
Reported: each side's median steps/s, its spread (min-max) over the rounds and the ratio B/A of the
medians; ``--out`` appends the table as a dated Markdown section with the machine and the command.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from bench.harness import REPO, command_line, fmt, machine_info, machine_line, now, table

WORKING_TREE = "."


def time_revision(src: Path, algo: str, env_id: str, iterations: int) -> dict[str, Any]:
    """``bench.ab_timing`` in a fresh process that imports discrl from ``src``; its JSON result."""
    path = os.pathsep.join(p for p in (str(src), os.environ.get("PYTHONPATH", "")) if p)
    env = {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, "-m", "bench.ab_timing", algo, env_id, str(iterations)]
    out = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} with PYTHONPATH={src} failed:\n{out.stderr[-3000:]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    if not Path(result["discrl"]).resolve().is_relative_to(src.resolve()):
        raise RuntimeError(f"timed discrl from {result['discrl']}, not from {src}")
    return result


def short_sha(rev: str) -> str:
    if rev == WORKING_TREE:
        return "working tree"
    out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", rev], capture_output=True, text=True,
                         check=True)
    return out.stdout.strip()


@contextmanager
def checkouts(revs: list[str]) -> Iterator[list[Path]]:
    """Each revision's ``src`` folder: a temporary detached worktree, or this checkout's for ``.``."""
    with tempfile.TemporaryDirectory() as tmp:
        trees: list[Path] = []
        try:
            for i, rev in enumerate(revs):
                if rev == WORKING_TREE:
                    trees.append(REPO)
                    continue
                tree = Path(tmp) / f"{i}_{rev.replace('/', '_')}"
                subprocess.run(["git", "-C", str(REPO), "worktree", "add", "-q", "--detach", str(tree), rev],
                               check=True)
                trees.append(tree)
            yield [tree / "src" for tree in trees]
        finally:
            for tree in trees:
                if tree != REPO:
                    subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)], check=False)


def alternate(srcs: list[Path], algos: list[str], env_id: str, rounds: int, iterations: int) -> dict[str, Any]:
    """Steps/s per algorithm and side ("A", "B") over ``rounds`` rounds, the order flipping every round."""
    rates: dict[str, dict[str, list[float]]] = {algo: {"A": [], "B": []} for algo in algos}
    for r in range(rounds):
        order = [("A", srcs[0]), ("B", srcs[1])]
        for algo in algos:
            for side, src in order if r % 2 == 0 else order[::-1]:
                rate = time_revision(src, algo, env_id, iterations)["steps_per_s"]
                rates[algo][side].append(rate)
                print(f"round {r + 1}/{rounds} {algo} {side}: {rate:,.0f} steps/s", file=sys.stderr, flush=True)
    return rates


def rows(rates: dict[str, dict[str, list[float]]]) -> list[list[Any]]:
    out = []
    for algo, sides in rates.items():
        med = {side: statistics.median(v) for side, v in sides.items()}
        spread = {side: f"{fmt(min(v))}-{fmt(max(v))}" for side, v in sides.items()}
        out.append([algo, fmt(med["A"]), spread["A"], fmt(med["B"]), spread["B"], f"{med['B'] / med['A']:.3f}"])
    return out


def markdown(args: argparse.Namespace, rates: dict[str, Any], command: str) -> list[str]:
    a, b = short_sha(args.rev_a), short_sha(args.rev_b)
    return [
        f"## A/B: {args.rev_a} ({a}) against {args.rev_b} ({b}), {args.env}",
        "",
        f"- date: {now()}",
        f"- command: `{command}`",
        f"- machine: {machine_line(machine_info())}",
        f"- {args.rounds} alternating round(s) of one fresh process per revision and algorithm; each times "
        f"`learn()` over {args.iterations} iteration(s) after a warm-up iteration, one torch thread, no evaluation",
        "",
        *table(["algo", f"A ({a}) steps/s", "A min-max", f"B ({b}) steps/s", "B min-max", "B/A"], rows(rates)),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.ab", description=__doc__.split("\n\n")[0])
    parser.add_argument("rev_a", help=f"a git revision, or {WORKING_TREE!r} for the working tree")
    parser.add_argument("rev_b", help=f"a git revision, or {WORKING_TREE!r} for the working tree")
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--algos", nargs="+", default=["disc", "ppo"], choices=("disc", "ppo", "ppo-amber"))
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=3, help="timed iterations of 2,048 steps per process")
    parser.add_argument("--out", type=Path, default=None, help="append the table to this Markdown file")
    args = parser.parse_args(argv)
    command = command_line("bench.ab", argv)
    with checkouts([args.rev_a, args.rev_b]) as srcs:
        rates = alternate(srcs, args.algos, args.env, args.rounds, args.iterations)
    md = markdown(args, rates, command)
    print("\n".join(md))
    if args.out is not None:
        with args.out.open("a") as f:
            f.write("\n" + "\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
