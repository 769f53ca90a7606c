"""Promises of the README that no other test checked, or checked only in part (docs/promises.md)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import discrl
from discrl import DISC, PPO, DISCSettings, EnvFailure, PPOAMBERSettings, PPOSettings, TrainingDiverged
from discrl.cli import main
from discrl.common.config import parse_overrides
from discrl.training.checkpoint import read_checkpoint
from discrl.training.run_folder import METRIC_COLUMNS

ROOT = Path(__file__).resolve().parent.parent
TINY_SET = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_episodes=2",
            "eval_max_steps=400", "checkpoint_interval=1"]


def _sets(*extra: str) -> list[str]:
    return [word for item in (*TINY_SET, *extra) for word in ("--set", item)]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _tiny_run(folder: Path, steps: int = 128, *extra: str) -> list[str]:
    return ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--seed", "0", "--timesteps", str(steps),
            "--out", str(folder), *_sets(*extra)]


# ---------------------------------------------------------------- the Python API: callbacks


def test_a_callback_subclass_gets_its_three_hooks_in_order_and_a_later_list_member_s_false_stops(tiny) -> None:
    heard: list[str] = []

    class Recorder(discrl.Callback):
        def on_training_start(self, model) -> None:  # noqa: ANN001
            heard.append(f"start at {model.num_timesteps}")

        def on_iteration(self, model, metrics) -> None:  # noqa: ANN001
            heard.append(f"iteration {metrics['iteration']}")

        def on_training_end(self, model) -> None:  # noqa: ANN001
            heard.append(f"end at {model.num_timesteps}")

    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.learn(64 * 6, callback=[Recorder(), lambda m, row: None, lambda m, row: row["iteration"] < 2])
    assert heard == ["start at 0", "iteration 1", "iteration 2", "end at 128"]
    assert model.iteration == 2  # eval_async=False: the stop comes at once
    model.close()


def test_the_callback_s_metrics_are_the_rows_written_to_metrics_csv(tiny, tmp_path: Path) -> None:
    seen: list[dict] = []
    model = PPO("Pendulum-v1", seed=0, run_dir=tmp_path / "run", tensorboard=False, **tiny)
    model.learn(64 * 3, callback=lambda m, row: seen.append(dict(row)))
    model.close()
    written = _rows(tmp_path / "run" / "metrics.csv")
    assert [int(r["iteration"]) for r in written] == [row["iteration"] for row in seen] == [1, 2, 3]
    for row, line in zip(seen, written, strict=True):
        assert list(line) == list(METRIC_COLUMNS)
        for column in METRIC_COLUMNS:
            value = row[column]
            if value is None or (isinstance(value, float) and math.isnan(value)):
                assert line[column] == "", column
            else:
                assert float(line[column]) == value, column  # the very number, not a rounding of it


def test_with_background_evaluation_the_stop_comes_within_two_iterations_and_those_rows_are_logged(
    tiny, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    seen: list[int] = []
    model = PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False,
                **{**tiny, "eval_async": True, "checkpoint_interval": 100})
    model.learn(64 * 10, callback=lambda m, row: seen.append(row["iteration"]) or False)
    model.close()
    assert seen == [1] and 1 <= model.iteration <= 3
    rows = _rows(run / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(1, model.iteration + 1))
    assert all(r["eval_return"] != "" for r in rows)  # each with its evaluation
    assert [int(r["iteration"]) for r in _rows(run / "eval.csv")] == list(range(1, model.iteration + 1))


# ---------------------------------------------------------------- the Python API: saving, progress, scripts


def test_a_plain_save_leaves_the_replay_store_out_and_include_replay_keeps_it(tiny, tmp_path: Path) -> None:
    model = DISC("Pendulum-v1", seed=0, **tiny)
    model.learn(64 * 2)
    model.save(tmp_path / "plain.pt")
    model.save(tmp_path / "full.pt", include_replay=True)
    model.close()
    assert read_checkpoint(tmp_path / "plain.pt")["replay"] is None
    assert read_checkpoint(tmp_path / "full.pt")["replay"] is not None


@pytest.mark.parametrize("progress_bar", [True, False])
def test_learn_draws_a_progress_bar_on_stderr_only_when_asked(progress_bar: bool, tiny, capsys) -> None:
    model = PPO("Pendulum-v1", seed=0, **tiny)
    capsys.readouterr()
    model.learn(128, progress_bar=progress_bar)
    model.close()
    err = capsys.readouterr().err
    assert ("ppo Pendulum-v1: " in err and "128/128" in err) is progress_bar, err


@pytest.mark.parametrize("no_progress", [True, False])
def test_train_draws_its_progress_bar_unless_no_progress(no_progress: bool, tmp_path: Path, capsys) -> None:
    capsys.readouterr()
    assert main([*_tiny_run(tmp_path / "run", 128), *(["--no-progress"] if no_progress else [])]) == 0
    err = capsys.readouterr().err
    assert ("ppo Pendulum-v1: " in err and "128/128" in err) is not no_progress, err


def test_a_script_without_the_main_guard_trains_with_eval_async_false_without_a_word(tmp_path: Path) -> None:
    script = tmp_path / "unguarded.py"
    script.write_text("from discrl import PPO\n"
                      "model = PPO('Pendulum-v1', n_steps=64, eval_episodes=2, eval_max_steps=400, eval_async=False, "
                      f"run_dir={str(tmp_path / 'run')!r})\n"
                      "model.learn(192)\nprint('trained', model.num_timesteps)\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0 and "trained 192" in done.stdout, done.stderr
    assert done.stderr == ""
    assert [r["iteration"] for r in _rows(tmp_path / "run" / "eval.csv")] == ["1", "2", "3"]


# ---------------------------------------------------------------- the Python API: what ends a run


def test_a_nan_parameter_after_an_update_with_finite_losses_is_training_diverged_naming_it(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, **tiny)
    update = model._update
    losses: list[dict] = []

    def update_then_poison(p):  # noqa: ANN001, ANN202
        stats = update(p)
        if model.iteration == 1:
            with torch.no_grad():
                model.policy.log_std[0] = float("nan")
            losses.append(stats)
        return stats

    model._update = update_then_poison
    with pytest.raises(TrainingDiverged, match=r"^iteration 2: non-finite log_std$"):
        model.learn(64 * 4)
    assert all(np.isfinite(losses[0][k]) for k in ("policy_loss", "value_loss", "j_penalty"))
    assert model.iteration == 1
    model.close()


class _NaNReward(gym.Wrapper):
    """Pendulum whose 173rd step (iteration 3 with n_steps 64, index 44 of its batch) gives a NaN reward."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps = 0

    def step(self, action):  # noqa: ANN001, ANN201
        self.steps += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float("nan") if self.steps == 64 * 2 + 45 else reward, terminated, truncated, info


