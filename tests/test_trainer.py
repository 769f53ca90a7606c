"""The trainer: settings, normalisation, determinism, persistence and the SB3-style API."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from discrl import DISC, PPO, PPOAMBER, DISCSettings, PPOAMBERSettings, PPOSettings, SettingsError
from discrl.common.config import parse_overrides
from discrl.math.normalization import ObservationNormalizer, RewardScaler
from discrl.training.run_folder import METRIC_COLUMNS, TIMING_COLUMNS
from discrl.training.update import minibatch_indices

ALGOS = [DISC, PPO, PPOAMBER]


# ---------------------------------------------------------------- settings
def test_defaults_follow_spec_table() -> None:
    d, p, a = DISCSettings(), PPOSettings(), PPOAMBERSettings()
    assert (p.replay_batches, a.replay_batches, d.replay_batches) == (1, 64, 64)
    assert (p.objective, a.objective, d.objective) == ("joint_clip", "joint_clip", "dim_clip")
    assert (p.clip_eps, a.clip_eps, d.clip_eps) == (0.2, 0.2, 0.4)
    assert (p.estimator, a.estimator, d.estimator) == ("gae", "gae", "gae_v")
    assert (a.inclusion, d.inclusion) == ("joint", "dim")
    assert (p.penalty, a.penalty, d.penalty) == ("none", "none", "is")
    assert d.j_targ == 0.001 and d.batch_eps == 0.1 and d.self_normalize
    for s in (d, p, a):
        assert (s.n_steps, s.epochs, s.grad_steps, s.minibatch_size) == (2048, 10, 32, 64)
        assert (s.gamma, s.lam, s.lr, s.lr_min, s.adam_eps, s.max_grad_norm) == (0.99, 0.95, 3e-4, 1e-4, 1e-5, 0.0)
        assert (s.alpha_is_init, s.alpha_is_min, s.alpha_is_max) == (1.0, 2.0**-10, 64.0)


@pytest.mark.parametrize(
    "field,value",
    [("clip_eps", 0.0), ("clip_eps", 1.5), ("n_steps", 0), ("gamma", 1.2), ("estimator", "td"),
     ("objective", "x"), ("penalty", "l2"), ("j_targ", -1.0), ("eval_interval", -1), ("lr", 0.0),
     ("device", "tpu"), ("self_normalize", "yes"), ("n_steps", 1.5), ("sampler", "ray"), ("seed", -1),
     ("n_steps", 1), ("eval_max_steps", 5), ("n_steps", np.float64(64.0))],
)
def test_bad_setting_names_field(field: str, value: object) -> None:
    with pytest.raises(SettingsError, match=f"^{field}:"):
        DISCSettings(**{field: value})


@pytest.mark.parametrize(
    "values,field",
    [({"lr": 1e-4, "lr_min": 2e-4}, "lr_min"), ({"alpha_is_init": 100.0}, "alpha_is_init"),
     ({"minibatch_sampling": "shuffle"}, "minibatch_sampling")],  # DISC stores 64 batches
)
def test_settings_that_contradict_each_other_are_refused(values: dict, field: str) -> None:
    with pytest.raises(SettingsError, match=f"^{field}:"):
        DISCSettings(**values)
    with pytest.raises(SettingsError, match="^wat: unknown setting for disc"):
        DISCSettings().replace(wat=1)
    with pytest.raises(SettingsError, match="^wat: unknown setting for ppo"):
        PPOSettings.from_dict({**PPOSettings().to_dict(), "wat": 1})


def test_parse_overrides_types() -> None:
    got = parse_overrides(["clip_eps=0.3", "n_steps=128", "self_normalize=false", "estimator=gae"], DISCSettings)
    assert got == {"clip_eps": 0.3, "n_steps": 128, "self_normalize": False, "estimator": "gae"}
    assert DISCSettings(**got).clip_eps == 0.3
    with pytest.raises(SettingsError, match="^nope:"):
        parse_overrides(["nope=1"], DISCSettings)
    with pytest.raises(SettingsError):
        parse_overrides(["clip_eps"], DISCSettings)
    switches = parse_overrides(["clip_actions=0", "eval_async=1", "normalize_obs=off"], DISCSettings)
    assert switches == {"clip_actions": False, "eval_async": True, "normalize_obs": False}  # a switch as 0 or 1
    with pytest.raises(SettingsError, match="clip_actions"):
        DISCSettings(**parse_overrides(["clip_actions=2"], DISCSettings))
    assert parse_overrides(["lr=1e-3", "lr=2e-4"], DISCSettings) == {"lr": 2e-4}  # the later one, as for a base list


# ---------------------------------------------------------------- normalisation
def test_observation_normalizer_matches_numpy() -> None:
    rng = np.random.default_rng(0)
    data = rng.normal(3.0, 2.0, size=(500, 4))
    norm = ObservationNormalizer((4,), clip=10.0)
    for row in data:
        norm.update(row[None])
    np.testing.assert_allclose(norm.rms.mean, data.mean(0), rtol=1e-4)
    np.testing.assert_allclose(norm.rms.var, data.var(0), rtol=1e-3)
    x = data[:5].astype(np.float32)
    expected = np.clip((x - data.mean(0)) / np.sqrt(data.var(0) + 1e-8), -10, 10)
    np.testing.assert_allclose(norm.normalize_np(x), expected, rtol=1e-3, atol=1e-4)
    torch.testing.assert_close(norm.normalize_torch(torch.from_numpy(x)), torch.from_numpy(norm.normalize_np(x)))
    table = torch.full((5, 7), -1.0)
    column = norm.normalize_into(torch.from_numpy(x), table[:, 1:5])  # a strided view, as in the replay table
    torch.testing.assert_close(column, norm.normalize_torch(torch.from_numpy(x)), rtol=0, atol=0)
    assert torch.equal(table[:, 1:5], column) and bool((table[:, [0, 5, 6]] == -1).all())


def test_reward_scaler_tracks_discounted_return_variance() -> None:
    rng = np.random.default_rng(1)
    rewards = rng.normal(1.0, 1.0, size=(300, 2))
    ends = rng.random((300, 2)) < 0.05
    scaler = RewardScaler(num_envs=2, gamma=0.9, clip=10.0)
    returns, seen = np.zeros(2), []
    for r, e in zip(rewards, ends):
        scaler.update(r, e)
        returns = returns * 0.9 + r
        seen.extend(returns)
        returns[e] = 0.0
    np.testing.assert_allclose(scaler.rms.var, np.var(seen), rtol=1e-3)
    scaled = scaler.scale_torch(torch.tensor([1.0, -1e6]))
    assert scaled[0] == pytest.approx(1.0 / np.sqrt(np.var(seen) + 1e-8), rel=1e-3)
    assert scaled[1] == -10.0  # clipped, and no mean is subtracted


# ---------------------------------------------------------------- training runs
def _metrics(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("cls", ALGOS)
def test_every_algorithm_trains_and_logs_spec_columns(cls, tiny, tmp_path: Path) -> None:
    model = cls("Pendulum-v1", seed=0, run_dir=tmp_path / "run", tensorboard=False, **tiny)
    model.learn(64 * 5)
    model.close()
    rows = _metrics(tmp_path / "run")
    assert len(rows) == 5 and list(rows[0]) == list(METRIC_COLUMNS)
    assert [int(r["global_step"]) for r in rows] == [64 * k for k in range(1, 6)]
    last = rows[-1]
    for col in ("rho_dev", "rho_dev_dim", "vanish_frac", "clip_dim_frac", "j_is", "kl", "entropy",
                "value_loss", "explained_variance", "lr", "eval_return", "alpha_is"):
        assert last[col] != "", col
    assert float(last["rho_dev"]) >= 1.0 and float(last["rho_dev_dim"]) >= 1.0
    assert 0.0 <= float(last["vanish_frac"]) <= 1.0
    used = [int(r["batches_used"]) for r in rows]
    assert used[0] == 1 and max(used) <= (1 if cls is PPO else 5)
    assert (tmp_path / "run" / "checkpoints" / "final.pt").is_file()
    assert (tmp_path / "run" / "checkpoints" / "latest.pt").is_file()
    assert (tmp_path / "run" / "config.json").is_file()
    evals = (tmp_path / "run" / "eval.csv").read_text().splitlines()
    assert len(evals) == 6


def test_disc_reuses_batches_and_adapts_alpha(tiny) -> None:
    model = DISC("Pendulum-v1", seed=0, batch_eps=10.0, **tiny)  # every stored batch passes
    seen = []
    model.learn(64 * 6, callback=lambda m, row: seen.append((row["batches_used"], row["alpha_is"])))
    assert [b for b, _ in seen] == [1, 2, 3, 4, 5, 6]
    assert all(a in [2.0**k for k in range(-10, 7)] for _, a in seen)
    assert len({a for _, a in seen}) > 1  # alpha moved


@pytest.mark.parametrize("cls,penalty", [(DISC, "is"), (DISC, "kl"), (PPO, "none")])
def test_only_the_penalty_term_is_computed_in_every_step(cls, penalty, tiny, monkeypatch) -> None:
    """J_IS and J_KL: the penalty in all steps (its mean is what alpha adapts to), the other only in the last epoch."""
    import discrl.math.objectives as objectives  # algorithms.penalties imports them from here at each call

    calls = {"is": 0, "kl": 0}

    def counted(name, fn):
        def wrapper(*args):
            calls[name] += 1
            return fn(*args)

        return wrapper

    monkeypatch.setattr(objectives, "is_loss", counted("is", objectives.is_loss))
    monkeypatch.setattr(objectives, "kl_loss", counted("kl", objectives.kl_loss))
    model = cls("Pendulum-v1", seed=0, **{**tiny, "epochs": 3, "grad_steps": 4, "penalty": penalty})
    model._start_envs()
    model.store.append(model._collect()[0])
    stats = model._update(model._prepare())
    model.close()
    every, last_epoch = 3 * 4, 4
    assert calls == {k: every if k == penalty else last_epoch for k in calls}
    if penalty != "none":
        assert stats[f"j_{penalty}"] == stats["j_penalty"]  # the logged J is eq. (3)'s J-bar
    assert stats["j_is"] > 0 and stats["j_kl"] > 0


def test_batch_eps_zero_means_current_batch_only(tiny) -> None:
    model = DISC("Pendulum-v1", seed=0, batch_eps=0.0, **tiny)
    seen = []
    model.learn(64 * 4, callback=lambda m, row: seen.append(row["batches_used"]))
    assert seen == [1, 1, 1, 1]


def test_learning_rate_schedule_reaches_floor(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, **tiny)
    lrs = []
    model.learn(64 * 8, callback=lambda m, row: lrs.append(row["lr"]))
    expected = [max(1e-4, 3e-4 * (1 - k / 8)) for k in range(8)]
    np.testing.assert_allclose(lrs, expected)
    assert lrs[-1] == 1e-4


def test_numpy_numbers_are_taken_as_settings() -> None:
    s = DISCSettings(n_steps=np.int64(256), lr=np.float32(0.25), normalize_obs=np.bool_(False), seed=np.uint8(3))
    assert (s.n_steps, s.lr, s.normalize_obs, s.seed) == (256, 0.25, False, 3)
    assert all(type(v) in (int, float, bool) for v in (s.n_steps, s.lr, s.normalize_obs, s.seed))
    assert json.loads(json.dumps(s.to_dict()))["n_steps"] == 256  # config.json and checkpoints take them


def test_what_the_constructor_cannot_use_is_said_in_one_clear_error(tiny) -> None:
    from discrl import Trainer

    with pytest.raises(SettingsError, match="^wat: unknown setting for ppo"):
        PPO("Pendulum-v1", wat=1)
    with pytest.raises(SettingsError, match="PPOSettings are ppo's, not disc's"):
        DISC("Pendulum-v1", settings=PPOSettings())
    with pytest.raises(TypeError, match="a Gymnasium id such as 'Hopper-v5', a gymnasium.Env, or a callable that "
                                        "returns one; not a dict"):
        PPO({"id": "Pendulum-v1"}, **tiny)
    with pytest.raises(TypeError, match="use DISC, PPO or PPOAMBER, or give settings="):
        Trainer("Pendulum-v1")
    model = PPO("Pendulum-v1", seed=0, **tiny)
    for bad in (np.zeros((2, 6)), np.zeros(5), np.zeros((1, 1, 3))):
        with pytest.raises(ValueError, match=r"expected shape \(3,\) or \(N, 3\)"):
            model.predict(bad)


def test_a_second_learn_that_counts_from_zero_again_is_refused_in_a_run_folder_with_rows(tiny, tmp_path) -> None:
    model = PPO("Pendulum-v1", seed=0, run_dir=tmp_path / "run", **tiny)
    model.learn(128)
    with pytest.raises(SettingsError, match="rows up to step 128: learn.*reset_num_timesteps=False"):
        model.learn(128)
    model.learn(64, reset_num_timesteps=False)
    with (tmp_path / "run" / "metrics.csv").open() as f:
        assert [r["global_step"] for r in csv.DictReader(f)] == ["64", "128", "192"]  # each step once
    model.run_dir = None
    model.learn(64)  # outside a run folder, SB3's way: counting starts over
    assert model.num_timesteps == 64
    model.close()


def test_callback_false_stops_training(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.learn(64 * 10, callback=lambda m, row: row["iteration"] < 3)
    assert model.iteration == 3 and model.num_timesteps == 192


def test_a_callback_that_said_stop_sees_no_later_row(tiny) -> None:
    seen: list[int] = []
    model = PPO("Pendulum-v1", seed=0, **{**tiny, "eval_async": True})
    model.learn(64 * 10, callback=lambda m, row: seen.append(row["iteration"]) or False)
    assert seen == [1] and model.iteration >= 1  # the rows in flight when it said so reach the CSVs only
    model.close()


@pytest.mark.parametrize("eval_async", [False, True])
def test_request_stop_ends_learn_after_that_iteration_with_its_rows_and_checkpoint(eval_async, tiny, tmp_path) -> None:
    model = PPO("Pendulum-v1", seed=0, run_dir=tmp_path / "run", tensorboard=False,
                **{**tiny, "eval_async": eval_async, "checkpoint_interval": 100})
    collect = model._collect

    def collect_and_ask_to_stop():  # e.g. a signal handler, during iteration 2's sampling
        if model.iteration == 1:
            model.request_stop()
        return collect()

    model._collect = collect_and_ask_to_stop
    model.learn(64 * 10)  # background rows finish up to two iterations late: the stop must not wait for them
    assert model.iteration == 2 and [int(row["iteration"]) for row in _metrics(tmp_path / "run")] == [1, 2]
    assert model.last_metrics["eval_return"] is not None
    assert torch.load(tmp_path / "run" / "checkpoints" / "latest.pt", weights_only=False)["iteration"] == 2
    model.learn(64 * 2, reset_num_timesteps=False)  # a later learn is not stopped by the old request
    assert model.iteration == 4
    model.close()


def test_config_json_records_the_schedule_and_its_stretching(tiny, tmp_path: Path) -> None:
    import json

    model = PPO("Pendulum-v1", seed=0, run_dir=tmp_path / "run", tensorboard=False, **{**tiny, "eval_interval": 0})
    model.learn(64, schedule_timesteps=640)  # the first tenth of a schedule
    assert json.loads((tmp_path / "run" / "config.json").read_text())["schedule_timesteps"] == 640
    model.learn(640, reset_num_timesteps=False)  # past it: the schedule stretches
    assert json.loads((tmp_path / "run" / "config.json").read_text())["schedule_timesteps"] == 704
    model.close()


def test_two_runs_with_one_seed_give_identical_metrics(tiny, tmp_path: Path) -> None:
    for name in ("a", "b"):
        DISC("Pendulum-v1", seed=3, run_dir=tmp_path / name, tensorboard=False, **tiny).learn(64 * 4)
    a, b = _metrics(tmp_path / "a"), _metrics(tmp_path / "b")
    strip = [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in a]
    assert strip == [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in b]
    assert (tmp_path / "a" / "eval.csv").read_text() == (tmp_path / "b" / "eval.csv").read_text()
    c = DISC("Pendulum-v1", seed=4, tensorboard=False, **tiny)
    c.learn(64 * 4)
    assert c.last_metrics["value_loss"] != float(a[-1]["value_loss"])


def test_background_evaluation_gives_the_same_rows(tiny, tmp_path: Path) -> None:
    for name, background in (("sync", False), ("async", True)):
        model = DISC("Pendulum-v1", seed=5, run_dir=tmp_path / name, tensorboard=False,
                     **{**tiny, "eval_async": background})
        seen: list[int] = []
        model.learn(64 * 5, callback=lambda m, row, seen=seen: seen.append(row["iteration"]))
        model.close()
        assert seen == [1, 2, 3, 4, 5]  # every row reaches the callback, in order, with its evaluation
    a, b = _metrics(tmp_path / "sync"), _metrics(tmp_path / "async")
    assert all(r["eval_return"] != "" for r in b)
    strip = [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in a]
    assert strip == [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in b]
    assert (tmp_path / "sync" / "eval.csv").read_text() == (tmp_path / "async" / "eval.csv").read_text()


def test_the_wait_for_background_evaluations_is_logged_on_the_row_it_follows(tiny, tmp_path: Path) -> None:
    for name, background in (("sync", False), ("async", True)):  # a checkpoint every 2 iterations waits for all
        model = DISC("Pendulum-v1", seed=5, run_dir=tmp_path / name, tensorboard=False,
                     **{**tiny, "eval_async": background})
        model.learn(64 * 4)
        model.close()
    waits = {name: [float(r["time_eval_wait"]) for r in _metrics(tmp_path / name)] for name in ("sync", "async")}
    assert waits["sync"] == [0.0] * 4  # evaluated in the foreground: in time_eval
    assert waits["async"][0] == waits["async"][2] == 0.0 and waits["async"][1] > 0 and waits["async"][3] > 0


def test_several_envs_per_iteration(tiny) -> None:
    model = DISC("Pendulum-v1", seed=0, num_envs=3, **tiny)
    model.learn(64 * 3 * 3)
    assert model.num_timesteps == 576 and model.store.current.obs.shape == (64, 3, 3)
    assert model.last_metrics["batches_used"] >= 1


gym.register("HopperShort-v5", entry_point="gymnasium.envs.mujoco.hopper_v5:HopperEnv", max_episode_steps=20)


@pytest.mark.parametrize("cls,num_envs", [(DISC, 1), (DISC, 3), (PPOAMBER, 3)])
def test_prepare_equals_the_spec_formulas_per_environment_column(cls, num_envs, tiny) -> None:
    """SPEC section 3, step 3, written out per environment: column e of the store is rows e, e + E, ...

    A Hopper with a 20-step limit puts terminations and truncations in every 64-step batch.
    """
    from discrl.math.estimators import gae, gae_v
    from discrl.math.objectives import gaussian_log_prob_per_dim

    model = cls("HopperShort-v5", seed=0, num_envs=num_envs, batch_eps=0.5, **tiny)
    model.learn(64 * num_envs * 3)  # three stored batches, each from a different policy
    p = model._prepare()
    store, pol, e = model.store, model.policy, num_envs
    assert int(store.cat("terminated").sum()) > 0 and int(store.cat("truncated").sum()) > 0
    flat = {k: store.cat(k).flatten(0, 1) for k in ("obs", "actions", "mu_mean", "mu_log_std", "rewards")}
    with torch.no_grad():
        obs = model.obs_norm.normalize_torch(flat["obs"])
        behaviour = gaussian_log_prob_per_dim(flat["actions"], flat["mu_mean"], flat["mu_log_std"])
        log_rho = gaussian_log_prob_per_dim(flat["actions"], pol.mean(obs), pol.log_std) - behaviour
        rho = torch.exp(log_rho.sum(-1))
        values = pol.value(obs)
        last = pol.value(model.obs_norm.normalize_torch(store.current.last_next_obs))
    terminated, truncated = store.cat("terminated").flatten(), store.cat("truncated").flatten()
    index, final_obs = store.truncations()
    final = dict(zip(index.tolist(), final_obs))
    rewards = model.reward_scaler.scale_torch(flat["rewards"])
    adv, targets = torch.empty_like(values), torch.empty_like(values)
    for env in range(e):
        rows = torch.arange(env, len(values), e)  # one environment's steps in time order
        with torch.no_grad():
            next_v = torch.cat([values[rows[1:]], last[env : env + 1]])
            for k, row in enumerate(rows.tolist()):
                if terminated[row]:
                    next_v[k] = 0.0
                elif truncated[row]:
                    next_v[k] = pol.value(model.obs_norm.normalize_torch(final[row][None]))[0]
        args = (rewards[rows], values[rows], next_v, terminated[rows] | truncated[rows])
        if cls is DISC:
            a, t = gae_v(*args, rho[rows], 0.99, 0.95)
        else:
            a, t = gae(*args, 0.99, 0.95)
        adv[rows], targets[rows] = a, t
    col = p.samples.column
    expected = {"obs": obs, "behaviour_logp": behaviour, "values": values, "trace_c": rho.clamp(max=1.0),
                "advantages": adv, "targets": targets}
    for name, value in expected.items():
        torch.testing.assert_close(col(name), value, msg=name)
    torch.testing.assert_close(col("actions"), flat["actions"], rtol=0, atol=0)
    # inclusion: eq. (5) on rho_{t,d} for DISC, eq. (4) on rho_t for PPO-AMBER, batch by batch
    n = 64 * e
    stats = [
        float((torch.exp(log_rho[i * n : (i + 1) * n]) - 1).abs().mean()) if cls is DISC
        else float((rho[i * n : (i + 1) * n] - 1).abs().mean())
        for i in range(3)
    ]
    assert p.batches_used == 1 + sum(x <= 0.5 for x in stats[:2])


def test_per_age_deviation_in_the_update_is_over_each_batch_s_samples(tiny, monkeypatch) -> None:
    """rho_dev_dim_age{k}_update (SPEC section 6, last epoch): with a policy that does not move and
    minibatches of the whole store, it equals the recomputation's per-age statistic (eq. (5) + 1)."""
    model = DISC("Pendulum-v1", seed=0, batch_eps=10.0, **tiny)
    model.learn(64 * 3)
    for group in model.optimizer.param_groups:
        group["lr"] = 1e-30  # Adam's steps round to nothing
    p = model._prepare()
    rows = len(model.store) * 64
    monkeypatch.setattr("discrl.training.update.minibatch_indices",
                        lambda s, p, device: [torch.arange(rows)] * s.grad_steps)
    before = [x.detach().clone() for x in model.policy.parameters()]
    out = model._update(p)
    assert all(torch.equal(a, b) for a, b in zip(before, model.policy.parameters()))
    assert [out[f"rho_dev_dim_age{k}_update"] for k in range(3)] == pytest.approx(p.rho_dev_dim_by_age[:3], abs=1e-6)
    assert np.isnan(out["rho_dev_dim_age3_update"]) and np.isnan(p.rho_dev_dim_by_age[3])  # three stored batches
    assert p.rho_dev_dim_by_age[2] > p.rho_dev_dim_by_age[0] + 1e-4  # the ages differ: the test can tell them apart


