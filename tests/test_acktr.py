"""ACKTR (discrl.peers.acktr): the reference's defaults, refusals, the protocol's run folder, an exact resume,
``predict`` and the Python API; learning InvertedPendulum-v5 in a slow test."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from discrl import ACKTR, ACKTRSettings, SettingsError, Trainer
from discrl.cli import main
from discrl.training.run_folder import RunPaths

TINY = {"n_steps": 200, "eval_episodes": 2, "eval_max_steps": 400, "vf_iters": 3, "vf_cold_iter": 2, "hidden_size": 16}
TASK = "InvertedPendulum-v5"  # a MuJoCo task: its simulator is saved, so a resume is exact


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


@pytest.mark.parametrize("bad, message", [("pi_kl_clip=0", "^pi_kl_clip: must be in"),
                                          ("momentum=1", "^momentum: must be in"),
                                          ("vf_iters=0", "^vf_iters: must be in"),
                                          ("pi_lr=fast", "^pi_lr: expected float")])
def test_a_bad_setting_is_refused_in_one_line(bad: str, message: str, tmp_path: Path, capsys) -> None:
    key, value = bad.split("=")
    with pytest.raises(SettingsError, match=message):
        ACKTRSettings(**{key: json.loads(value) if value != "fast" else value})
    assert main(["train", "--algo", "acktr", "--env", TASK, "--out", str(tmp_path / "x"), "--set", bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err
    with pytest.raises(SettingsError, match="unknown setting for acktr"):
        ACKTR(TASK, kfac_clip=0.001)


def test_a_run_folder_a_checkpoint_predict_and_load(tmp_path: Path) -> None:
    out = tmp_path / "run"
    model = ACKTR(TASK, seed=3, run_dir=out, eval_async=False, **TINY)
    model.learn(400)
    model.close()
    paths = RunPaths(out)
    metrics, evals = _rows(paths.metrics), _rows(paths.eval)
    assert [int(r["global_step"]) for r in metrics] == [200, 400] == [int(r["global_step"]) for r in evals]
    assert all(r["kl"] and r["pi_trust_scale"] and r["explained_variance"] for r in metrics)
    assert json.loads(paths.config.read_text())["algo"] == "acktr" and paths.tensorboard.is_dir()
    loaded = Trainer.load(paths.final)  # the registry's class for the checkpoint's algorithm
    assert type(loaded) is ACKTR and loaded.num_timesteps == 400 and loaded.settings.seed == 3
    obs = np.zeros(4, np.float32)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    assert loaded.predict(np.zeros((5, 4)))[0].shape == (5, 1)
    with pytest.raises(ValueError, match="NaN or inf"):
        loaded.predict(np.full(4, np.nan))
    loaded.close()


def test_a_resume_from_latest_goes_on_exactly(tmp_path: Path) -> None:
    """Two rows, a checkpoint with the episodes, two more rows: the same weights, K-FAC state and step size
    as four rows without a break."""
    whole = ACKTR(TASK, seed=1, eval_interval=0, **TINY).learn(800)
    first = ACKTR(TASK, seed=1, eval_interval=0, **TINY).learn(400)
    first.save(tmp_path / "latest.pt", include_replay=True)
    first.close()
    resumed = ACKTR.load(tmp_path / "latest.pt")
    resumed.learn(400, reset_num_timesteps=False)
    for (name, a), b in zip(whole.policy.state_dict().items(), resumed.policy.state_dict().values()):
        assert torch.equal(a, b), name
    for a, b in zip(whole.value_net.parameters(), resumed.value_net.parameters()):
        assert torch.equal(a, b)
    assert whole.pi_lr == resumed.pi_lr and whole.pi_kfac.steps == resumed.pi_kfac.steps == 4
    whole.close()
    resumed.close()


def test_the_command_line_trains_stops_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    sets = [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
    base = ["train", "--algo", "acktr", "--env", TASK, "--timesteps", "600", "--out", str(out), "--no-progress"]
    assert main([*base, "--stop-after", "200", *sets, "--set", "eval_async=false"]) == 0
    assert main(["train", "--resume", str(out), "--no-progress", "--stop-after", "400"]) == 0
    assert [int(r["iteration"]) for r in _rows(RunPaths(out).metrics)] == [1, 2]
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert "acktr InvertedPendulum-v5 step 400" in capsys.readouterr().out


@pytest.mark.slow
def test_acktr_learns_inverted_pendulum(tmp_path: Path) -> None:
    model = ACKTR(TASK, seed=0, run_dir=tmp_path / "run", eval_episodes=5, eval_max_steps=5000)
    model.learn(100_000)
    model.close()
    returns = [float(r["eval_return"]) for r in _rows(RunPaths(tmp_path / "run").eval)]
    assert max(returns) >= 900, returns  # at most 1000; a random policy balances for about 5 steps
