"""Promises of the README that no other test checked, or checked only in part (docs/promises.md)."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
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
    "matmul_precision": "highest", "precision": "fp32", "seed": 0,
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
def test_every_committed_campaign_checkpoint_opens_without_trust(path: Path) -> None:
    from discrl.training.checkpoint import FORMAT_VERSION

    state = read_checkpoint(path, tensors=False)  # of format 4 or 5, migrated to the current one
    assert state["format_version"] == FORMAT_VERSION
    algo, env_id, seed = path.parent.parent.name.split("_")
    assert (state["algo"], state["env_id"], f"s{state['settings']['seed']}") == (algo, env_id, seed)


def test_the_campaign_s_ten_million_step_seed_0_policies_are_committed() -> None:
    names = {p.parent.parent.name for p in CAMPAIGN}  # more seeds join as the campaign goes on
    assert {"disc_Humanoid-v5_s0", "disc_HumanoidStandup-v5_s0", "ppo_Humanoid-v5_s0",
            "ppo_HumanoidStandup-v5_s0"} <= names


# ---------------------------------------------------------------- signals


def test_a_second_signal_within_half_a_second_is_the_same_stop_and_one_after_it_stops_at_once(monkeypatch) -> None:
    from discrl.common.signals import GracefulStop, Interrupted

    class Model:
        stops = 0

        def request_stop(self) -> None:
            self.stops += 1

    clock = iter([100.0, 100.49, 100.51])  # the first; 0.49 s later, the same stop; 0.51 s later, a second one
    monkeypatch.setattr("discrl.common.signals.time.monotonic", lambda: next(clock))
    model = Model()
    stop = GracefulStop(model)
    stop._handle(signal.SIGTERM, None)
    try:
        stop._handle(signal.SIGINT, None)
    except Interrupted:  # a KeyboardInterrupt: caught here, so that it fails this test rather than ending the run
        pytest.fail("a second signal 0.49 s after the first stopped at once")
    assert model.stops == 1
    with pytest.raises(Interrupted) as info:
        stop._handle(signal.SIGINT, None)
    assert info.value.signum == signal.SIGINT and model.stops == 1


# ---------------------------------------------------------------- evaluation


def _pendulum_registration(env_id: str, **kwargs) -> None:  # noqa: ANN003
    gym.registry.pop(env_id, None)
    gym.register(env_id, **{"entry_point": "gymnasium.envs.classic_control.pendulum:PendulumEnv",
                            "max_episode_steps": 200, **kwargs})


@pytest.mark.parametrize("otherwise", [
    {"entry_point": "gymnasium.envs.classic_control.continuous_mountain_car:Continuous_MountainCarEnv"},
    {"kwargs": {"g": 5.0}},
    {"max_episode_steps": 50},
], ids=["another entry point", "other keyword arguments", "another time limit"])
def test_an_evaluation_process_that_builds_the_task_otherwise_refuses_to_evaluate_it(otherwise: dict) -> None:
    from discrl.training.envs import registration
    from discrl.training.evaluation import evaluator_as_built_by

    env_id = "discrl-test/BuiltOtherwise-v0"
    _pendulum_registration(env_id, kwargs={"g": 10.0})
    parents = registration(env_id)  # what the trainer sends the evaluation process
    evaluator, why = evaluator_as_built_by(parents, env_id, 2, 400, 1, {})
    assert evaluator is not None and why is None  # built alike: it evaluates
    evaluator.close()
    _pendulum_registration(env_id, **{"kwargs": {"g": 10.0}, **otherwise})  # the child's registry holds another
    try:
        evaluator, why = evaluator_as_built_by(parents, env_id, 2, 400, 1, {})
        assert evaluator is None and why.startswith(f"the evaluation process builds {env_id!r} otherwise ("), why
    finally:
        gym.registry.pop(env_id)


class _EndsBySeed(gym.Env):
    """Reward 1 a step; an episode reset with an even seed ends itself after 5 steps, one with an odd seed after 25."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        super().reset(seed=seed)
        self.t, self.length = 0, 5 if seed % 2 == 0 else 25
        return np.zeros(3, np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN201
        self.t += 1
        return np.zeros(3, np.float32), 1.0, self.t >= self.length, False, {}


gym.register("discrl-test/EndsBySeed-v0", entry_point=_EndsBySeed)


def test_an_episode_cut_by_the_step_cap_is_left_out_of_the_mean() -> None:
    from discrl.training.evaluation import Evaluator

    evaluator = Evaluator("discrl-test/EndsBySeed-v0", 4, 40)  # a cap of 10 steps per episode
    mean, returns, steps = evaluator.run(lambda obs: np.zeros((len(obs), 1), np.float32), 6)
    evaluator.close()
    # seeds 6 and 8 finish after 5 steps (return 5); seeds 7 and 9 are cut at 10 (return 10) and left out
    assert (mean, returns, steps) == (5.0, [5.0, 5.0], 5 + 10 + 5 + 10)


# ---------------------------------------------------------------- the estimators


def _torch_ops(fn, *args) -> int:  # noqa: ANN001, ANN002
    from torch.utils._python_dispatch import TorchDispatchMode

    class Count(TorchDispatchMode):
        ops = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):  # noqa: ANN001, ANN204
            Count.ops += 1
            return func(*args, **(kwargs or {}))

    with Count():
        fn(*args)
    return Count.ops


