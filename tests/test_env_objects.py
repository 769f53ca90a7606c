"""An environment object, or a factory of one, where a Gymnasium id is expected: trained, evaluated in the
background process (the factory travels by cloudpickle), saved and loaded again with ``env=``."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from discrl import DISC, PPO
from discrl.training.envs import EnvError


class ShortPendulum(gym.Wrapper):
    """A class of the user's own, defined here and not registered: Pendulum with 100-step episodes."""

    def __init__(self) -> None:
        super().__init__(gym.wrappers.TimeLimit(gym.make("Pendulum-v1").unwrapped, max_episode_steps=100))


def _no_foreground_warning() -> warnings.catch_warnings:
    caught = warnings.catch_warnings()
    caught.__enter__()
    warnings.filterwarnings("error", message=".*evaluating in the foreground.*")
    return caught


def test_a_factory_of_a_class_of_the_script_trains_and_is_evaluated_in_the_background(tiny) -> None:
    caught = _no_foreground_warning()
    try:
        model = PPO(lambda: ShortPendulum(), seed=0, **{**tiny, "eval_async": True})
        assert model.env_id.startswith("discrl/") and (model.obs_dim, model.act_dim) == (3, 1)
        model.learn(128)
        assert model.evaluations.background is not None  # the child built the task from the factory
        rows = model.evaluate(2)
        assert len(rows[1]) == 2 and rows[2] == 200  # two episodes of the factory's 100 steps
        model.close()
    finally:
        caught.__exit__(None, None, None)


def test_a_factory_gives_every_training_environment(tiny) -> None:
    built: list[int] = []

    def make() -> gym.Env:
        built.append(1)
        return gym.make("Pendulum-v1")

    model = DISC(make, seed=0, **{**tiny, "num_envs": 2, "eval_async": False})
    before = len(built)
    model.learn(256)
    assert len(built) >= before + 2  # num_envs = 2 from the factory
    model.close()


def test_an_environment_object_trains_on_copies_and_is_loaded_again_with_env(tiny, tmp_path: Path) -> None:
    env = gym.make("Pendulum-v1")
    model = DISC(env, seed=0, **{**tiny, "eval_async": False})
    model.learn(128)
    assert env.unwrapped._np_random is None  # the object itself was never reset nor stepped: copies trained
    model.save(tmp_path / "object.pt", include_replay=True)
    obs = np.zeros(3, np.float32)
    acted = model.predict(obs, deterministic=True)[0]
    model.close()
    from discrl.training.checkpoint import read_checkpoint

    state = read_checkpoint(tmp_path / "object.pt")  # as a new process reads it, without the object
    with pytest.raises(EnvError, match=r"environment object or factory .*give it again, load\(\.\.\., env=\.\.\.\)"):
        DISC.from_state_dict({**state, "env_id": "discrl/Gone-v99"})
    loaded = DISC.load(tmp_path / "object.pt", env=gym.make("Pendulum-v1"))
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], acted)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "resuming at step .* with fresh episodes")
        loaded.learn(64, reset_num_timesteps=False)
    assert loaded.num_timesteps == 192
    loaded.close()


@pytest.mark.parametrize(("env", "says"), [
    (lambda: 1 / 0, "ZeroDivisionError"),
    (lambda: "not an env", "gave a str, not a gymnasium.Env"),
    (42, "not a int"),
])
def test_a_factory_that_fails_or_gives_no_env_is_refused_in_one_line(env, says: str, tiny) -> None:  # noqa: ANN001
    with pytest.raises((EnvError, TypeError), match=says) as refused:
        DISC(env, seed=0, **tiny)
    assert "\n" not in str(refused.value)


MODULE = '''
import gymnasium as gym

BUILT = []


def short_pendulum(**kwargs):
    BUILT.append(1)
    return gym.wrappers.TimeLimit(gym.make("Pendulum-v1", **kwargs).unwrapped, max_episode_steps=100)


class Robot(gym.Wrapper):
    def __init__(self):
        super().__init__(gym.make("Pendulum-v1"))


def broken():
    raise RuntimeError("no such robot")


def not_an_env():
    return 3
'''
CLI_TINY = ["--set", "n_steps=64", "--set", "epochs=1", "--set", "grad_steps=2", "--set", "minibatch_size=16",
            "--set", "eval_episodes=2", "--set", "eval_max_steps=400", "--set", "checkpoint_interval=1",
            "--no-progress"]


def _train(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "discrl.cli", "train", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_env_module_callable_names_a_factory_trained_evaluated_in_the_background_and_resumed(tmp_path: Path) -> None:
    (tmp_path / "user_tasks.py").write_text(MODULE)
    done = _train(tmp_path, "--algo", "ppo", "--env", "user_tasks:short_pendulum", "--timesteps", "256",
                  "--stop-after", "128", "--out", "run", *CLI_TINY, "--set", "eval_async=true")
    assert done.returncode == 0, done.stderr
    assert "time limit" not in done.stderr  # the factory's own TimeLimit of 100 steps is read from what it builds
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["env_id"] == "user_tasks:short_pendulum"
    with (tmp_path / "run" / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["global_step"] for r in rows] == ["64", "128"]
    assert all(len(r["episode_returns"].split()) == 2 for r in rows)
    resumed = _train(tmp_path, "--resume", "run", "--stop-after", "256")
    assert resumed.returncode == 0, resumed.stderr
    with (tmp_path / "run" / "metrics.csv").open() as f:
        assert [r["global_step"] for r in csv.DictReader(f)] == ["64", "128", "192", "256"]
    klass = _train(tmp_path, "--algo", "disc", "--env", "user_tasks:Robot", "--timesteps", "64", "--out", "robot",
                   *CLI_TINY)
    assert klass.returncode == 0, klass.stderr


@pytest.mark.parametrize(("name", "says"), [
    ("broken", "cannot build 'user_tasks:broken': RuntimeError: no such robot"),
    ("not_an_env", "the factory user_tasks.not_an_env gave a int, not a gymnasium.Env"),
    ("missing", "'user_tasks' neither registers an environment id 'missing' nor defines a function or class"),
])
def test_env_module_callable_that_fails_is_one_line_and_leaves_no_folder(tmp_path: Path, name: str,
                                                                         says: str) -> None:
    (tmp_path / "user_tasks.py").write_text(MODULE)
    done = _train(tmp_path, "--algo", "ppo", "--env", f"user_tasks:{name}", "--out", "run", *CLI_TINY)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("discrl: error: ") and says in lines[0]
    assert not (tmp_path / "run").exists()
