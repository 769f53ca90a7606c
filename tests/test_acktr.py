"""ACKTR (discrl.peers.acktr): the reference's defaults; learning InvertedPendulum-v5 in a slow test. The run
folder, resume, ``predict``, command line and refusals: tests/test_native_peers.py; K-FAC: tests/test_kfac.py."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from discrl import ACKTR, ACKTRSettings
from discrl.training.run_folder import RunPaths

TASK = "InvertedPendulum-v5"


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_the_defaults_are_the_baselines_mujoco_hyperparameters() -> None:
    s = ACKTRSettings()
    assert (s.n_steps, s.gamma, s.lam, s.hidden_size) == (2500, 0.99, 0.97, 64)
    assert (s.pi_lr, s.desired_kl, s.pi_kl_clip, s.pi_damping, s.pi_stats_decay, s.pi_cold_iter) == (
        0.03, 0.002, 0.01, 0.01, 0.99, 1)
    assert (s.vf_lr, s.vf_kl_clip, s.vf_damping, s.vf_stats_decay, s.vf_cold_iter, s.vf_iters) == (
        0.001, 0.3, 0.1, 0.95, 50, 25)
    assert (s.momentum, s.inverse_every, s.weight_decay) == (0.9, 2, 3e-4)
    assert (s.eval_interval, s.eval_episodes, s.eval_max_steps, s.checkpoint_interval) == (1, 10, 20480, 50)


@pytest.mark.slow
def test_acktr_learns_inverted_pendulum(tmp_path: Path) -> None:
    model = ACKTR(TASK, seed=0, run_dir=tmp_path / "run", eval_episodes=5, eval_max_steps=5000)
    model.learn(100_000)
    model.close()
    returns = [float(r["eval_return"]) for r in _rows(RunPaths(tmp_path / "run").eval)]
    assert max(returns) >= 900, returns  # at most 1000; a random policy balances for about 5 steps
