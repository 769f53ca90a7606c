"""Soft Q-learning (discrl.peers.sql): the authors' defaults, the networks on many actions per state, when
updates start; learning InvertedPendulum-v5 in a slow test. The run folder, resume, ``predict``, command line
and refusals: tests/test_native_peers.py; SVGD: tests/test_svgd.py."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch

from discrl import SQL, SQLSettings
from discrl.algorithms.sql import reward_scale
from discrl.math.networks import mlp_per_state, normc_mlp
from discrl.training.run_folder import RunPaths

TINY = {"n_steps": 60, "eval_episodes": 2, "eval_max_steps": 400, "hidden_size": 16, "batch_size": 16,
        "learning_starts": 30, "buffer_size": 1000, "kernel_particles": 4, "value_particles": 4,
        "target_update_interval": 20}
TASK = "InvertedPendulum-v5"


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_the_defaults_are_the_authors_mujoco_settings() -> None:
    s = SQLSettings()
    assert (s.qf_lr, s.policy_lr, s.gamma, s.hidden_size, s.batch_size, s.buffer_size) == (
        3e-4, 3e-4, 0.99, 128, 128, 1_000_000)
    assert (s.kernel_particles, s.kernel_update_ratio, s.value_particles, s.target_update_interval) == (
        16, 0.5, 16, 1000)
    assert (s.learning_starts, s.train_repeat, s.n_steps, s.eval_episodes) == (1000, 1, 2048, 10)
    assert [reward_scale(0.0, task) for task in ("Hopper-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5")] == [
        30.0, 10.0, 300.0, 100.0]
    assert reward_scale(0.0, "Pendulum-v1") == 1.0 and reward_scale(5.0, "Hopper-v5") == 5.0


def test_mlp_per_state_is_the_network_on_each_state_beside_each_of_its_inputs() -> None:
    torch.manual_seed(0)
    net = normc_mlp(5 + 3, 2, 16, 2, "relu")
    with torch.no_grad():
        net[0].bias.normal_()  # normc's zero bias would hide a bias added K times or not at all
    states, inputs = torch.randn(4, 5), torch.randn(4, 6, 3, requires_grad=True)
    got = mlp_per_state(net, states, inputs)
    (got * torch.arange(12.0).reshape(6, 2)).sum().backward()
    grads = [p.grad.clone() for p in net.parameters()] + [inputs.grad.clone()]
    net.zero_grad()
    inputs.grad = None
    for b in range(4):  # one state and one input at a time, concatenated as the network's input
        for k in range(6):
            row = net(torch.cat([states[b], inputs[b, k]]))
            assert torch.allclose(got[b, k], row, atol=1e-6)
            (row * torch.arange(2.0 * k, 2.0 * k + 2)).sum().backward()
    for got_grad, want in zip(grads, [p.grad for p in net.parameters()] + [inputs.grad]):
        assert torch.allclose(got_grad, want, atol=1e-5)


def test_updates_start_once_learning_starts_transitions_are_stored_then_train_repeat_per_step() -> None:
    model = SQL(TASK, seed=2, eval_interval=0, **TINY)
    model.learn(60)
    assert model.updates == 60 - 30 + 1 and len(model.replay) == 60  # from the 30th stored transition on
    model.learn(60, reset_num_timesteps=False)
    assert model.updates == 91
    model.close()
    doubled = SQL(TASK, seed=2, eval_interval=0, **{**TINY, "train_repeat": 2})
    doubled.learn(60)
    assert doubled.updates == 2 * 31
    doubled.close()


@pytest.mark.slow
def test_sql_learns_inverted_pendulum(tmp_path: Path) -> None:
    model = SQL(TASK, seed=0, run_dir=tmp_path / "run", eval_episodes=5, eval_max_steps=5000, n_steps=1000,
                hidden_size=64, kernel_particles=8, value_particles=8, reward_scale=10.0)
    model.learn(20_000)
    model.close()
    returns = [float(r["eval_return"]) for r in _rows(RunPaths(tmp_path / "run").eval)]
    # about 13 at the first row; with these small networks (seed 0) it balances for 540 steps by 4k steps,
    # then swings: it learns, but not to the task's 1000 within this budget
    assert returns[0] < 40 and max(returns) >= 300, returns