def test_shuffled_minibatches_split_each_epoch_into_a_permutation_of_the_batch(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, minibatch_sampling="shuffle", **tiny)
    model.learn(64)
    p = model._prepare()
    mbs = minibatch_indices(model.settings, p, model.device)
    assert len(mbs) == 4 and all(len(mb) == 16 for mb in mbs)
    assert torch.equal(torch.sort(torch.cat(mbs)).values, torch.arange(*p.current))


def test_max_grad_norm_clips_every_step_and_zero_means_off(tiny, monkeypatch) -> None:
    calls: list[float] = []
    real = torch.nn.utils.clip_grad_norm_
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", lambda params, max_norm: calls.append(max_norm) or
                        real(params, max_norm))
    for norm in (0.0, 0.5):
        model = PPO("Pendulum-v1", seed=0, max_grad_norm=norm, **{**tiny, "eval_interval": 0})
        model.learn(64)
    assert calls == [0.5] * (2 * 4)  # epochs x grad_steps, only when on


def test_without_normalisation_the_store_is_used_raw(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, normalize_obs=False, normalize_reward=False, **{**tiny, "eval_interval": 0})
    model.learn(64)
    p = model._prepare()
    torch.testing.assert_close(p.samples.column("obs"), model.store.current.obs.flatten(0, 1), rtol=0, atol=0)
    rewards = model.store.current.rewards.flatten()
    assert torch.equal(model.reward_scaler.scale_torch(rewards), rewards)
    assert model.obs_norm.rms.count < 1  # statistics never updated (gymnasium's RunningMeanStd starts at 1e-4)