def test_the_reverse_scan_takes_a_fixed_number_of_tensor_operations_per_doubling_of_the_horizon() -> None:
    from discrl.math.estimators import reverse_linear_scan

    counts = [_torch_ops(reverse_linear_scan, torch.ones(2**k, 3), torch.full((2**k, 3), 0.5)) for k in range(3, 11)]
    growth = np.diff(counts)
    # one more pass of the doubling scan for each doubling of T: log-depth, no Python loop over time
    assert len(set(growth.tolist())) == 1 and 0 < growth[0] <= 20, counts


# ---------------------------------------------------------------- the settings' switches


def test_always_use_current_false_lets_the_inclusion_rule_leave_the_current_batch_out(tiny, monkeypatch) -> None:
    from discrl.training import prepare as prepare_module

    select = prepare_module.select_batches

    def current_batch_fails(s, log_rho_dim, offsets):  # noqa: ANN001, ANN202
        included, by_age = select(s, log_rho_dim, offsets)
        return [True] * (len(included) - 1) + [False], by_age  # every old batch passes, the current one fails

    monkeypatch.setattr(prepare_module, "select_batches", current_batch_fails)
    used = {}
    for always in (True, False):
        rows: list[dict] = []
        model = DISC("Pendulum-v1", seed=0, **{**tiny, "eval_interval": 0, "always_use_current": always})
        model.learn(64 * 3, callback=lambda m, row: rows.append(row))  # noqa: B023
        model.close()
        used[always] = [row["batches_used"] for row in rows]
    # stored: 1, 2, 3 batches; alone in the store, the current batch trains even when it failed the rule
    assert used == {True: [1, 2, 3], False: [1, 1, 2]}


