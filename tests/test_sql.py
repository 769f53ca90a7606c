"""Soft Q-learning (discrl.peers.sql): the authors' defaults, refusals, the run folder, an exact resume with
the replay, ``predict`` and the Python API; learning InvertedPendulum-v5 in a slow test."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from discrl import SQL, SettingsError, SQLSettings, Trainer
from discrl.algorithms.sql import reward_scale
from discrl.math.networks import mlp_per_state, normc_mlp
from discrl.cli import main
from discrl.training.checkpoint import read_checkpoint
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


@pytest.mark.parametrize("bad, message", [("kernel_update_ratio=0.01", "^kernel_update_ratio: must leave"),
                                          ("learning_starts=10", "^learning_starts: must be at least batch_size"),
                                          ("reward_scale=-1", "^reward_scale: must be in")])
def test_a_bad_setting_is_refused_in_one_line(bad: str, message: str, tmp_path: Path, capsys) -> None:
    key, value = bad.split("=")
    with pytest.raises(SettingsError, match=message):
        SQLSettings(**{key: json.loads(value)})
    assert main(["train", "--algo", "sql", "--env", TASK, "--out", str(tmp_path / "x"), "--set", bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err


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


def test_a_run_folder_predict_and_load(tmp_path: Path) -> None:
    out = tmp_path / "run"
    model = SQL(TASK, seed=2, run_dir=out, eval_async=False, **TINY)
    model.learn(120)
    model.close()
    paths = RunPaths(out)
    metrics = _rows(paths.metrics)
    assert [int(r["global_step"]) for r in metrics] == [60, 120] == [int(r["global_step"]) for r in
                                                                     _rows(paths.eval)]
    assert [int(r["updates"]) for r in metrics] == [31, 91] and all(r["q_loss"] for r in metrics)
    assert read_checkpoint(paths.latest)["model"]["replay"]["pos"] == 120
    loaded = Trainer.load(paths.final)
    assert type(loaded) is SQL and loaded.updates == 91
    obs = np.zeros(4, np.float32)
    action = loaded.predict(obs, deterministic=True)[0]
    assert np.array_equal(action, model.predict(obs, deterministic=True)[0]) and -3 <= float(action[0]) <= 3
    assert loaded.predict(np.zeros((5, 4)))[0].shape == (5, 1)
    loaded.close()


def test_a_resume_from_latest_goes_on_exactly(tmp_path: Path) -> None:
    whole = SQL(TASK, seed=1, eval_interval=0, **TINY).learn(180)
    first = SQL(TASK, seed=1, eval_interval=0, **TINY).learn(120)
    first.save(tmp_path / "latest.pt", include_replay=True)
    first.close()
    resumed = SQL.load(tmp_path / "latest.pt")
    resumed.learn(60, reset_num_timesteps=False)
    for name in ("qf", "target_qf", "sampler"):
        for a, b in zip(getattr(whole, name).parameters(), getattr(resumed, name).parameters()):
            assert torch.equal(a, b), name
    assert whole.updates == resumed.updates and np.array_equal(whole.replay.obs, resumed.replay.obs)
    whole.close()
    resumed.close()


def test_the_command_line_trains_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    sets = [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
    base = ["train", "--algo", "sql", "--env", TASK, "--timesteps", "120", "--out", str(out), "--no-progress"]
    assert main([*base, "--stop-after", "60", *sets, "--set", "eval_async=false"]) == 0
    assert main(["train", "--resume", str(out), "--no-progress", "--stop-after", "120"]) == 0
    assert [int(r["iteration"]) for r in _rows(RunPaths(out).metrics)] == [1, 2]
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert "sql InvertedPendulum-v5 step 120" in capsys.readouterr().out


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
