"""What every native peer (ACKTR, Trust-PCL, SQL: discrl.peers) does the same way, one parametrised test per
behaviour as SB3 tests its algorithms: the run folder, ``Trainer.load`` and ``predict``; an exact resume of
its whole state; the command line's train, stop, resume and eval; refusals in one line. What is one
algorithm's own (its defaults, its math, its learning) is in its own test file."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from discrl import ACKTR, SQL, SettingsError, Trainer, TrustPCL
from discrl.algorithms import settings_class
from discrl.cli import main
from discrl.peers.native import NativeTrainer
from discrl.training.checkpoint import read_checkpoint
from discrl.training.run_folder import RunPaths

TASK = "InvertedPendulum-v5"  # a MuJoCo task: its simulator is saved, so a resume is exact
# Each algorithm's class and its smallest settings that still train every part of it (a row of n_steps).
TINY: dict[str, tuple[type[NativeTrainer], dict[str, Any]]] = {
    "acktr": (ACKTR, {"n_steps": 200, "eval_episodes": 2, "eval_max_steps": 400, "vf_iters": 3, "vf_cold_iter": 2,
                      "hidden_size": 16}),
    "trust-pcl": (TrustPCL, {"n_steps": 200, "eval_episodes": 2, "eval_max_steps": 400, "hidden_size": 16,
                             "replay_batch": 8, "replay_size": 100}),
    "sql": (SQL, {"n_steps": 60, "eval_episodes": 2, "eval_max_steps": 400, "hidden_size": 16, "batch_size": 16,
                  "learning_starts": 30, "buffer_size": 1000, "kernel_particles": 4, "value_particles": 4,
                  "target_update_interval": 20}),
}
BAD = [("acktr", "pi_kl_clip=0", "^pi_kl_clip: must be in"), ("acktr", "momentum=1", "^momentum: must be in"),
       ("acktr", "vf_iters=0", "^vf_iters: must be in"), ("acktr", "pi_lr=fast", "^pi_lr: expected float"),
       ("trust-pcl", "rollout=0", "^rollout: must be in"), ("trust-pcl", "target_lag=1", "^target_lag: must be in"),
       ("trust-pcl", "replay_batch=6000", "^replay_batch: must not exceed replay_size"),
       ("sql", "kernel_particles=1", "^kernel_particles: must be in"),
       ("sql", "kernel_update_ratio=0.01", "^kernel_update_ratio: must leave both fixed and updated"),
       ("sql", "learning_starts=10", "^learning_starts: must be at least batch_size")]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _differences(a: Any, b: Any, where: str = "") -> list[str]:
    """The paths at which two nested states (dicts, lists, tensors, arrays, numbers) differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{where}: keys {sorted(a)} != {sorted(b)}"]
        return [d for k in a for d in _differences(a[k], b[k], f"{where}.{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{where}: {len(a)} != {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]")]
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        return [] if torch.equal(torch.as_tensor(a), torch.as_tensor(b)) else [where]
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return [] if np.array_equal(a, b) else [where]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


@pytest.mark.parametrize("algo", list(TINY))
def test_a_run_folder_a_checkpoint_load_and_predict(algo: str, tmp_path: Path) -> None:
    cls, tiny = TINY[algo]
    row, out = tiny["n_steps"], tmp_path / "run"
    model = cls(TASK, seed=3, run_dir=out, eval_async=False, **tiny)
    model.learn(2 * row)
    model.close()
    paths = RunPaths(out)
    metrics = _rows(paths.metrics)
    assert [int(r["global_step"]) for r in metrics] == [row, 2 * row] == [int(r["global_step"]) for r in
                                                                          _rows(paths.eval)]
    assert all(r[column] != "" for r in metrics for column in cls.stats_columns)
    config = json.loads(paths.config.read_text())
    assert config["algo"] == algo and config["settings"]["seed"] == 3 and paths.tensorboard.is_dir()
    latest, final = read_checkpoint(paths.latest)["model"], read_checkpoint(paths.final)["model"]
    if "replay" in latest:  # final.pt acts; latest.pt goes on, with the replay
        assert latest["replay"]["pos"] == model.replay.pos > 0 and final["replay"] is None
    loaded = Trainer.load(paths.final)  # the registry's class for the checkpoint's algorithm
    assert type(loaded) is cls and loaded.num_timesteps == 2 * row and loaded.settings == model.settings
    obs = np.zeros(4, np.float32)
    action = loaded.predict(obs, deterministic=True)[0]
    assert action.shape == (1,) and -3 <= float(action[0]) <= 3  # on the task's bounds
    assert np.array_equal(action, model.predict(obs, deterministic=True)[0])
    assert loaded.predict(np.zeros((5, 4)))[0].shape == (5, 1)
    with pytest.raises(ValueError, match="NaN or inf"):
        loaded.predict(np.full(4, np.nan))
    with pytest.raises(ValueError, match="expected shape"):
        loaded.predict(np.zeros(3))
    loaded.close()