class _BoundsRecorder(gym.Env):
    """Actions bounded to [-0.05, 0.05], so that most of a std-1 policy's samples lie beyond; records what step gets."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-0.05, 0.05, (2,), np.float32)
    sent: list[np.ndarray] = []

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        super().reset(seed=seed)
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN201
        type(self).sent.append(np.array(action, np.float32))
        return self.np_random.uniform(-1, 1, 3).astype(np.float32), float(-np.sum(np.square(action))), False, False, {}


gym.register("discrl-test/BoundsRecorder-v0", entry_point=_BoundsRecorder, max_episode_steps=32)


@pytest.mark.parametrize("clip_actions", [True, False])
def test_clip_actions_sends_the_clipped_sample_and_stores_the_raw_one_or_sends_it_raw(clip_actions: bool,
                                                                                         tiny) -> None:
    _BoundsRecorder.sent.clear()
    model = PPO("discrl-test/BoundsRecorder-v0", seed=0, **{**tiny, "eval_interval": 0, "clip_actions": clip_actions})
    model.learn(64)
    (batch,) = list(model.store)
    model.close()
    stored = batch.actions.reshape(64, 2).numpy()
    sent = np.stack(_BoundsRecorder.sent)
    assert sent.shape == (64, 2)
    assert (np.abs(stored) > 0.05).mean() > 0.5  # the store holds the samples themselves, mostly out of bounds
    if clip_actions:
        np.testing.assert_array_equal(sent, np.clip(stored, -0.05, 0.05))
    else:
        np.testing.assert_array_equal(sent, stored)


# ---------------------------------------------------------------- curves and aggregates


def _eval_run(root: Path, name: str, seed: int, points: list[tuple[int, float]]) -> Path:
    """A DISC Pendulum run folder with only its config.json, eval.csv and metrics.csv."""
    run = root / name
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"algo": "disc", "env_id": "Pendulum-v1", "schedule_timesteps":
                                                 points[-1][0], "settings": {"seed": seed, "n_steps": 2048,
                                                                             "num_envs": 1, "lr": 3e-4}}))
    with (run / "eval.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["global_step", "iteration", "eval_return", "episode_returns"])
        writer.writerows([step, i, value, f"{value:.3f}"] for i, (step, value) in enumerate(points, 1))
    with (run / "metrics.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["iteration", "global_step", "wall_time", "lr"])
        writer.writerows([i, step, float(i), 3e-4] for i, (step, _) in enumerate(points, 1))
    return run


def test_the_plotted_band_is_the_mean_plus_and_minus_one_sample_std_across_seeds(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from discrl.analysis.plotting import _curve

    slopes = (1.0, 2.0, 4.0)
    runs = [_eval_run(tmp_path, f"s{seed}", seed, [(100 * k, slope * k) for k in range(1, 13)])
            for seed, slope in enumerate(slopes)]
    fig, ax = plt.subplots()
    _curve(ax, "DISC", runs, "Pendulum-v1", 3)
    (band,) = ax.collections
    vertices = band.get_paths()[0].vertices
    k = np.arange(3, 13)
    averages = np.array([[slope * (j - 1) for j in k] for slope in slopes])  # each seed's 3-point average
    mean, std = averages.mean(axis=0), averages.std(axis=0, ddof=1)
    for step, low, high in zip(100 * k, mean - std, mean + std, strict=True):
        ys = vertices[np.isclose(vertices[:, 0], step), 1]
        assert ys.min() == pytest.approx(low) and ys.max() == pytest.approx(high), step
    plt.close(fig)


def test_the_bootstrap_resamples_the_runs_of_each_task_within_that_task(monkeypatch) -> None:
    from discrl.analysis import aggregate

    few, many = np.array([0.0, 1.0]), np.linspace(100.0, 119.0, 20)  # 2 runs of one task, 20 of another
    seen: list[np.ndarray] = []
    iqm = aggregate.iqm
    monkeypatch.setattr(aggregate, "iqm", lambda values: seen.append(np.asarray(values)) or iqm(values))
    aggregate.iqm_with_ci({"A": few, "B": many}, resamples=200)
    assert len(seen) >= 200
    for values in seen:  # every resample keeps 2 runs of A and 20 of B
        assert len(values) == 22 and (values < 50).sum() == 2, values

    drawn: list[tuple[int, int]] = []
    p_greater = aggregate._p_greater

    def spy(x, y):  # noqa: ANN001, ANN202
        drawn.append((len(x), len(y)))
        assert set(x) <= set(few) | set(many) and (set(x) <= set(few)) == (len(x) == 2)
        return p_greater(x, y)

    monkeypatch.setattr(aggregate, "_p_greater", spy)
    aggregate.probability_of_improvement_with_ci({"A": few, "B": many}, {"A": few + 0.5, "B": many + 0.5},
                                                 resamples=200)
    assert set(drawn) == {(2, 2), (20, 20)}


# ---------------------------------------------------------------- the table's paper figures


@pytest.mark.parametrize("neutral", [
    {"seed": 4}, {"torch_threads": 2}, {"device": "cuda"}, {"eval_async": False}, {"eval_yield_threads": True},
    {"checkpoint_interval": 7}, {"eval_interval": 5},
], ids=lambda d: next(iter(d)))
def test_the_table_quotes_the_paper_s_figure_whatever_the_settings_that_do_not_change_learning(
    neutral: dict, tmp_path: Path
) -> None:
    from discrl.analysis.runs import paper_figure

    for algo, settings, expected in (
        ("disc", DISCSettings().to_dict(), "7413.89 ± 635.30 (3M)"),
        ("ppo-amber", PPOAMBERSettings(batch_eps=0.2).to_dict(), "4073.58 (3M)"),
    ):
        run = tmp_path / algo
        run.mkdir()
        (run / "config.json").write_text(json.dumps({"algo": algo, "env_id": "HalfCheetah-v5",
                                                     "settings": {**settings, **neutral},
                                                     "schedule_timesteps": 3_000_000}))
        assert paper_figure(run) == expected, algo


def test_the_table_quotes_ppo_amber_s_figure_for_eps_b_0_1_and_0_2_only(tmp_path: Path) -> None:
    from discrl.analysis.runs import paper_figure

    figures = {}
    for eps_b in (0.1, 0.2, 0.3):
        run = tmp_path / str(eps_b)
        run.mkdir()
        (run / "config.json").write_text(json.dumps({"algo": "ppo-amber", "env_id": "HalfCheetah-v5",
                                                     "settings": PPOAMBERSettings(batch_eps=eps_b).to_dict(),
                                                     "schedule_timesteps": 3_000_000}))
        figures[eps_b] = paper_figure(run)
    assert figures[0.1] is not None and figures[0.2] == "4073.58 (3M)" and figures[0.1] != figures[0.2]
    assert figures[0.3] is None


# ---------------------------------------------------------------- the run folder


def _documented_columns(section: str) -> list[str]:
    """The columns that docs/reference/run-folder.md's table under ``## SECTION`` names, in its order."""
    import re

    text = (ROOT / "docs" / "reference" / "run-folder.md").read_text()
    body = text.split(f"## {section}\n", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in body.splitlines() if line.startswith("| `")]
    return [name for row in rows for name in re.findall(r"`([^`]+)`", row.split(" | ")[0])]


