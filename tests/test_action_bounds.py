"""experiments/action_bounds.py on a hand-made checkpoint whose answers are worked out by hand."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest
import torch

from discrl.training.checkpoint import write_checkpoint
from discrl.training.run_folder import RunPaths

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _action_bounds():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        return importlib.import_module("action_bounds").action_bounds
    finally:
        sys.path.remove(str(EXPERIMENTS))


def _run(folder: Path, clip_actions: bool) -> Path:
    """A Pendulum-v1 run (bounds ±2) whose store holds an old batch and a newest one of two steps."""
    def batch(mean: list[float], action: list[float], reward: list[float]) -> dict[str, torch.Tensor]:
        column = lambda x: torch.tensor(x).reshape(-1, 1, 1)  # noqa: E731 - [steps, envs, action dims]
        return {"mu_mean": column(mean), "mu_log_std": torch.zeros(len(mean), 1, 1), "actions": column(action),
                "rewards": torch.tensor(reward).reshape(-1, 1)}
    old = batch([9.0, 9.0], [9.0, 9.0], [0.0, 0.0])  # outside the newest --batches 1
    newest = batch([0.0, 3.0], [1.0, -3.0], [1.0, 3.0])
    state = {"env_id": "Pendulum-v1", "settings": {"clip_actions": clip_actions}, "num_timesteps": 4,
             "replay": {"capacity": 2, "batches": [old, newest]}}
    write_checkpoint(state, RunPaths(folder).latest)
    return folder


@pytest.mark.parametrize("clip_actions, sent", [(True, (1.0 + 4.0) / 2), (False, (1.0 + 9.0) / 2)])
def test_the_newest_batches_against_the_bounds_clipped_or_sent_as_sampled(tmp_path: Path, clip_actions: bool,
                                                                          sent: float) -> None:
    row = _action_bounds()(_run(tmp_path / "run", clip_actions), batches=1)
    assert row["steps"] == 4
    assert row["means outside"] == pytest.approx(0.5) and row["actions outside"] == pytest.approx(0.5)
    assert row["behaviour std"] == pytest.approx(1.0) and row["reward per step"] == pytest.approx(2.0)
    assert row["mean a² sampled"] == pytest.approx(5.0) and row["mean a² sent"] == pytest.approx(sent)
    both = _action_bounds()(tmp_path / "run", batches=2)  # the old batch too: every mean and action outside
    assert both["means outside"] == pytest.approx(0.75) and both["mean a² sampled"] == pytest.approx(86.0 / 2)