def test_ppo_amber_includes_batches_by_the_joint_ratio_and_disc_by_the_per_dimension_one(tiny) -> None:
    """With 17 action dimensions, eq. (5)'s mean |rho_d - 1| stays small where eq. (4)'s |rho - 1| does not.

    Here the two old batches have mean |rho_d - 1| of 0.007 and 0.019, mean |rho - 1| of 0.046 and 0.15.
    """
    stats = {}
    for cls in (DISC, PPOAMBER):
        model = cls("Humanoid-v5", seed=0, batch_eps=0.03, **{**tiny, "eval_interval": 0})
        model.learn(64 * 3)
        stats[cls] = model._prepare().batches_used
    assert stats[DISC] == 3 and stats[PPOAMBER] == 1


def test_truncation_bootstraps_unless_timeout_as_terminal(tiny) -> None:
    # Pendulum-v1 only ever truncates (200 steps), so the switch changes the targets.
    results = {}
    for flag in (False, True):
        model = PPO("Pendulum-v1", seed=0, timeout_as_terminal=flag, **{**tiny, "n_steps": 256})
        model._start_envs()
        model.store.append(model._collect()[0])
        prepared = model._prepare()
        results[flag] = prepared.samples.column("targets")
        assert int(model.store.current.truncated.sum()) == 1
    t = 199  # the truncated step of the first episode
    diff = results[False][t] - results[True][t]
    assert abs(float(diff)) > 1e-4
    torch.testing.assert_close(results[False][t + 1 :], results[True][t + 1 :])