def test_metrics_csv_and_eval_csv_have_the_documented_columns_in_their_order(tiny, tmp_path: Path) -> None:
    run = tmp_path / "run"
    model = DISC("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny)
    model.learn(64 * 2)
    model.close()
    documented = _documented_columns("metrics.csv")
    assert len(documented) == 35
    with (run / "metrics.csv").open() as f:
        assert next(csv.reader(f)) == documented
    with (run / "eval.csv").open() as f:
        assert next(csv.reader(f)) == _documented_columns("eval.csv")
    rows = _rows(run / "metrics.csv")
    assert [r["iteration"] for r in rows] == ["1", "2"]  # counted from 1, as the table says


# The paper's Table 2 figures of the three algorithms that have no implementation to run here.
PAPER_ONLY = {  # task: (ACKTR, Trust-PCL, SQL)
    "Ant-v5": (3015.22, 5482.45, 2802.18), "HalfCheetah-v5": (3678.57, 5597.58, 6673.42),
    "Hopper-v5": (3004.15, 3073.03, 2432.42), "Humanoid-v5": (4814.80, 138.46, 5010.72),
    "HumanoidStandup-v5": (109655.30, 79492.38, 138996.84), "Walker2d-v5": (2350.81, 2226.43, 2592.78),
}


def test_table_2_s_acktr_trust_pcl_and_sql_columns_hold_the_paper_s_figures_for_every_task() -> None:
    from discrl.analysis.report import paper_layout
    from discrl.analysis.runs import PAPER_TABLE2, TABLE2_COLUMNS

    lines = paper_layout([], TABLE2_COLUMNS, PAPER_TABLE2).splitlines()
    header = [c.strip() for c in lines[0].split("|")[2:-1]]
    assert header[3:6] == ["ACKTR", "Trust-PCL", "SQL"]
    cells = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in lines[2:]}
    assert sorted(cells) == sorted(PAPER_ONLY)
    for task, figures in PAPER_ONLY.items():
        assert cells[task][3:6] == [f"no run / {value}" for value in figures], task


# ---------------------------------------------------------------- the sweep