gym.register("discrl-test/NaNRewardInTraining-v0", entry_point=lambda **kw: _NaNReward(gym.make("Pendulum-v1", **kw)),
             max_episode_steps=200)


def test_a_nan_reward_in_training_ends_the_run_with_an_env_failure_that_says_where(tiny) -> None:
    model = PPO("discrl-test/NaNRewardInTraining-v0", seed=0, **{**tiny, "eval_interval": 0})
    with pytest.raises(EnvFailure, match=r"^iteration 3: non-finite reward nan at step 44 of the batch, "
                                         r"environment 0$"):
        model.learn(64 * 5)
    assert model.iteration == 2
    model.close()


# ---------------------------------------------------------------- the command line


def test_train_defaults_to_seed_0_a_1m_step_schedule_automatic_threads_and_a_folder_under_runs(
    tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--algo", "ppo", "--env", "Pendulum-v1", "--stop-after", "64", "--no-progress",
                 *_sets()]) == 0
    (run,) = (tmp_path / "runs").iterdir()
    assert run.name.startswith("ppo_Pendulum-v1_s0_")
    config = json.loads((run / "config.json").read_text())
    assert config["schedule_timesteps"] == 1_000_000 and config["target_timesteps"] == 64
    assert config["settings"]["seed"] == 0 and config["settings"]["torch_threads"] == 0


def test_train_threads_sets_torch_threads(tmp_path: Path) -> None:
    try:
        assert main([*_tiny_run(tmp_path / "run", 64), "--threads", "2", "--no-progress"]) == 0
    finally:
        torch.set_num_threads(1)
    assert json.loads((tmp_path / "run" / "config.json").read_text())["settings"]["torch_threads"] == 2