def test_automatic_threads_only_for_large_minibatches(tiny, monkeypatch) -> None:
    from types import SimpleNamespace

    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    before = torch.get_num_threads()
    try:
        model = DISC("Pendulum-v1", seed=0, **{**tiny, "minibatch_size": 64, "torch_threads": 0})
        assert model._max_threads == 2
        assert model._update_threads(SimpleNamespace(batches_used=1)) == 1  # 64 samples a step
        assert model._update_threads(SimpleNamespace(batches_used=15)) == 1  # 960 samples a step
        assert model._update_threads(SimpleNamespace(batches_used=16)) == 2  # 1,024 samples a step
        fixed = DISC("Pendulum-v1", seed=0, **{**tiny, "torch_threads": 1})
        assert fixed._update_threads(SimpleNamespace(batches_used=64)) == 1
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("yield_threads", [False, True])
def test_eval_yield_threads_drops_to_one_thread_while_the_evaluator_works(tiny, yield_threads) -> None:
    from types import SimpleNamespace

    before = torch.get_num_threads()
    model = DISC("Pendulum-v1", seed=0, **{**tiny, "torch_threads": 2, "eval_yield_threads": yield_threads})
    try:
        model._start_envs()
        model.store.append(model._collect()[0])
        prepared = model._prepare()
        busy = iter([True] * 3 + [False] * 1000)  # the evaluator finishes after three checks
        model.evaluations.background = SimpleNamespace(busy=lambda: next(busy), close=lambda: None)
        seen: list[int] = []
        step = model.optimizer.step
        model.optimizer.step = lambda: (seen.append(torch.get_num_threads()), step())
        model._update(prepared)
        steps = model.settings.epochs * model.settings.grad_steps
        if yield_threads:  # busy at the update's start and its first two steps, then both threads
            assert seen == [1, 1] + [2] * (steps - 2)
        else:
            assert seen == [2] * steps
    finally:
        model.close()
        torch.set_num_threads(before)


