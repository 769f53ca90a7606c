"""A/B timing of two revisions of discrl in alternating subprocesses (noise-robust ratios).

Usage: python bench/ab.py REV_A REV_B [--env Hopper-v5] [--algo ppo] [--rounds 5]
       [--what collect|prepare|update|eval] [--batches L] [--episodes N]

Each revision is checked out into a temporary git worktree; each round runs one subprocess
per revision (A, B, A, B, ...) that times ``_collect`` (sampling 2,048 steps), the
recomputation ``_prepare``, one iteration's ``_update``, or (``eval``) the wall time per
iteration of training on from the trained checkpoint in docs/results/checkpoints with N
evaluation episodes after every iteration in the background, and prints seconds. The median
of each side and their ratio are reported.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import sys, time, torch
torch.set_num_threads(1)
from discrl.trainer import ALGORITHMS, Trainer
algo, env_id, what, batches = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
if what == "eval":  # seconds per iteration from a trained checkpoint, evaluating in the background
    episodes, repo = int(sys.argv[5]), sys.argv[6]
    model = Trainer.load(f"{repo}/docs/results/checkpoints/{algo}_{env_id}_s0.pt")
    model.settings = model.settings.replace(eval_interval=1, eval_async=True, eval_episodes=episodes,
                                            eval_max_steps=2048 * episodes)
    model.learn(2048, reset_num_timesteps=False)  # warm-up: the child process
    t = time.perf_counter()
    model.learn(5 * 2048, reset_num_timesteps=False)
    print((time.perf_counter() - t) / 5)
    model.close()
    sys.exit(0)
model = ALGORITHMS[algo](env_id, seed=0, eval_interval=0)
model._start_envs()
first = model._collect()[0]
for _ in range(batches):  # copies of one batch: all pass the inclusion rule, so M = 64 * batches
    model.store.append(first)
times = []
for _ in range(1 if what == "update" else 3):  # one update only: it moves the policy off the copies
    t = time.perf_counter()
    if what == "collect":
        model._collect()
    elif what == "prepare":
        model._prepare()
    else:
        model._update(model._prepare())
    times.append(time.perf_counter() - t)
print(min(times))
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("rev_a")
    parser.add_argument("rev_b")
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--algo", default="ppo", choices=("ppo", "disc", "ppo-amber"))
    parser.add_argument("--what", default="collect", choices=("collect", "prepare", "update", "eval"))
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--batches", type=int, default=1, help="stored batches for --what prepare/update (DISC: 64)")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes for --what eval")
    args = parser.parse_args()
    repo = Path(__file__).resolve().parents[1]
    results: dict[str, list[float]] = {args.rev_a: [], args.rev_b: []}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for rev in (args.rev_a, args.rev_b):
            tree = Path(tmp) / rev.replace("/", "_")
            subprocess.run(["git", "-C", str(repo), "worktree", "add", "-q", "--detach", str(tree), rev], check=True)
            trees[rev] = tree
        try:
            for _ in range(args.rounds):
                for rev, tree in trees.items():
                    env = {**os.environ, "PYTHONPATH": str(tree / "src"), "OMP_NUM_THREADS": "1"}
                    command = [sys.executable, "-c", CHILD, args.algo, args.env, args.what, str(args.batches),
                               str(args.episodes), str(repo)]
                    out = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
                    results[rev].append(float(out.stdout.strip().splitlines()[-1]))
        finally:
            for tree in trees.values():
                subprocess.run(["git", "-C", str(repo), "worktree", "remove", "--force", str(tree)], check=False)
    med = {rev: statistics.median(v) for rev, v in results.items()}
    for rev, v in results.items():
        print(f"{rev}: median {med[rev] * 1000:.1f} ms of {args.what} ({', '.join(f'{x * 1000:.0f}' for x in v)})")
    print(f"{args.rev_b} / {args.rev_a} time ratio: {med[args.rev_b] / med[args.rev_a]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
