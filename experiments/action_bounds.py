"""Where a run's policy puts its actions against the action bounds, read from its latest checkpoint's store.

Usage: python experiments/action_bounds.py RUN [RUN ...] [--batches 8]

For the newest ``--batches`` stored batches (each step's own behaviour policy), per run: the share of
behaviour means outside the bounds, of sampled actions outside them, the mean behaviour standard
deviation, the mean squared action per dimension as the environment received it (clipped or not, by
the run's ``clip_actions``) and as sampled, and the raw reward per step. It measures the reading in
docs/results.md that with clipped actions the means drift outside the bounds, where Humanoid's control
cost, charged on the action as sent, no longer sees them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import torch

from discrl.training.checkpoint import newest_checkpoint
from discrl.training.run_folder import RunPaths


def action_bounds(run: Path, batches: int) -> dict[str, float]:
    """The figures above for one run folder."""
    _, state = newest_checkpoint(RunPaths(run).resumable, trusted=True)  # the campaign's own runs
    space = gym.make(state["env_id"]).action_space
    low, high = (torch.as_tensor(b, dtype=torch.float32) for b in (space.low, space.high))
    store = state["replay"]["batches"][-batches:]
    mean = torch.cat([b["mu_mean"].reshape(-1, low.numel()) for b in store])
    std = torch.cat([b["mu_log_std"].reshape(-1, low.numel()) for b in store]).exp()
    action = torch.cat([b["actions"].reshape(-1, low.numel()) for b in store])
    sent = action.clamp(low, high) if state["settings"]["clip_actions"] else action
    outside = lambda x: ((x < low) | (x > high)).float().mean().item()  # noqa: E731
    return {"steps": state["num_timesteps"], "means outside": outside(mean), "actions outside": outside(action),
            "behaviour std": std.mean().item(), "mean a² sent": sent.square().mean().item(),
            "mean a² sampled": action.square().mean().item(),
            "reward per step": torch.cat([b["rewards"].reshape(-1) for b in store]).mean().item()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--batches", type=int, default=8, help="the newest stored batches to read (default 8)")
    args = parser.parse_args()
    rows = {run: action_bounds(run, args.batches) for run in args.runs}
    keys = list(next(iter(rows.values())))
    print("| run | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys))
    for run, row in rows.items():
        cells = [f"{row['steps']:,}"] + [f"{row[k]:.1%}" if "outside" in k else f"{row[k]:.3f}" for k in keys[1:]]
        print(f"| {run.parent.name}/{run.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