def test_learn_with_eval_yield_threads_leaves_the_thread_count_as_it_found_it(tiny) -> None:
    before = torch.get_num_threads()
    try:
        model = DISC("Pendulum-v1", seed=0, **{**tiny, "torch_threads": 2, "eval_yield_threads": True,
                                               "eval_interval": 1, "eval_async": True})
        model.learn(3 * tiny["n_steps"])
        assert torch.get_num_threads() == 2 and model.iteration == 3
        assert model.last_metrics["eval_return"] is not None
        model.close()
    finally:
        torch.set_num_threads(before)


def test_matmul_precision_applies_to_the_recomputation_and_the_update_and_is_restored(tiny, monkeypatch) -> None:
    from discrl.training import trainer as trainer_module

    seen: list[tuple[str, str]] = []

    def spied(step: str):  # noqa: ANN202
        original = getattr(trainer_module, step)

        def spy(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            seen.append((step, torch.get_float32_matmul_precision()))
            return original(*args, **kwargs)

        return spy

    for step in ("prepare", "update"):  # the functions that do the work, as the trainer calls them
        monkeypatch.setattr(trainer_module, step, spied(step))
    assert torch.get_float32_matmul_precision() == "highest"
    DISC("Pendulum-v1", seed=0, **{**tiny, "matmul_precision": "medium"}).learn(64 * 2)
    assert seen == [("prepare", "medium"), ("update", "medium")] * 2
    assert torch.get_float32_matmul_precision() == "highest"
    with pytest.raises(SettingsError, match="^matmul_precision:"):
        DISC("Pendulum-v1", matmul_precision="low")


def test_cuda_request_without_gpu_is_a_settings_error() -> None:
    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    with pytest.raises(SettingsError, match="^device:"):
        PPO("Pendulum-v1", device="cuda")


# ---------------------------------------------------------------- persistence and acting
def test_a_failed_save_keeps_the_old_checkpoint_and_leaves_no_partial_file(tiny, tmp_path: Path, monkeypatch) -> None:
    model = DISC("Pendulum-v1", seed=0, **tiny)
    model.learn(64)
    path = tmp_path / "latest.pt"
    model.save(path)
    before = path.read_bytes()
    real_save = torch.save

    def disk_full(obj, f, *args, **kwargs):
        real_save({"half": "written"}, f)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", disk_full)
    model.learn(64, reset_num_timesteps=False)
    with pytest.raises(OSError, match="No space"):
        model.save(path, include_replay=True)
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt"]
    monkeypatch.undo()
    assert DISC.load(path).iteration == 1


def test_save_load_round_trip(tiny, tmp_path: Path) -> None:
    model = DISC("Pendulum-v1", seed=0, **tiny)
    model.learn(64 * 3)
    path = tmp_path / "m.pt"
    model.save(path, include_replay=True)
    loaded = DISC.load(path)
    obs = np.random.default_rng(0).normal(size=(7, 3)).astype(np.float32)
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], loaded.predict(obs, deterministic=True)[0])
    torch.manual_seed(123)
    a = model.predict(obs)[0]
    torch.manual_seed(123)
    np.testing.assert_array_equal(a, loaded.predict(obs)[0])
    assert loaded.alpha_is == model.alpha_is and loaded.iteration == 3 and loaded.num_timesteps == 192
    assert loaded.settings == model.settings
    np.testing.assert_array_equal(loaded.obs_norm.rms.mean, model.obs_norm.rms.mean)
    assert loaded.reward_scaler.rms.var == model.reward_scaler.rms.var
    assert len(loaded.store) == 3
    torch.testing.assert_close(loaded.store.batches[0].obs, model.store.batches[0].obs)
    sa, sb = model.optimizer.state_dict(), loaded.optimizer.state_dict()
    for k in sa["state"]:
        torch.testing.assert_close(sa["state"][k]["exp_avg"], sb["state"][k]["exp_avg"])
    assert loaded.np_rng.bit_generator.state == model.np_rng.bit_generator.state
    loaded.learn(64 * 2, reset_num_timesteps=False)  # continues training
    assert loaded.num_timesteps == 320 and loaded.iteration == 5
    with pytest.raises(ValueError, match="disc"):
        PPO.load(path)


