"""Trust-PCL (discrl.peers.trust_pcl): the authors' defaults, the replay's sub-episodes; learning
InvertedPendulum-v5 in a slow test. The run folder, resume, ``predict``, command line and refusals:
tests/test_native_peers.py; the path-consistency loss: tests/test_path_consistency.py."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from discrl import TrustPCL, TrustPCLSettings
from discrl.math.replay import Batch
from discrl.peers.trust_pcl import sub_episodes
from discrl.training.run_folder import RunPaths

TASK = "InvertedPendulum-v5"


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_the_defaults_are_the_authors_mujoco_command() -> None:
    s = TrustPCLSettings()
    assert (s.gamma, s.rollout, s.tau, s.max_divergence, s.target_lag) == (0.995, 1, 0.0, 0.001, 0.99)
    assert (s.train_every, s.replay_size, s.replay_batch, s.lr, s.adam_eps) == (10, 5000, 64, 1e-4, 2e-4)
    assert (s.clip_norm, s.clip_adv, s.critic_weight, s.hidden_size, s.hidden_layers) == (40.0, 1.0, 1.0, 256, 2)
    assert (s.eval_interval, s.eval_episodes, s.n_steps, s.normalize_obs) == (1, 10, 2048, False)


def test_a_batch_is_cut_into_sub_episodes_where_episodes_end() -> None:
    n = 6
    obs = torch.arange(n, dtype=torch.float32)[:, None, None].repeat(1, 1, 2)
    terminated = torch.zeros(n, 1, dtype=torch.bool)
    truncated = torch.zeros(n, 1, dtype=torch.bool)
    terminated[1, 0], truncated[3, 0] = True, True
    batch = Batch(obs=obs, actions=obs[..., :1], rewards=torch.ones(n, 1), terminated=terminated,
                  truncated=truncated, mu_mean=obs[..., :1], mu_log_std=obs[..., :1],
                  trunc_index=torch.tensor([3]), trunc_obs=torch.full((1, 2), 30.0),
                  last_next_obs=torch.full((1, 2), 60.0))
    pieces = sub_episodes(batch)
    assert [len(p[2]) for p in pieces] == [2, 2, 2] and [p[3] for p in pieces] == [True, False, False]
    assert pieces[1][0][:, 0].tolist() == [2, 3, 30]  # the truncated episode's final observation
    assert pieces[2][0][:, 0].tolist() == [4, 5, 60]  # the observation after the batch


@pytest.mark.slow
def test_trust_pcl_learns_inverted_pendulum(tmp_path: Path) -> None:
    model = TrustPCL(TASK, seed=0, run_dir=tmp_path / "run", eval_episodes=5, eval_max_steps=5000)
    model.learn(60_000)
    model.close()
    returns = [float(r["eval_return"]) for r in _rows(RunPaths(tmp_path / "run").eval)]
    # about 20 at the start; with the authors' divergence bound of 0.001 the relative-entropy weight holds the
    # policy close to its lagged copy, and the return climbs slowly (114 by 47k steps with seed 0)
    assert max(returns[:3]) < 40 and max(returns) >= 100, returns