def test_a_sweep_without_jobs_or_threads_runs_one_run_per_core_each_with_one_torch_thread(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    from discrl.common.threads import usable_cores
    from discrl.sweeps import sweep

    asked: dict = {}

    def run_sweep(jobs, overrides, parallel, threads, out, retry_failed=False):  # noqa: ANN001, ANN202
        asked.update(parallel=parallel, commands=[sweep.command(job, overrides, threads) for job in jobs])
        return 0

    monkeypatch.setattr(sweep, "run_sweep", run_sweep)
    assert main(["sweep", "--algo", "ppo", "--env", "Pendulum-v1", "--seeds", "0", "1", "--timesteps", "64",
                 "--out", str(tmp_path / "sweep")]) == 0
    assert asked["parallel"] == usable_cores() >= 1
    assert len(asked["commands"]) == 2
    for args in asked["commands"]:
        assert args[args.index("--threads") + 1] == "1"
    assert f"{usable_cores()} at a time, 1 torch thread(s) each" in capsys.readouterr().out


def test_jobs_bounds_how_many_runs_of_a_sweep_live_at_once(tmp_path: Path, monkeypatch) -> None:
    import threading

    from discrl.sweeps import sweep

    lock, live, most = threading.Lock(), [0], [0]
    pairs = threading.Barrier(2, timeout=60)  # two runs must be alive together to pass it

    def attempt(job, overrides, threads, runs, on_event=None):  # noqa: ANN001, ANN202
        with lock:
            live[0] += 1
            most[0] = max(most[0], live[0])
        pairs.wait()
        with lock:
            live[0] -= 1
        return sweep.Outcome(job.name, "finished", job.target)

    monkeypatch.setattr(sweep, "attempt", attempt)
    jobs = sweep.plan(["ppo"], ["Pendulum-v1"], list(range(6)), tmp_path, 64)
    assert sweep.run_sweep(jobs, [], parallel=2, threads=1, out=tmp_path) == 0
    assert most[0] == 2


# ---------------------------------------------------------------- on a Ray cluster (a stand-in for Ray)


class _FakeRay:
    """What cluster.py asks of Ray, recorded: ``init``'s arguments and each task's options."""

    def __init__(self) -> None:
        self.inits: list[dict] = []
        self.options: list[dict] = []

    def init(self, **kwargs) -> None:  # noqa: ANN003
        self.inits.append(kwargs)

    def nodes(self) -> list[dict]:
        return [{"Alive": True, "Resources": {"CPU": 16.0, "memory": 2.0**40}}]

    def remote(self, *args, **kwargs):  # noqa: ANN002, ANN003, ANN201
        fake = self

        class Remote:
            def options(self, **options):  # noqa: ANN003, ANN202
                fake.options.append(options)
                return self

            def remote(self, *a, **k):  # noqa: ANN002, ANN003, ANN202
                return object()

        return Remote() if args and not kwargs else (lambda cls: Remote())


def test_a_local_ray_instance_is_sized_to_the_machine_and_ray_address_is_joined_when_set(monkeypatch) -> None:
    from discrl.common.threads import usable_cores
    from discrl.sweeps import cluster

    fake, checked = _FakeRay(), []
    monkeypatch.setitem(sys.modules, "ray", fake)
    monkeypatch.setattr(cluster, "check_reachable", lambda address: checked.append(address) or False)
    cluster.start_ray(None)
    assert fake.inits[-1]["num_cpus"] == usable_cores() and fake.inits[-1]["address"] == "local" and not checked
    cluster.start_ray("10.0.0.5:6379")
    assert fake.inits[-1]["address"] == "10.0.0.5:6379" and "num_cpus" not in fake.inits[-1]
    assert checked == ["10.0.0.5:6379"]  # something answers there, before Ray is asked to join


@pytest.mark.slow
def test_a_local_ray_instance_listens_on_the_loopback_only(tmp_path: Path) -> None:
    """A real local instance, as ``discrl sweep --backend ray`` without an address starts it: its node and its
    GCS are at 127.0.0.1, and nothing of it answers at this machine's outward address; a new one also where a
    cluster of another's already runs on the machine (another test's, when the suite runs in parallel)."""
    script = (
        "import json, socket\n"
        "from discrl.sweeps import cluster\n"
        "ray = cluster.start_ray(None)\n"
        "gcs = ray.get_runtime_context().gcs_address\n"
        "host, port = gcs.rsplit(':', 1)\n"
        "from discrl.sweeps import ray_address\n"
        "outward = ray_address._outward_ip()\n"
        "answers = outward is not None and ray_address._answers(outward, int(port), 5) is None\n"
        "print(json.dumps({'node': ray.util.get_node_ip_address(), 'gcs': host, 'outward': outward,\n"
        "                  'outward_answers': answers}))\n"
        "ray.shutdown()\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=240, env=env,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout.strip().splitlines()[-1])
    assert seen["node"] == "127.0.0.1" and seen["gcs"] == "127.0.0.1", seen
    assert not seen["outward_answers"], seen


@pytest.mark.parametrize(("given", "threads", "retries"), [([], 1, 3), (["--threads", "2", "--retries", "0"], 2, 0)])
def test_each_ray_task_asks_for_threads_cpus_and_is_retried_retries_times(
    given: list[str], threads: int, retries: int, tmp_path: Path, monkeypatch
) -> None:
    from discrl.sweeps import cluster

    fake = _FakeRay()
    started: list[str | None] = []
    monkeypatch.setattr(cluster, "start_ray", lambda address: started.append(address) or fake)
    fake.shutdown = lambda: None
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.7:6379")

    def drive(ray, todo, overrides, threads, token, retries, parallel, report, out, local):  # noqa: ANN001, ANN202
        driver = cluster._Driver(ray, overrides, threads, token, retries, report, out, local)
        for job in todo:
            driver.submit(job)

    monkeypatch.setattr(cluster, "_drive", drive)
    main(["sweep", "--backend", "ray", "--algo", "ppo", "--env", "Pendulum-v1", "--seeds", "0", "1",
          "--timesteps", "64", "--out", str(tmp_path / "sweep"), *given])
    assert started == ["10.0.0.7:6379"]  # RAY_ADDRESS, as no --address was given
    tasks = [o for o in fake.options if "max_retries" in o]
    assert [(o["name"], o["num_cpus"], o["max_retries"]) for o in tasks] == [
        (f"ppo_Pendulum-v1_s{seed}", threads, retries) for seed in (0, 1)]


def test_a_resumed_run_s_tensorboard_hides_the_events_logged_after_its_checkpoint(tiny, tmp_path: Path) -> None:
    import shutil

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    model = PPO("Pendulum-v1", seed=0, run_dir=run, **{**tiny, "checkpoint_interval": 2})

    def keep_iteration_2_s_checkpoint(m, row) -> None:  # noqa: ANN001
        if row["iteration"] == 3:  # latest.pt is iteration 2's until iteration 4 writes its own
            shutil.copy(run / "checkpoints" / "latest.pt", tmp_path / "at_2.pt")

    model.learn(64 * 4, callback=keep_iteration_2_s_checkpoint)
    model.close()  # then a "crash" that lost iteration 4's checkpoint: rows 3 and 4 come after the one left
    shutil.copy(tmp_path / "at_2.pt", run / "checkpoints" / "latest.pt")
    logged_before = [float(r["value_loss"]) for r in _rows(run / "metrics.csv")]
    assert len(logged_before) == 4
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0  # iterations 3 and 4 again
    rows = _rows(run / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    assert [float(r["value_loss"]) for r in rows][2:4] != logged_before[2:4]  # fresh episodes: other numbers
    events = EventAccumulator(str(run / "tb"))
    events.Reload()
    for tag in ("value_loss", "eval_return"):
        scalars = events.Scalars(f"discrl/{tag}")
        assert [s.step for s in scalars] == [int(r["global_step"]) for r in rows], tag  # each step once
        assert [s.value for s in scalars] == pytest.approx([float(r[tag]) for r in rows], rel=1e-6), tag


# ---------------------------------------------------------------- an older checkpoint format: --trust

OLD_RUN = ROOT / "tests" / "data" / "run_v3_586b735"  # DISC on Hopper-v5, seed 4, stopped at step 128 of 256, format 3
OLD_SETTINGS = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_episodes=1", "eval_max_steps=100",
                "checkpoint_interval=1", "eval_async=false"]


def test_eval_trust_opens_a_checkpoint_of_an_older_format_that_eval_refuses_without_it(tmp_path: Path,
                                                                                         capsys) -> None:
    capsys.readouterr()
    assert main(["eval", str(OLD_RUN), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "format 3" in err[0] and "--trust" in err[0], err
    assert main(["eval", str(OLD_RUN), "--episodes", "1", "--trust"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("disc Hopper-v5 step 128: mean return") and "over 1 episode (" in out, out


def test_sweep_trust_passes_the_trust_on_to_the_resume_of_a_run_of_an_older_format(tmp_path: Path, capsys) -> None:
    import shutil

    sweep_dir = tmp_path / "sweep"
    shutil.copytree(OLD_RUN, sweep_dir / "disc_Hopper-v5_s4")
    argv = ["sweep", "--algo", "disc", "--env", "Hopper-v5", "--seeds", "4", "--timesteps", "256", "--jobs", "1",
            *(x for s in OLD_SETTINGS for x in ("--set", s)), "--out", str(sweep_dir)]
    main(argv)
    assert "format 3" in capsys.readouterr().out  # refused: the run is said, not resumed
    assert [r["iteration"] for r in _rows(sweep_dir / "disc_Hopper-v5_s4" / "metrics.csv")] == ["1", "2"]
    assert main([*argv, "--trust"]) == 0
    assert [r["iteration"] for r in _rows(sweep_dir / "disc_Hopper-v5_s4" / "metrics.csv")] == ["1", "2", "3", "4"]
    latest = read_checkpoint(sweep_dir / "disc_Hopper-v5_s4" / "checkpoints" / "latest.pt", tensors=False)
    assert latest["format_version"] == 5  # the resumed run writes the current format


# ---------------------------------------------------------------- filming


@pytest.mark.parametrize(("display", "preset", "expected"), [
    ({}, None, "egl"),  # no X11, no Wayland: EGL
    ({}, "osmesa", "osmesa"),  # the user's choice stays
    ({"DISPLAY": ":0"}, None, None),  # a display: MuJoCo picks its own
    ({"WAYLAND_DISPLAY": "wayland-0"}, None, None),
], ids=["no display", "MUJOCO_GL set", "X11", "Wayland"])
def test_filming_without_a_display_renders_mujoco_with_egl_unless_mujoco_gl_says_otherwise(
    display: dict, preset: str | None, expected: str | None, tmp_path: Path, monkeypatch
) -> None:
    pytest.importorskip("moviepy")
    from discrl.training.evaluation import filming

    for name in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(name, raising=False)
    for name, value in display.items():
        monkeypatch.setenv(name, value)
    if preset is not None:
        monkeypatch.setenv("MUJOCO_GL", preset)
    monkeypatch.setattr(sys, "platform", "linux")
    filming("Hopper-v5", None, tmp_path / "videos", "disc_Hopper-v5_s0_step0")
    assert os.environ.get("MUJOCO_GL") == expected


# ---------------------------------------------------------------- experiments/: time to a return, the soak


def _experiment(name: str):  # noqa: ANN202
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"experiments_{name}", ROOT / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_time_to_return_tells_the_first_evaluation_at_the_return_and_the_arithmetic_floor_of_the_work_to_it(
    tiny, tmp_path: Path, monkeypatch, capsys
) -> None:
    from bench.sections.arithmetic import flops_per_sample

    run = tmp_path / "run"
    model = PPO("Hopper-v5", seed=0, run_dir=run, tensorboard=False, **{**tiny, "eval_max_steps": 100})
    model.learn(64 * 3)
    model.close()
    with (run / "eval.csv").open("w") as f:  # the returns this test needs: 700 first reached at iteration 2
        f.write("global_step,iteration,eval_return,episode_returns\n64,1,650,650\n128,2,701,701\n192,3,900,900\n")
    rows = _rows(run / "metrics.csv")
    bench = json.loads((ROOT / "docs" / "benchmarks.json").read_text())
    a = _experiment("time_to_return").analyse(run, 700.0, bench)
    assert a["reached"] and a["steps"] == 128
    assert a["wall_min"] == pytest.approx(float(rows[1]["wall_time"]) / 60)
    assert a["phases_min"]["time_update"] == pytest.approx(sum(float(r["time_update"]) for r in rows[:2]) / 60)
    flops = sum(16 * float(r["batches_used"]) * flops_per_sample(11, 3) * 2 * 4 for r in rows[:2])  # epochs, steps
    assert a["update_tflop"] == pytest.approx(flops / 1e12)
    assert a["update_floor_min"]["1"] == pytest.approx(flops / (bench["update"]["sgemm"]["1"]["gflops"] * 1e9) / 60)
    raw = bench["raw_env"]["Hopper-v5"]["median_steps_per_s"]
    assert a["sampling_floor_min"] == pytest.approx(128 / raw / 60)
    assert not _experiment("time_to_return").analyse(run, 1000.0, bench)["reached"]
    monkeypatch.setattr(sys, "argv", ["time_to_return.py", str(run), "--bench", str(ROOT / "docs" / "benchmarks.json")])
    _experiment("time_to_return").main()
    assert "| 128 steps |" in capsys.readouterr().out


def test_the_soak_s_comparison_finds_a_changed_value_a_missing_row_and_ignores_the_clock(tmp_path: Path) -> None:
    soak = _experiment("soak")

    def folder(name: str, rows: list[tuple[int, str, str]]) -> Path:
        run = tmp_path / name
        run.mkdir()
        (run / "metrics.csv").write_text("iteration,value_loss,wall_time\n" + "".join(f"{i},{v},{w}\n"
                                                                                      for i, v, w in rows))
        (run / "eval.csv").write_text("iteration,eval_return\n" + "".join(f"{i},1.0\n" for i, _, _ in rows))
        return run

    reference = folder("reference", [(1, "0.5", "3.0"), (2, "0.25", "6.0")])
    assert soak.compare(folder("clock", [(1, "0.5", "9.0"), (2, "0.25", "19.0")]), reference) == []
    assert soak.compare(folder("value", [(1, "0.5", "3.0"), (2, "0.26", "6.0")]), reference) == [
        "metrics.csv iteration 2: value_loss"]
    assert soak.compare(folder("short", [(1, "0.5", "3.0")]), reference)[0].startswith("metrics.csv: iterations 1")


def test_the_soak_resumes_a_run_with_a_checkpoint_and_starts_over_one_killed_before_it(tmp_path: Path) -> None:
    import argparse

    soak = _experiment("soak")
    args = argparse.Namespace(algo="disc", env="Hopper-v5", seed=0, timesteps=640, set=["checkpoint_interval=5"])
    run = tmp_path / "killed"
    run.mkdir()  # killed so early that not even config.json was written
    command = soak.next_command(args, run)
    assert command[3:5] == ["train", "--algo"] and "--resume" not in command and not run.exists()
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "latest.pt").write_bytes(b"")
    assert soak.next_command(args, run)[3:6] == ["train", "--resume", str(run)]


@pytest.mark.slow
def test_the_soak_kills_a_run_resumes_it_and_finds_it_bit_identical(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, str(ROOT / "experiments" / "soak.py"), "--env", "Hopper-v5", "--timesteps",
                           str(64 * 200), "--kills", "1", "--min-wait", "3", "--max-wait", "3", "--out",
                           str(tmp_path), *_sets("checkpoint_interval=3")],
                          capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert done.returncode == 0, done.stderr
    report = json.loads((tmp_path / "soak.json").read_text())
    assert report["bit_identical"] and report["differences"] == [], report
    assert report["kills"] == 1 and "bit-identical to the uninterrupted run" in done.stdout


# ---------------------------------------------------------------- docs/promises.md itself


def _promise_rows() -> list[list[str]]:
    import re

    rows = []
    for line in (ROOT / "docs" / "promises.md").read_text().splitlines():
        if line.startswith("| ") and not line.startswith("| promise |"):
            rows.append([cell.strip() for cell in re.split(r"(?<!\\)\|", line)[1:-1]])
    return rows


def test_every_test_that_the_promises_table_names_exists() -> None:
    import re

    missing = []
    for promise, tests, _ in _promise_rows():
        current = None
        for found in re.finditer(r"(tests/[\w/]+\.py)?::(test_\w+)", tests):
            current = found.group(1) or current
            source = (ROOT / current).read_text() if current else ""
            if not re.search(rf"^(async )?def {found.group(2)}\(", source, re.MULTILINE):
                missing.append(f"{current}::{found.group(2)} ({promise[:40]})")
    assert missing == []


def test_the_promises_table_grades_every_row_and_reliability_md_counts_them_alike() -> None:
    import re
    from collections import Counter

    rows = _promise_rows()
    assert all(len(row) == 3 for row in rows), [row[0][:40] for row in rows if len(row) != 3]
    grades = Counter(re.match(r"(asserts|weak|none|a measurement|measurements)\b", row[2]).group(1) for row in rows)
    said = re.search(r"of (\d+) promises, (\d+) have a test that fails when the promise breaks, (\d+) a weak one "
                     r"\(the change that survives is named\) and (\d+) none yet",
                     " ".join((ROOT / "docs" / "reliability.md").read_text().split()))
    assert said, "reliability.md's count of the promises"
    total, asserted, weak, none = map(int, said.groups())
    assert (asserted, weak, none) == (grades["asserts"], grades["weak"], grades["none"])
    assert total == asserted + weak + none == len(rows) - grades["a measurement"] - grades["measurements"]