def test_a_resume_on_other_cpu_kernels_says_it_is_not_bit_identical(tiny, tmp_path: Path) -> None:
    """Floating-point results differ between instruction sets (an AVX2 machine's run is another
    trajectory than an AVX512 one's from its first batch): a checkpoint says where it was written,
    and the learn that goes on from it on other kernels says so; loading it to act does not."""
    import warnings

    model = DISC("Pendulum-v1", seed=0, **tiny)
    model.learn(64 * 2)
    state = model.state_dict(include_replay=True)
    assert state["cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    model.close()
    elsewhere = tmp_path / "elsewhere.pt"
    from discrl.training.checkpoint import write_checkpoint

    write_checkpoint({**state, "cpu_capability": "ELSEWHERE"}, elsewhere)
    obs = np.zeros((1, 3), dtype=np.float32)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.filterwarnings("ignore", "resuming at step .* with fresh episodes")  # Pendulum's: not saveable
        for written in (state["cpu_capability"], None):  # the same kernels, and a checkpoint from before the key
            same = DISC("Pendulum-v1", seed=0, **tiny)
            same.load_state_dict({**state, "cpu_capability": written})
            same.learn(64, reset_num_timesteps=False)
            same.close()
        acting = DISC.load(elsewhere)  # to act or evaluate: nothing goes on
        acting.predict(obs, deterministic=True)
        acting.evaluate(1)
        acting.load_state_dict({**state, "replay": None})  # a second load, without a store: nothing to say
        acting.learn(64, reset_num_timesteps=False)
        acting.close()
    resumed = DISC.load(elsewhere)
    with pytest.warns(RuntimeWarning, match="on .* kernels, where the checkpoint was written on ELSEWHERE.*"
                                            "not bit-identical"):
        resumed.learn(64, reset_num_timesteps=False)
    assert resumed.iteration == 3
    resumed.close()
    maker = state["cpu_vendor"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.filterwarnings("ignore", "resuming at step .* with fresh episodes")
        for vendor in (maker, None):  # this CPU's maker, or a checkpoint that does not know its own
            same = DISC("Pendulum-v1", seed=0, **tiny)
            same.load_state_dict({**state, "cpu_vendor": vendor})
            same.learn(64, reset_num_timesteps=False)
            same.close()
    other = DISC("Pendulum-v1", seed=0, **tiny)  # the same kernels on another maker's CPU: other numbers
    other.load_state_dict({**state, "cpu_vendor": "OtherMaker"})
    here = f"{state['cpu_capability']} ({maker})" if maker else state["cpu_capability"]
    written = re.escape(f"{state['cpu_capability']} (OtherMaker)")
    expected = f"on {re.escape(here)} kernels, where the checkpoint was written on {written}"
    with pytest.warns(RuntimeWarning, match=expected):
        other.learn(64, reset_num_timesteps=False)
    other.close()


def test_a_resumed_run_continues_exactly_as_the_run_itself_after_restarting_its_environments(tiny, tmp_path) -> None:
    """Everything else that shapes training is in latest.pt: weights, Adam, statistics, alpha_IS,
    counters, the schedule, the evaluation seeds, the RNG states and the store."""
    settings = {**tiny, "checkpoint_interval": 1}
    model = DISC("Pendulum-v1", seed=0, run_dir=tmp_path / "run", tensorboard=False, **settings)
    # an interruption after 2 of 6 iterations of a 10-iteration schedule (as with --stop-after)
    model.learn(64 * 6, callback=lambda m, row: row["iteration"] < 2, schedule_timesteps=64 * 10)
    rng = torch.get_rng_state()
    loaded = DISC.load(tmp_path / "run" / "checkpoints" / "latest.pt")
    rows_loaded: list[dict] = []
    loaded.learn(64 * 3, callback=lambda m, row: rows_loaded.append(row), reset_num_timesteps=False)

    model.rollout.env.close()  # what a resume does: the environments restart, the stored episode is cut
    model.rollout = None
    model.store.cut_after_current()
    torch.set_rng_state(rng)
    rows_model: list[dict] = []
    model.learn(64 * 3, callback=lambda m, row: rows_model.append(row), reset_num_timesteps=False)
    model.close()

    def strip(rows: list[dict]) -> list[dict]:
        skip = TIMING_COLUMNS | {"wall_time", "steps_per_second"}
        return [{k: "nan" if v != v else v for k, v in r.items() if k not in skip} for r in rows]  # NaN == NaN

    assert [r["iteration"] for r in rows_loaded] == [3, 4, 5]
    assert [r["lr"] for r in rows_loaded] == pytest.approx([3e-4 * (1 - k / 10) for k in (2, 3, 4)])
    assert strip(rows_loaded) == strip(rows_model)
    for a, b in zip(model.policy.parameters(), loaded.policy.parameters()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_predict_shapes_and_bounds(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, **tiny)
    action, state = model.predict(np.zeros(3, np.float32), deterministic=True)
    assert action.shape == (1,) and state is None
    actions, _ = model.predict(np.zeros((5, 3), np.float32), state="s")
    assert actions.shape == (5, 1)
    big = model.predict(np.full((50, 3), 1e3, np.float32))[0]
    assert np.all(np.abs(big) <= 2.0)


def test_predict_refuses_a_non_finite_observation_instead_of_returning_a_nan_action(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, **tiny)
    with pytest.raises(ValueError, match=r"NaN or inf in entries \[1\]"):
        model.predict(np.array([0.0, np.nan, 0.0], np.float32))
    batch = np.zeros((4, 3), np.float32)
    batch[2, 0], batch[3, 2] = np.inf, -np.inf
    with pytest.raises(ValueError, match=r"NaN or inf in rows \[2, 3\]"):
        model.predict(batch, deterministic=True)
    assert np.isfinite(model.predict(batch[:2], deterministic=True)[0]).all()


def test_stable_baselines3_evaluate_policy_accepts_our_model(tiny) -> None:
    """SB3's evaluate_policy drives our predict(): its first episode's return is the one our predict gives by
    hand on the same seed."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.learn(128)
    returns, lengths = evaluate_policy(model, make_vec_env("Pendulum-v1", n_envs=1, seed=0), n_eval_episodes=2,
                                       deterministic=True, return_episode_rewards=True)
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=0)  # make_vec_env's first environment: seed + rank
    total, done = 0.0, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        total, done = total + float(reward), terminated or truncated
    assert lengths == [200, 200] and -2000 < returns[0] < 0
    assert returns[0] == pytest.approx(total, rel=1e-5)


def test_evaluation_is_deterministic_mean_policy(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, **{**tiny, "eval_interval": 0, "eval_max_steps": 1000})
    model.learn(128)
    mean, returns, steps = model.evaluate(2)
    assert len(returns) == 2 and steps == 400 and mean == pytest.approx(np.mean(returns))
    # episode 0 again by hand, through predict (which freezes the statistics): the same return
    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=1)  # the first evaluation's first seed for seed 0
    total, done = 0.0, False
    while not done:
        obs, r, term, trunc, _ = env.step(model.predict(obs, deterministic=True)[0])
        total += float(r)
        done = term or trunc
    assert total == pytest.approx(returns[0], rel=1e-4)
    assert model.obs_norm.rms.count == pytest.approx(128 + 1e-4)  # evaluation did not update the statistics


def test_packed_columns_gather_reuses_one_buffer_per_size_and_autograd_guards_it() -> None:
    from discrl.math.replay import PackedColumns

    cols = PackedColumns(10, {"obs": 3, "values": 0}, "cpu")
    cols.table.copy_(torch.arange(40.0).reshape(10, 4))
    rows = torch.tensor([7, 2, 2])
    first = cols.gather(rows)
    torch.testing.assert_close(first["obs"], cols.table[rows, :3])
    torch.testing.assert_close(first["values"], cols.table[rows, 3])
    second = cols.gather(torch.tensor([0, 1, 9]))  # same size: the same memory, the first views now show these rows
    assert second["obs"].data_ptr() == first["obs"].data_ptr()
    torch.testing.assert_close(first["obs"], cols.table[[0, 1, 9], :3])
    assert cols.gather(torch.tensor([4]))["obs"].data_ptr() != first["obs"].data_ptr()  # another size, another buffer

    weight = torch.ones(3, requires_grad=True)
    loss = (cols.gather(rows)["obs"] * weight).sum()  # the graph saves the minibatch
    cols.gather(rows)  # overwritten before the backward: autograd refuses instead of using wrong values
    with pytest.raises(RuntimeError, match="modified by an inplace operation"):
        loss.backward()


def test_packed_columns_reuse_memory_when_it_fits() -> None:
    from discrl.math.replay import PackedColumns

    widths = {"obs": 3, "values": 0}
    big = PackedColumns(10, widths, "cpu")
    small = PackedColumns(6, widths, "cpu", memory=big.memory)  # fewer rows: the same memory
    assert small.table.shape == (6, 4) and small.table.data_ptr() == big.table.data_ptr()
    assert small.memory is big.memory
    larger = PackedColumns(12, widths, "cpu", memory=big.memory)  # more rows than it has: a new table
    assert larger.table.shape == (12, 4) and larger.memory is not big.memory
    wider = PackedColumns(6, {"obs": 4, "values": 0}, "cpu", memory=big.memory)
    assert wider.table.shape == (6, 5) and wider.memory is not big.memory


def test_recomputation_reuses_its_table_and_gives_the_same_result(tiny) -> None:
    model = DISC("Pendulum-v1", seed=0, **tiny)
    model.learn(3 * tiny["n_steps"])
    first = model._prepare()
    table = first.samples.table.clone()
    second = model._prepare()
    assert second.samples.table.data_ptr() == first.samples.table.data_ptr()
    torch.testing.assert_close(second.samples.table, table, rtol=0, atol=0)
    model.close()


@pytest.mark.parametrize("call,says", [
    (lambda: DISC("MlpPolicy", "Pendulum-v1"), "the task comes first: 'MlpPolicy' is Stable-Baselines3's policy "
                                                "argument.*e.g. DISC\\('Pendulum-v1', seed=0\\)"),
    (lambda: PPO("MlpPolicy", "Pendulum-v1", seed=0, verbose=1),  # SB3's usual line: not Python's "multiple values"
     "the task comes first: 'MlpPolicy' .*e.g. PPO\\('Pendulum-v1', seed=0\\)"),
    (lambda: PPO("Pendulum-v1", learning_rate=3e-4),
     "^learning_rate: unknown setting for ppo \\(did you mean lr\\?\\)$"),
    (lambda: PPO("Pendulum-v1", ent_coef=0.01), "ent_coef: unknown setting for ppo \\(the paper's algorithms have no"),
    (lambda: PPO("Pendulum-v1", n_step=64), "^n_step: unknown setting for ppo \\(did you mean n_steps\\?\\)$"),
    (lambda: PPO("Pendulum-v1", n_steps=64).learn(-5), "^total_timesteps: must be 0 or more; got -5$"),
])
def test_stable_baselines3_habits_get_a_line_that_says_what_discrl_takes(call, says: str) -> None:  # noqa: ANN001
    with pytest.raises(SettingsError, match=says):
        call()


def test_env_kwargs_none_is_no_keyword_arguments() -> None:
    assert PPO("Pendulum-v1", n_steps=64, env_kwargs=None).settings.env_kwargs == {}


def test_load_takes_a_run_folder_and_says_that_it_builds_the_task(tmp_path, tiny) -> None:  # noqa: ANN001
    from discrl.training.envs import EnvError

    run = tmp_path / "run"
    gym.register("discrl-test/ShortLived-v0", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv",
                 max_episode_steps=50)
    model = PPO("discrl-test/ShortLived-v0", seed=0, run_dir=run, tensorboard=False, **tiny)
    model.learn(128)
    obs = np.zeros((4, 3), np.float32)
    expected = model.predict(obs, deterministic=True)[0]
    model.close()
    loaded = PPO.load(run)  # the folder: its newest checkpoint; latest.pt of the two at 128, with the store
    assert loaded.num_timesteps == 128 and np.array_equal(loaded.predict(obs, deterministic=True)[0], expected)
    assert len(loaded.store) == 1  # PPO keeps its one batch: loaded from latest.pt, not final.pt
    loaded.close()
    gym.registry.pop("discrl-test/ShortLived-v0")
    with pytest.raises(EnvError, match="trained on 'discrl-test/ShortLived-v0', which loading builds .*register"):
        PPO.load(run / "checkpoints" / "final.pt")
    with pytest.raises(FileNotFoundError, match="holds no checkpoints/final.pt or checkpoints/latest.pt"):
        PPO.load(tmp_path)


def test_an_action_space_that_does_not_hold_zero_is_warned_of(tiny) -> None:
    import warnings

    from gymnasium.envs.classic_control.pendulum import PendulumEnv
    from gymnasium.wrappers import RescaleAction

    gym.register("discrl-test/OneSided-v0", max_episode_steps=200,
                 entry_point=lambda: RescaleAction(PendulumEnv(), np.float32(0), np.float32(1)))
    try:
        with pytest.warns(UserWarning, match=r"action dimension 0 bounded \[0, 1\], without 0 inside it: the "
                                             r"policy starts at mean 0.*RescaleAction"):
            model = PPO("discrl-test/OneSided-v0", seed=0, **tiny)
        assert np.all(model.predict(np.zeros(3, np.float32), deterministic=True)[0] == 0.0)  # on the bound
        model.close()
    finally:
        gym.registry.pop("discrl-test/OneSided-v0")
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        PPO("Pendulum-v1", seed=0, **tiny).close()  # [-2, 2]: no warning
    assert not [w for w in said if "without 0 inside it" in str(w.message)]


def test_the_signature_is_the_constructor_s_and_a_subclass_may_take_its_own_arguments(tiny) -> None:
    import inspect

    assert list(inspect.signature(PPO).parameters)[:2] == ["env", "seed"]  # help(PPO), IDEs: not (*args, **kwargs)

    class Configured(PPO):
        def __init__(self, config: dict) -> None:
            super().__init__(config["env"], seed=0, **tiny)

    model = Configured({"env": "Pendulum-v1"})  # not a task id first: no refusal before __init__
    assert model.env_id == "Pendulum-v1" and list(inspect.signature(Configured).parameters) == ["config"]
    model.close()


def test_the_update_s_columns_are_means_over_the_steps_they_name_and_entropy_comes_after_the_update(
        tiny, monkeypatch) -> None:
    """SPEC section 6: the losses and the penalty's J (DISC's J_IS, the J-bar of eq. (3)) over every step; the
    deviations, the other J (J_KL) and KL over the last epoch's steps only; the entropy the update leaves."""
    import math

    from discrl.training import update as update_module

    seen: list[tuple[bool, object]] = []  # per step: whether it is of the last epoch, its loss terms
    real = update_module.step

    def recording(s, policy, optimizer, mb, use_current, alpha_is, diagnose, zero=None):  # noqa: ANN001, ANN202
        terms = real(s, policy, optimizer, mb, use_current, alpha_is, diagnose, zero)
        seen.append((diagnose, terms))
        return terms

    monkeypatch.setattr(update_module, "step", recording)
    model = DISC("Pendulum-v1", seed=0, **{**tiny, "epochs": 3, "grad_steps": 4})
    model._start_envs()
    model.store.append(model._collect()[0])
    entropy_before = float((model.policy.log_std.detach() + 0.5 * math.log(2 * math.pi * math.e)).sum())
    stats = model._update(model._prepare())
    entropy_after = float((model.policy.log_std.detach() + 0.5 * math.log(2 * math.pi * math.e)).sum())
    model.close()
    assert [last for last, _ in seen] == [False] * 8 + [True] * 4
    last_epoch = [t for last, t in seen if last]

    def mean(values: list) -> float:
        return float(torch.stack([torch.as_tensor(v).detach().double() for v in values]).mean())

    for column, field in (("policy_loss", "policy"), ("value_loss", "value"), ("j_penalty", "penalty")):
        assert stats[column] == pytest.approx(mean([getattr(t, field) for _, t in seen]), rel=1e-5), column
        assert stats[column] != pytest.approx(mean([getattr(t, field) for t in last_epoch]), rel=1e-5), column
    assert stats["j_is"] == stats["j_penalty"]
    assert stats["j_kl"] == pytest.approx(mean([t.j_kl for t in last_epoch]), rel=1e-5)
    assert stats["j_kl"] != pytest.approx(mean([t.j_kl for _, t in seen]), rel=1e-5)
    ratios = [torch.exp(t.log_ratio_dim.detach()) for t in last_epoch]
    assert stats["rho_dev"] == pytest.approx(mean([(r.prod(-1) - 1).abs().mean() + 1 for r in ratios]), rel=1e-5)
    assert stats["rho_dev_dim"] == pytest.approx(mean([(r - 1).abs().mean() + 1 for r in ratios]), rel=1e-5)
    on = [t.on_log_ratio.detach() for t in last_epoch]
    assert stats["kl"] == pytest.approx(mean([(torch.expm1(x) - x).mean() for x in on]), rel=1e-5)
    assert stats["entropy"] == pytest.approx(entropy_after, abs=1e-6) and abs(entropy_after - entropy_before) > 1e-6


def test_alpha_is_is_logged_after_its_adaptation_and_the_recomputation_s_columns_before_the_update(
        tiny, monkeypatch) -> None:
    """alpha_IS in a row is eq. (3)'s value for the next iteration (from the row's J-bar); explained variance
    and rho_dev_dim_age0..3 are the recomputation's, of the current batch, before the update moves the policy."""
    from discrl.algorithms import next_alpha
    from discrl.training import trainer as trainer_module
    from discrl.training.prepare import explained_variance

    prepared = []
    real = trainer_module.prepare
    monkeypatch.setattr(trainer_module, "prepare", lambda *a, **k: prepared.append(real(*a, **k)) or prepared[-1])
    rows: list[dict] = []
    model = DISC("Pendulum-v1", seed=0, batch_eps=10.0, **{**tiny, "eval_interval": 0})
    model.learn(64 * 3, callback=lambda m, row: rows.append(dict(row)))
    model.close()
    alpha = model.settings.alpha_is_init
    for row, p in zip(rows, prepared, strict=True):
        alpha = next_alpha(model.settings, alpha, row["j_is"])  # DISC's penalty: its J over all steps
        assert row["alpha_is"] == alpha
        cur = slice(*p.current)
        assert row["explained_variance"] == explained_variance(p.samples.column("values")[cur],
                                                               p.samples.column("targets")[cur])
        assert [row[f"rho_dev_dim_age{k}"] for k in range(4)] == pytest.approx(p.rho_dev_dim_by_age, nan_ok=True)
    assert len({row["alpha_is"] for row in rows}) == 3  # it adapts: the test can tell one iteration's from another's
    assert rows[2]["rho_dev_dim_age2"] > 1.0  # three stored batches, the oldest deviates
