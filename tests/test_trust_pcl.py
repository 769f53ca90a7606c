"""Trust-PCL (discrl.peers.trust_pcl): the authors' defaults, refusals, the replay's sub-episodes, the run
folder, an exact resume with the replay, ``predict`` and the Python API; learning InvertedPendulum-v5 in a
slow test."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from discrl import SettingsError, Trainer, TrustPCL, TrustPCLSettings
from discrl.cli import main
from discrl.math.replay import Batch
from discrl.peers.trust_pcl import sub_episodes
from discrl.training.checkpoint import read_checkpoint
from discrl.training.run_folder import RunPaths

TINY = {"n_steps": 200, "eval_episodes": 2, "eval_max_steps": 400, "hidden_size": 16, "replay_batch": 8,
        "replay_size": 100}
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


@pytest.mark.parametrize("bad, message", [("rollout=0", "^rollout: must be in"),
                                          ("target_lag=1", "^target_lag: must be in"),
                                          ("replay_batch=6000", "^replay_batch: must not exceed replay_size")])
def test_a_bad_setting_is_refused_in_one_line(bad: str, message: str, tmp_path: Path, capsys) -> None:
    key, value = bad.split("=")
    with pytest.raises(SettingsError, match=message):
        TrustPCLSettings(**{key: json.loads(value)})
    assert main(["train", "--algo", "trust-pcl", "--env", TASK, "--out", str(tmp_path / "x"), "--set", bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err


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


def test_a_run_folder_predict_and_load(tmp_path: Path) -> None:
    out = tmp_path / "run"
    model = TrustPCL(TASK, seed=2, run_dir=out, eval_async=False, **TINY)
    model.learn(400)
    model.close()
    paths = RunPaths(out)
    metrics = _rows(paths.metrics)
    assert [int(r["global_step"]) for r in metrics] == [200, 400] == [int(r["global_step"]) for r in
                                                                      _rows(paths.eval)]
    assert all(r["loss"] and r["relative_entropy_weight"] and r["train_steps"] for r in metrics)
    assert read_checkpoint(paths.latest)["model"]["replay"]["pos"] == model.replay.pos > 0
    assert read_checkpoint(paths.final)["model"]["replay"] is None  # final.pt acts; latest.pt goes on
    loaded = Trainer.load(paths.final)
    assert type(loaded) is TrustPCL and loaded.train_steps == model.train_steps
    obs = np.zeros(4, np.float32)
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    loaded.close()


def test_a_resume_from_latest_goes_on_exactly(tmp_path: Path) -> None:
    whole = TrustPCL(TASK, seed=1, eval_interval=0, **TINY).learn(600)
    first = TrustPCL(TASK, seed=1, eval_interval=0, **TINY).learn(400)
    first.save(tmp_path / "latest.pt", include_replay=True)
    first.close()
    resumed = TrustPCL.load(tmp_path / "latest.pt")
    resumed.learn(200, reset_num_timesteps=False)
    for name in ("policy", "value_net", "target_policy", "target_value"):
        for a, b in zip(getattr(whole, name).parameters(), getattr(resumed, name).parameters()):
            assert torch.equal(a, b), name
    assert whole.lam == resumed.lam and whole.train_steps == resumed.train_steps
    assert np.array_equal(whole.replay.obs, resumed.replay.obs)
    whole.close()
    resumed.close()


def test_the_command_line_trains_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli"
    sets = [x for k, v in TINY.items() for x in ("--set", f"{k}={v}")]
    base = ["train", "--algo", "trust-pcl", "--env", TASK, "--timesteps", "400", "--out", str(out), "--no-progress"]
    assert main([*base, "--stop-after", "200", *sets, "--set", "eval_async=false"]) == 0
    assert main(["train", "--resume", str(out), "--no-progress", "--stop-after", "400"]) == 0
    assert [int(r["iteration"]) for r in _rows(RunPaths(out).metrics)] == [1, 2]
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert "trust-pcl InvertedPendulum-v5 step 400" in capsys.readouterr().out


@pytest.mark.slow
def test_trust_pcl_learns_inverted_pendulum(tmp_path: Path) -> None:
    model = TrustPCL(TASK, seed=0, run_dir=tmp_path / "run", eval_episodes=5, eval_max_steps=5000)
    model.learn(60_000)
    model.close()
    returns = [float(r["eval_return"]) for r in _rows(RunPaths(tmp_path / "run").eval)]
    # about 20 at the start; with the authors' divergence bound of 0.001 the relative-entropy weight holds the
    # policy close to its lagged copy, and the return climbs slowly (114 by 47k steps with seed 0)
    assert max(returns[:3]) < 40 and max(returns) >= 100, returns
