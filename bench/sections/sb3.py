"""Section 2: Stable-Baselines3 PPO with settings matched to ours, the speed target's reference."""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import torch

from bench.harness import N_STEPS, NO_TARGET, Section, fmt, median_run, table

TRAIN_ENVS = ("Hopper-v5", "Humanoid-v5")


def sb3_run(env_id: str, timesteps: int) -> dict[str, Any]:
    """SB3 PPO with our settings, one env, no evaluation: wall time around ``learn`` after a warm-up."""
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    venv = VecNormalize(DummyVecEnv([lambda env_id=env_id: gym.make(env_id)]), norm_obs=True, norm_reward=True,
                        clip_obs=10.0, gamma=0.99)
    model = SB3PPO(
        "MlpPolicy", venv, n_steps=N_STEPS, batch_size=64, n_epochs=10, learning_rate=3e-4, gamma=0.99,
        gae_lambda=0.95, clip_range=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5,
        policy_kwargs=dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=torch.nn.Tanh, log_std_init=0.0,
                           ortho_init=True),
        device="cpu", seed=0, verbose=0,
    )
    model.learn(N_STEPS)  # warm-up iteration, not timed
    t0 = time.perf_counter()
    model.learn(timesteps, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    venv.close()
    return {"wall_s": wall, "steps_per_s": timesteps / wall}


def section_sb3(runs: dict[str, Any], timesteps: int) -> Section:
    """The median round of each task's SB3 runs (``runs["SB3/ENV"]``, from ``training.measure_training``)."""
    results: dict[str, Any] = {}
    rows = []
    for env_id in TRAIN_ENVS:
        all_runs = runs[f"SB3/{env_id}"]
        med = median_run(all_runs)
        results[env_id] = {"timesteps": timesteps, **med, "rounds": all_runs}
        repeats = ", ".join(fmt(r["steps_per_s"]) for r in all_runs)
        rows.append([env_id, fmt(timesteps), fmt(med["wall_s"], 2), fmt(med["steps_per_s"]), repeats, *NO_TARGET])
    md = [
        "## 2. Stable-Baselines3 PPO, settings matched to ours",
        "",
        '`PPO("MlpPolicy", VecNormalize(DummyVecEnv([make env]), norm_obs=True, norm_reward=True, clip_obs=10, '
        "gamma=0.99), n_steps=2048, batch_size=64, n_epochs=10, learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, "
        "clip_range=0.2, ent_coef=0.0, vf_coef=0.5, max_grad_norm=0.5, policy_kwargs=dict(net_arch=dict(pi=[64, 64], "
        'vf=[64, 64]), activation_fn=Tanh, log_std_init=0.0, ortho_init=True), device="cpu", seed=0)`, one '
        "environment, no evaluation, one torch thread; wall time around `model.learn(T)` after one untimed "
        f"warm-up iteration; the round with the median wall time of {len(all_runs)}, run in turn with ours "
        "(section 3).",
        "",
        "Differences that remain: SB3 clips the gradient norm at 0.5 (its default; ours is off, "
        "`max_grad_norm=0`), keeps the learning rate constant (ours anneals linearly to 1e-4) and shuffles "
        "minibatches (ours samples with replacement); the arithmetic per iteration is the same "
        "(10 epochs x 32 minibatches of 64).",
        "",
        *table(["env", "T (steps)", "wall s", "steps/s", "steps/s of each round", "target", "status"], rows),
    ]
    return results, md
