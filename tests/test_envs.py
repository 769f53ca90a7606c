"""Every task of the paper builds, steps and trains a few iterations (SPEC section 5)."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from discrl import DISC, PPO, PPOAMBER
from discrl.training.envs import PAPER_TASKS, EnvError, check_env_id

EXPECTED_DIMS = {
    "Hopper-v5": (11, 3),
    "Walker2d-v5": (17, 6),
    "HalfCheetah-v5": (17, 6),
    "Ant-v5": (105, 8),
    "Humanoid-v5": (348, 17),
    "HumanoidStandup-v5": (348, 17),
    "BipedalWalker-v3": (24, 4),
    "BipedalWalkerHardcore-v3": (24, 4),
}


@pytest.mark.filterwarnings("ignore:evaluation:UserWarning")  # a 100-step evaluation, for speed
@pytest.mark.parametrize("env_id", sorted(PAPER_TASKS))
def test_paper_task_trains(env_id: str, tiny) -> None:
    assert check_env_id(env_id) == EXPECTED_DIMS[env_id]
    model = DISC(env_id, seed=0, **{**tiny, "eval_episodes": 1, "eval_max_steps": 100})
    model.learn(64 * 2)
    row = model.last_metrics
    assert row["global_step"] == 128 and row["batches_used"] in (1, 2)
    assert np.isfinite(row["value_loss"]) and np.isfinite(row["eval_return"])
    assert model.store.current.actions.shape == (64, 1, EXPECTED_DIMS[env_id][1])
    model.close()


def test_amber_on_a_mujoco_task(tiny) -> None:
    model = PPOAMBER("Hopper-v5", seed=0, **{**tiny, "eval_interval": 0})
    model.learn(64 * 3)
    assert model.last_metrics["eval_return"] is None and len(model.store) == 3


def test_env_columns_match_gymnasium_same_step_autoreset() -> None:
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from discrl.training.samplers import EnvColumns

    ours = EnvColumns("InvertedPendulum-v5", 2)
    theirs = SyncVectorEnv([lambda: gym.make("InvertedPendulum-v5")] * 2, autoreset_mode=AutoresetMode.SAME_STEP)
    np.testing.assert_array_equal(ours.reset(seed=3), theirs.reset(seed=[3, 4])[0].astype(np.float32))
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(300):
        action = rng.uniform(-3, 3, size=(2, 1)).astype(np.float32)
        o1, r1, te1, tr1, final = ours.step(action)
        o2, r2, te2, tr2, info = theirs.step(action)
        np.testing.assert_array_equal(o1, o2.astype(np.float32))
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(te1, te2)
        np.testing.assert_array_equal(tr1, tr2)
        for i in np.flatnonzero(te2 | tr2):
            np.testing.assert_array_equal(final[int(i)], info["final_obs"][i].astype(np.float32))
            ends += 1
    assert ends > 5  # episodes ended and were reset on the way
    ours.close()
    theirs.close()


def test_unsupported_envs_are_refused() -> None:
    with pytest.raises(EnvError, match="unknown"):
        check_env_id("Hopper-v0-nope")
    with pytest.raises(EnvError, match="not continuous"):
        check_env_id("MountainCar-v0")
    gym.register("discrl-test/IntegerActions-v0", entry_point=_IntegerActions, max_episode_steps=10)
    with pytest.raises(EnvError, match="holds int64 numbers; the Gaussian policy's actions are real numbers"):
        check_env_id("discrl-test/IntegerActions-v0")


class _IntegerActions(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-5, 5, (2,), np.int64)


try:  # the optional sampler, installed by the dev extras on Linux; only its own tests need it
    import envpool
except ImportError:
    envpool = None
needs_envpool = pytest.mark.skipif(envpool is None, reason="envpool is not installed (Linux dev extra)")


@needs_envpool
def test_envpool_columns_reset_finished_episodes_in_the_same_step() -> None:
    from discrl.training.samplers import EnvPoolColumns

    env = EnvPoolColumns("Hopper-v5", 3)
    obs = env.reset(seed=1)
    assert obs.shape == (3, 11) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:, 0], 1.25, atol=0.01)  # torso height at reset
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(400):
        obs, rewards, terminated, truncated, final = env.step(rng.uniform(-1, 1, (3, 3)).astype(np.float32))
        assert rewards.shape == (3,) and set(final) == set(np.flatnonzero(terminated | truncated).tolist())
        for i, last in final.items():
            ends += 1
            assert not np.allclose(last, obs[i])
            # a fresh episode at once: the reset height, not the fallen one
            np.testing.assert_allclose(obs[i, 0], 1.25, atol=0.01)
    assert ends > 10
    env.close()


@needs_envpool
def test_envpool_columns_truncate_at_the_gymnasium_time_limit() -> None:
    from discrl.training.samplers import EnvPoolColumns

    env = EnvPoolColumns("HalfCheetah-v5", 2)  # never terminates
    env.reset(seed=0)
    zeros = np.zeros((2, 6), np.float32)
    for t in range(1, 1001):
        _, _, terminated, truncated, final = env.step(zeros)
        assert not terminated.any()
        assert truncated.all() == (t == 1000) and truncated.any() == (t == 1000)
    assert sorted(final) == [0, 1]
    env.close()


@needs_envpool
def test_trainer_with_the_envpool_sampler(tiny) -> None:
    settings = {**tiny, "sampler": "envpool", "num_envs": 2, "n_steps": 32, "eval_max_steps": 2000}
    model = DISC("Hopper-v5", seed=0, **settings)
    model.learn(64 * 4)
    row = model.last_metrics
    assert row["global_step"] == 256 and np.isfinite(row["value_loss"]) and np.isfinite(row["eval_return"])
    assert row["train_episodes"] > 0 and model.store.current.actions.shape == (32, 2, 3)
    model.close()


@needs_envpool
def test_envpool_sampler_refuses_a_task_it_lacks(monkeypatch, tiny) -> None:
    monkeypatch.setattr(envpool, "list_all_envs", lambda: ["Hopper-v5"])
    with pytest.raises(EnvError, match="envpool has no task"):
        DISC("Walker2d-v5", seed=0, **{**tiny, "sampler": "envpool"})


# -- env_kwargs: keyword arguments for gymnasium.make, everywhere an environment is built --------


class _Bounded(gym.Env):
    """Actions in [-bound, bound]^2: an option that changes the action space."""

    observation_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

    def __init__(self, bound: float = 1.0) -> None:
        self.action_space = spaces.Box(-bound, bound, (2,), np.float32)

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN201
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN201
        return np.zeros(3, np.float32), 0.0, False, False, {}


gym.register("discrl-test/Bounded-v0", entry_point=_Bounded, max_episode_steps=10)


def test_predict_clips_to_the_action_space_that_env_kwargs_give(tiny) -> None:
    model = DISC("discrl-test/Bounded-v0", seed=0, env_kwargs={"bound": 5.0}, **{**tiny, "eval_interval": 0})
    with torch.no_grad():
        model.policy.log_std.fill_(3.0)  # samples far outside [-1, 1]
    actions, _ = model.predict(np.zeros((500, 3), np.float32))
    assert actions.max() == pytest.approx(5.0) and actions.min() == pytest.approx(-5.0)


def test_env_kwargs_reach_the_training_environments_and_the_observation_size(tiny) -> None:
    plain = DISC("Hopper-v5", seed=0, **{**tiny, "eval_interval": 0})
    model = DISC("Hopper-v5", seed=0, env_kwargs={"exclude_current_positions_from_observation": False},
                 **{**tiny, "eval_interval": 0})
    assert plain.obs_dim == 11 and model.obs_dim == 12  # x position observed too
    model.learn(64)
    assert model.store.current.obs.shape == (64, 1, 12)
    action, _ = model.predict(np.zeros(12), deterministic=True)
    assert action.shape == (3,)
    limited = PPO("Pendulum-v1", seed=0, env_kwargs={"max_episode_steps": 20}, **{**tiny, "eval_interval": 0})
    limited.learn(64)
    truncated = limited.store.current.truncated[:, 0].numpy()
    assert np.flatnonzero(truncated).tolist() == [19, 39, 59]  # Pendulum's own limit is 200


def test_env_kwargs_reach_the_background_evaluator_s_child(tiny) -> None:
    import time

    from discrl.training.background import BackgroundEvaluator

    model = PPO("Pendulum-v1", seed=0, **{**tiny, "eval_interval": 0})
    bg = BackgroundEvaluator("Pendulum-v1", 2, 300, env_kwargs={"max_episode_steps": 50})
    bg.submit(1, model._frozen_policy(), 7)
    deadline, got = time.monotonic() + 300, []  # the child imports torch first: slow on a loaded machine
    while not got and time.monotonic() < deadline:  # without block: the child, not this process, runs them
        got = bg.collect(block=False)
        time.sleep(0.01)
    assert bg.episodes_here == 0 and got[0][1][2] == 2 * 50  # not 2 * 150
    bg.close()


@pytest.mark.parametrize("eval_async", [False, True])
def test_env_kwargs_reach_evaluation_in_both_processes_and_survive_save_and_load(eval_async, tiny, tmp_path) -> None:
    settings = {**tiny, "eval_async": eval_async, "eval_max_steps": 300}  # 150 steps per episode
    model = PPO("Pendulum-v1", seed=0, env_kwargs={"max_episode_steps": 50}, **settings)
    model.learn(128)
    assert model.last_metrics["eval_steps"] == 2 * 50  # not 2 * 150: the episodes end at 50
    model.save(tmp_path / "m.pt")
    model.close()
    loaded = PPO.load(tmp_path / "m.pt")
    assert loaded.settings.env_kwargs == {"max_episode_steps": 50}
    assert loaded.evaluate(4)[2] == 4 * 50
    loaded.close()


def test_the_time_limit_warning_reads_env_kwargs(tiny) -> None:
    import warnings

    settings = {**tiny, "eval_max_steps": 300}  # 150 steps per episode
    with pytest.warns(UserWarning, match="time limit of 200"):
        PPO("Pendulum-v1", seed=0, **settings)
    with pytest.warns(UserWarning, match="time limit of 400"):
        PPO("Pendulum-v1", seed=0, env_kwargs={"max_episode_steps": 400}, **settings)
    with pytest.warns(UserWarning, match="time limit of 200"):  # None: gymnasium.make keeps the spec's limit
        PPO("Pendulum-v1", seed=0, env_kwargs={"max_episode_steps": None}, **settings)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PPO("Pendulum-v1", seed=0, env_kwargs={"max_episode_steps": 150}, **settings)
    gym.register("discrl-test/Endless-v0", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv")
    with pytest.warns(UserWarning, match="150 steps per episode, and discrl-test/Endless-v0 has no time limit"):
        PPO("discrl-test/Endless-v0", seed=0, **settings)


def test_bad_env_kwargs_are_refused() -> None:
    from discrl import DISCSettings, SettingsError

    with pytest.raises(EnvError, match="cannot build 'Pendulum-v1' with env_kwargs"):
        check_env_id("Pendulum-v1", {"no_such_option": 1})
    for bad in ({"g": object()}, {"g": (1, 2)}, {"g": {1: 2}}, {"g": float("nan")}):  # JSON would change them
        with pytest.raises(SettingsError, match="env_kwargs: must read back from JSON unchanged"):
            DISCSettings(env_kwargs=bad)
    mine = {"max_episode_steps": 50}
    settings = DISCSettings(env_kwargs=mine)
    mine["max_episode_steps"] = 7  # the caller's dict changes later: the settings keep their own copy
    assert settings.env_kwargs == {"max_episode_steps": 50} == settings.replace(seed=1).env_kwargs
    with pytest.raises(SettingsError, match="env_kwargs: sampler 'envpool' takes none"):
        DISCSettings(env_kwargs={"max_episode_steps": 50}, sampler="envpool")


def test_runs_that_differ_in_env_kwargs_are_grouped_apart(tmp_path) -> None:
    import json

    from discrl.analysis.runs import group_runs

    runs = []
    for name, kwargs in (("a", {}), ("b", {}), ("c", {"max_episode_steps": 50})):
        run = tmp_path / name
        run.mkdir()
        config = {"algo": "disc", "env_id": "Pendulum-v1", "settings": {"env_kwargs": kwargs}}
        (run / "config.json").write_text(json.dumps(config))
        runs.append(run)
    old = tmp_path / "old"  # a run folder from before the setting
    old.mkdir()
    (old / "config.json").write_text(json.dumps({"algo": "disc", "env_id": "Pendulum-v1", "settings": {}}))
    groups = group_runs([*runs, old])
    assert groups == {
        ("Pendulum-v1", "DISC"): [runs[0], runs[1], old],
        ('Pendulum-v1 {"max_episode_steps": 50}', "DISC"): [runs[2]],
    }


class _ColumnObservation(gym.Env):
    """Says its observations are flat, (3,), and returns them as a column, (3, 1)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN202
        super().reset(seed=seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN202
        return np.zeros((3, 1), np.float32), 0.0, False, False, {}


gym.register("discrl-test/ColumnObservation-v0", entry_point=_ColumnObservation, max_episode_steps=10)


def test_an_observation_of_another_shape_than_its_space_is_blamed_on_what_the_environment_returned(tiny) -> None:
    from discrl import PPO
    from discrl.training.envs import EnvFailure

    model = PPO("discrl-test/ColumnObservation-v0", seed=0, **tiny)
    with pytest.raises(EnvFailure, match=r"^iteration 1: step 0 of the batch: environment 0 returned an observation "
                                         r"of shape \(3, 1\), where its observation_space has shape \(3,\)"):
        model.learn(64)
    model.close()


def test_a_registration_reads_alike_whatever_its_keyword_arguments_hold() -> None:
    from discrl.training.envs import registration

    gym.register("discrl-test/OddKwargs-v0", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv",
                 kwargs={"weights": {0: 1.0, "default": 0.5}, "f": len, "a": np.arange(3)})
    text = registration("discrl-test/OddKwargs-v0")
    assert "'weights': '<dict>'" in text and "'f': '\"builtin_function_or_method\"'" in text
    assert text == registration("discrl-test/OddKwargs-v0")


class _ResetFails(_ColumnObservation):
    """Flat observations; its second reset fails."""

    resets = 0

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN202
        type(self).resets += 1
        if type(self).resets > 1:
            raise ValueError("the level file is missing")
        return super().reset(seed=seed)

    def step(self, action):  # noqa: ANN001, ANN202
        return np.zeros(3, np.float32), 0.0, False, False, {}


gym.register("discrl-test/ResetFails-v0", entry_point=_ResetFails, max_episode_steps=2)


def test_a_reset_that_raises_is_the_environment_s_error(tiny) -> None:
    from discrl import PPO
    from discrl.training.envs import EnvFailure

    model = PPO("discrl-test/ResetFails-v0", seed=0, **{**tiny, "eval_interval": 0})
    _ResetFails.resets = 0  # the task's check built one
    with pytest.raises(EnvFailure, match=r"^iteration 1: step 1 of the batch: the environment raised ValueError: "
                                         r"the level file is missing$") as caught:
        model.learn(64)
    assert isinstance(caught.value.__cause__, ValueError)
    model.close()


def test_a_dict_observation_task_trains_flattened_and_predict_takes_its_dict_observations(
        tiny, tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """A Dict observation space is flattened for the normaliser and the networks (Gymnasium's FlattenObservation),
    in training, evaluation and checkpoints alike; ``predict`` takes the observation as the task gives it."""
    import os
    import sys

    from discrl.training.envs import check_task

    data = str(Path(__file__).parent / "data")
    monkeypatch.syspath_prepend(data)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([data, os.environ.get("PYTHONPATH", "")]))  # the evaluator
    import dict_env  # noqa: F401 - registers DictPendulum-v0

    model = DISC("dict_env:DictPendulum-v0", seed=0, run_dir=tmp_path / "run", **tiny)
    assert (model.obs_dim, model.act_dim) == (3, 1)
    model.learn(128)
    env = gym.make("DictPendulum-v0")
    obs, _ = env.reset(seed=1)
    assert isinstance(obs, dict)
    flat = np.concatenate([obs["angle"], obs["velocity"]])
    by_dict = model.predict(obs, deterministic=True)[0]
    assert by_dict.shape == (1,) and np.array_equal(by_dict, model.predict(flat, deterministic=True)[0])
    batch = {k: np.stack([v, v]) for k, v in obs.items()}  # as a vectorised environment gives it
    assert np.array_equal(model.predict(batch, deterministic=True)[0], np.stack([by_dict, by_dict]))
    assert np.isfinite(model.evaluate(1)[0])
    model.save(tmp_path / "dict.pt")
    model.close()
    loaded = DISC.load(tmp_path / "dict.pt")
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], by_dict)
    loaded.close()
    assert sys.modules["dict_env"].DictObservation  # the task's module, as the user's would be

    class ImageObservation(gym.ObservationWrapper):
        def __init__(self, env: gym.Env) -> None:
            super().__init__(env)
            self.observation_space = spaces.Box(0.0, 1.0, (4, 4), np.float32)

        def observation(self, observation):  # noqa: ANN001, ANN201
            return np.zeros((4, 4), np.float32)

    gym.register("ImagePendulum-v0", entry_point=lambda **kw: ImageObservation(gym.make("Pendulum-v1", **kw)))
    try:
        with pytest.raises(EnvError, match=r"is not a flat Box \(a Box of shape \(n,\), or a Dict or Tuple"):
            check_task("ImagePendulum-v0", model.settings)
    finally:
        del gym.registry["ImagePendulum-v0"]
