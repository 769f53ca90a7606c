"""An environment object, or a factory of one, where a Gymnasium id is expected: trained, evaluated in the
background process (the factory travels by cloudpickle), saved and loaded again with ``env=``."""

from __future__ import annotations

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