def test_train_refuses_set_seed_and_sweep_refuses_set_torch_threads_in_one_line(tmp_path: Path, capsys) -> None:
    capsys.readouterr()
    assert main([*_tiny_run(tmp_path / "run", 64), "--set", "seed=3", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "seed: give it as --seed" in err[0], err
    assert not (tmp_path / "run").exists()

    assert main(["sweep", "--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "64", "--jobs", "1", *_sets(),
                 "--set", "torch_threads=2", "--out", str(tmp_path / "sweep")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "torch_threads: give it as --threads" in err[0], err
    assert not (tmp_path / "sweep").exists()


def test_eval_of_a_checkpoint_file_runs_ten_episodes_by_default(tiny, tmp_path: Path, capsys) -> None:
    model = PPO("Pendulum-v1", seed=0, run_dir=tmp_path / "run", tensorboard=False, **tiny)
    model.learn(64)
    model.close()
    capsys.readouterr()
    assert main(["eval", str(tmp_path / "run" / "checkpoints" / "final.pt")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "ppo Pendulum-v1 step 64: mean return" in out[0] and "over 10 episodes (2000 steps)" in out[0], out
    returns = out[1].removeprefix("returns: ").split()
    assert len(returns) == 10 and all(np.isfinite(float(r)) for r in returns)


def test_a_diverged_train_writes_error_txt_with_the_step_the_error_and_its_traceback(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    from discrl.training.trainer import Trainer

    update = Trainer._update

    def nan_loss_in_iteration_2(self, p):  # noqa: ANN001, ANN202
        stats = update(self, p)
        return {**stats, "value_loss": float("nan")} if self.iteration == 1 else stats

    monkeypatch.setattr(Trainer, "_update", nan_loss_in_iteration_2)
    out = tmp_path / "run"
    capsys.readouterr()
    assert main([*_tiny_run(out, 192), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "training diverged: iteration 2: non-finite value_loss" in err[0], err
    text = (out / "error.txt").read_text()
    assert "at step 64 (iteration 2): TrainingDiverged: iteration 2: non-finite value_loss" in text
    assert "Traceback (most recent call last)" in text


def test_tensorboard_holds_the_scalars_of_metrics_csv(tiny, tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    model = PPO("Pendulum-v1", seed=0, run_dir=run, **tiny)
    model.learn(64 * 3)
    model.close()
    events = EventAccumulator(str(run / "tb"))
    events.Reload()
    rows = _rows(run / "metrics.csv")
    for tag in ("lr", "value_loss", "eval_return"):
        scalars = events.Scalars(f"discrl/{tag}")
        assert [s.step for s in scalars] == [int(r["global_step"]) for r in rows]
        assert [s.value for s in scalars] == pytest.approx([float(r[tag]) for r in rows], rel=1e-6)


def test_a_resume_of_a_classic_control_run_says_in_one_line_that_it_goes_on_with_fresh_episodes(
    tmp_path: Path
) -> None:
    out = tmp_path / "run"
    assert main([*_tiny_run(out, 192), "--stop-after", "128", "--no-progress"]) == 0
    done = subprocess.run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(out), "--stop-after", "192",
                           "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    said = [line for line in done.stderr.splitlines() if "fresh episodes" in line]
    assert len(said) == 1, done.stderr
    assert said[0].startswith("discrl: warning: resuming at step 128 with fresh episodes, because ")
    assert said[0].endswith("not bit-identical to one never interrupted")
    assert [r["iteration"] for r in _rows(out / "metrics.csv")] == ["1", "2", "3"]


def test_status_takes_no_lock_and_opens_no_checkpoint(tiny, tmp_path: Path) -> None:
    run = tmp_path / "run"
    model = PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny)
    model.learn(64 * 2)
    model.close()
    probe = (
        "import sys\n"
        "touched = []\n"
        "def hook(event, args):\n"
        "    if event in ('fcntl.flock', 'fcntl.lockf') or event == 'fcntl.fcntl' and args[1] in (5, 6, 7):\n"
        "        touched.append(event)\n"
        "    if event == 'open' and str(args[0]).endswith('.pt'):\n"
        "        touched.append(str(args[0]))\n"
        "sys.addaudithook(hook)\n"
        "from discrl.cli import main\n"
        f"code = main(['status', {str(run)!r}])\n"
        "print('touched:', touched)\n"
        "sys.exit(code)\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert "| done |" in done.stdout and "touched: []" in done.stdout, done.stdout


def test_sweep_json_is_rewritten_atomically_a_failed_write_leaves_the_old_file_whole(
    tmp_path: Path, monkeypatch
) -> None:
    from discrl.sweeps import manifest

    m = manifest.Manifest(tmp_path, "local")
    m.add("ppo_Pendulum-v1_s0", algo="ppo", seed=0)
    before = (tmp_path / "sweep.json").read_text()

    def dump_half_then_fail(obj, f, **kwargs) -> None:  # noqa: ANN001
        f.write(json.dumps(obj, **kwargs)[:20])
        f.flush()
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as patch:
        patch.setattr(manifest.json, "dump", dump_half_then_fail)
        with pytest.raises(OSError, match="No space left"):
            m.update("ppo_Pendulum-v1_s0", state="running", attempt=True)
    assert (tmp_path / "sweep.json").read_text() == before
    assert manifest.Manifest.read(tmp_path)["ppo_Pendulum-v1_s0"]["state"] == "pending"


def test_a_failed_write_of_sweep_json_leaves_no_temporary_file(tmp_path: Path, monkeypatch) -> None:
    from discrl.sweeps import manifest

    m = manifest.Manifest(tmp_path, "local")
    m.add("ppo_Pendulum-v1_s0", algo="ppo", seed=0)

    def dump_half_then_fail(obj, f, **kwargs) -> None:  # noqa: ANN001
        f.write(json.dumps(obj, **kwargs)[:20])
        raise OSError(28, "No space left on device")

    with monkeypatch.context() as patch:
        patch.setattr(manifest.json, "dump", dump_half_then_fail)
        with pytest.raises(OSError):
            m.update("ppo_Pendulum-v1_s0", state="running")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.json"]


# ---------------------------------------------------------------- settings


@pytest.mark.parametrize(("spelling", "value"), [("true", True), ("yes", True), ("on", True), ("1", True),
                                                 ("false", False), ("no", False), ("off", False), ("0", False)])
def test_a_switch_takes_each_of_the_eight_spellings(spelling: str, value: bool) -> None:
    for key in ("eval_async", "self_normalize"):
        assert parse_overrides([f"{key}={spelling}"], DISCSettings) == {key: value}
        assert getattr(DISCSettings(**parse_overrides([f"{key}={spelling}"], DISCSettings)), key) is value


# The README's table of what differs between the three algorithms, and its list of the shared defaults.
README_TABLE = {
    "replay_batches": (1, 64, 64),
    "objective": ("joint_clip", "joint_clip", "dim_clip"),
    "clip_eps": (0.2, 0.2, 0.4),
    "estimator": ("gae", "gae", "gae_v"),
    "inclusion": ("joint", "joint", "dim"),
    "batch_eps": (0.1, 0.1, 0.1),
    "penalty": ("none", "none", "is"),
    "j_targ": (0.001, 0.001, 0.001),
}
README_SHARED = {
    "n_steps": 2048, "num_envs": 1, "epochs": 10, "grad_steps": 32, "minibatch_size": 64, "gamma": 0.99, "lam": 0.95,
    "lr": 3e-4, "lr_min": 1e-4, "adam_eps": 1e-5, "max_grad_norm": 0.0, "vf_coef": 0.5, "alpha_is_init": 1.0,
    "alpha_is_min": 2.0**-10, "alpha_is_max": 64.0, "self_normalize": True, "hidden_size": 64, "hidden_layers": 2,
    "normalize_obs": True, "normalize_reward": True, "obs_clip": 10.0, "reward_clip": 10.0, "eval_interval": 1,
    "eval_episodes": 10, "eval_max_steps": 20480, "eval_async": True, "eval_yield_threads": False,
    "checkpoint_interval": 50, "device": "cpu", "torch_threads": 0, "sampler": "gymnasium", "env_kwargs": {},
    "matmul_precision": "highest", "seed": 0,
    # the switches to the reference's behaviour, and the minibatch sampling
    "timeout_as_terminal": False, "clip_actions": True, "always_use_current": True,
    "minibatch_sampling": "replacement",
}


def test_the_three_algorithms_differ_only_in_the_table_s_defaults_with_its_values() -> None:
    ppo, amber, disc = (cls().to_dict() for cls in (PPOSettings, PPOAMBERSettings, DISCSettings))
    assert set(ppo) == set(amber) == set(disc) == set(README_TABLE) | set(README_SHARED)
    differing = {k for k in ppo if not ppo[k] == amber[k] == disc[k]}
    assert differing <= set(README_TABLE)
    for key, values in README_TABLE.items():
        assert (ppo[key], amber[key], disc[key]) == values, key


def test_the_shared_defaults_are_the_readme_s() -> None:
    for cls in (PPOSettings, PPOAMBERSettings, DISCSettings):
        values = cls().to_dict()
        assert {k: values[k] for k in README_SHARED} == README_SHARED, cls.__name__


# ---------------------------------------------------------------- the committed checkpoints

CAMPAIGN = sorted((ROOT / "checkpoints" / "campaign").glob("*/*/checkpoints/latest.pt"))


@pytest.mark.parametrize("path", CAMPAIGN, ids=[p.parent.parent.name for p in CAMPAIGN])
def test_every_committed_campaign_checkpoint_opens_without_trust_as_format_4(path: Path) -> None:
    state = read_checkpoint(path, tensors=False)
    assert state["format_version"] == 4
    algo, env_id, seed = path.parent.parent.name.split("_")
    assert (state["algo"], state["env_id"], f"s{state['settings']['seed']}") == (algo, env_id, seed)


def test_the_campaign_s_ten_million_step_seed_0_policies_are_committed() -> None:
    names = {p.parent.parent.name for p in CAMPAIGN}  # more seeds join as the campaign goes on
    assert {"disc_Humanoid-v5_s0", "disc_HumanoidStandup-v5_s0", "ppo_Humanoid-v5_s0",
            "ppo_HumanoidStandup-v5_s0"} <= names