@pytest.mark.parametrize("algo", list(TINY))
def test_a_resume_from_latest_goes_on_with_every_piece_of_state_as_without_a_break(algo: str, tmp_path: Path) -> None:
    """Three rows straight, or two rows, a checkpoint with the replay and the episodes, and a third: the whole
    state (weights, optimisers, the algorithm's own state, the replay, random generators, the simulator) equal."""
    cls, tiny = TINY[algo]
    row = tiny["n_steps"]
    whole = cls(TASK, seed=1, eval_interval=0, **tiny).learn(3 * row)
    first = cls(TASK, seed=1, eval_interval=0, **tiny).learn(2 * row)
    first.save(tmp_path / "latest.pt", include_replay=True)
    first.close()
    resumed = cls.load(tmp_path / "latest.pt")
    resumed.learn(row, reset_num_timesteps=False)
    a, b = whole.state_dict(include_replay=True), resumed.state_dict(include_replay=True)
    assert a["num_timesteps"] == 3 * row and a["rollout"] is not None
    assert _differences({**a, "wall_time": 0}, {**b, "wall_time": 0}) == []
    whole.close()
    resumed.close()


@pytest.mark.parametrize("algo", list(TINY))
def test_the_command_line_trains_stops_resumes_and_evaluates(algo: str, tmp_path: Path, capsys) -> None:
    _, tiny = TINY[algo]
    row, out = tiny["n_steps"], tmp_path / "cli"
    sets = [x for k, v in tiny.items() for x in ("--set", f"{k}={v}")]
    base = ["train", "--algo", algo, "--env", TASK, "--timesteps", str(3 * row), "--out", str(out), "--no-progress"]
    assert main([*base, "--stop-after", str(row), *sets, "--set", "eval_async=false"]) == 0
    assert main(["train", "--resume", str(out), "--no-progress", "--stop-after", str(2 * row)]) == 0
    assert [int(r["iteration"]) for r in _rows(RunPaths(out).metrics)] == [1, 2]
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert f"{algo} {TASK} step {2 * row}" in capsys.readouterr().out


@pytest.mark.parametrize("algo, bad, message", BAD)
def test_a_bad_setting_is_refused_in_one_line(algo: str, bad: str, message: str, tmp_path: Path, capsys) -> None:
    key, value = bad.split("=")
    with pytest.raises(SettingsError, match=message):
        settings_class(algo)(**{key: json.loads(value) if value != "fast" else value})
    assert main(["train", "--algo", algo, "--env", TASK, "--out", str(tmp_path / "x"), "--set", bad]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and key in err and not (tmp_path / "x").exists()


@pytest.mark.parametrize("algo", list(TINY))
def test_an_unknown_setting_and_another_algorithms_checkpoint_are_refused(algo: str, tmp_path: Path) -> None:
    cls, tiny = TINY[algo]
    with pytest.raises(SettingsError, match=f"unknown setting for {algo}"):
        cls(TASK, kfac_clip=0.001)
    other_algo = next(a for a in TINY if a != algo)
    other_cls, other_tiny = TINY[other_algo]
    other = other_cls(TASK, seed=0, eval_interval=0, **other_tiny).learn(other_tiny["n_steps"])
    other.save(tmp_path / "other.pt")
    other.close()
    with pytest.raises(ValueError, match=other_algo):
        cls.load(tmp_path / "other.pt")
