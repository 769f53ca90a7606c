"""Speed benchmarks for discrl, side by side with Stable-Baselines3, in one process.

    python bench/speed.py [--quick] [--out docs]

writes ``OUT/benchmarks.md`` (tables, each row with its target and whether it is met) and
``OUT/benchmarks.json`` (every raw figure). Sections:

1. raw environment step rate with random actions (the ceiling for sampling);
2. Stable-Baselines3 PPO with settings matched to ours;
3. discrl PPO and DISC: steps/s, per-phase split, ratio to SB3, sampling rate against section 1;
4. the update's arithmetic rate against the machine's sgemm rate, and the per-iteration
   recomputation over L stored batches;
5. GAE-V alone over 64 x 2048 steps;
6. evaluation's share of the wall time under the paper's protocol, also beside a two-thread update;
7. sampling with the optional EnvPool sampler against Gymnasium.

Everything runs on one torch thread unless a section says otherwise. Timings use
``time.perf_counter`` and medians.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from discrl.trainer import PHASES as TRAINER_PHASES

N_STEPS = 2048  # steps per iteration, ours and SB3's
RAW_ENVS = ("Hopper-v5", "Ant-v5", "Humanoid-v5")
TRAIN_ENVS = ("Hopper-v5", "Humanoid-v5")
TASK_DIMS = {"Hopper": (11, 3), "Humanoid": (348, 17)}  # (obs_dim, act_dim)
BATCHES = (1, 8, 64)  # n (grad step on 64 * n samples) and L (stored batches)
ACTION_DIMS = (1, 3, 8, 17, 32, 64)  # the action-dimension sweep of section 4
GRAD_STEPS_PER_ITERATION = 10 * 32  # epochs x grad_steps, our defaults

TARGET_SPEEDUP = 2.0  # ours / SB3 steps per second
TARGET_SAMPLING = 0.75  # sampling steps/s / raw env steps/s
TARGET_FLOOR_RATIO = 1.5  # grad step time / (FLOPs / sgemm rate), Humanoid, n = 64
TARGET_GAE_V_MS = 20.0

NO_TARGET = ("—", "no target")


# ---------------------------------------------------------------------- helpers
def verdict(ok: bool) -> str:
    return "met" if ok else "missed"


def time_calls(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> list[float]:
    """Seconds per call of ``fn``, ``repeats`` times after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def table(headers: list[str], rows: list[list[Any]]) -> list[str]:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def fmt(x: float, digits: int = 0) -> str:
    return f"{x:,.{digits}f}"


def jsonable(obj: Any) -> Any:
    """Plain JSON: NaN and infinities become null, NumPy scalars Python numbers."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _version(module: str) -> str | None:
    try:
        return __import__(module).__version__
    except ImportError:
        return None


def machine_info() -> dict[str, Any]:
    import mujoco
    import stable_baselines3

    import discrl

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            cpu = names[0]
    except OSError:
        pass
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "mujoco": mujoco.__version__,
        "envpool": _version("envpool"),
        "stable_baselines3": stable_baselines3.__version__,
        "discrl": discrl.__version__,
        "git_commit": commit,
        "load_average_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


# ---------------------------------------------------------------------- 1. raw env
def section_raw_env(steps: int, repeats: int = 3) -> tuple[dict[str, Any], list[str]]:
    """Random actions, reset on done: steps per second, median of ``repeats``."""
    results: dict[str, Any] = {}
    rows = []
    for env_id in RAW_ENVS:
        env = gym.make(env_id)
        env.reset(seed=0)
        env.action_space.seed(0)
        rates = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for _ in range(steps):
                _, _, terminated, truncated, _ = env.step(env.action_space.sample())
                if terminated or truncated:
                    env.reset()
            rates.append(steps / (time.perf_counter() - t0))
        env.close()
        med = statistics.median(rates)
        results[env_id] = {"steps": steps, "rates": rates, "median_steps_per_s": med}
        rows.append([env_id, fmt(med), ", ".join(fmt(r) for r in rates), *NO_TARGET])
    md = [
        "## 1. Raw environment step rate (random actions)",
        "",
        f"`gymnasium.make(env_id)`, `action_space.sample()`, reset on done; {steps:,} steps per repeat, "
        f"median of {repeats}. This is the ceiling for sampling in section 3.",
        "",
        *table(["env", "steps/s (median)", "repeats", "target", "status"], rows),
    ]
    return results, md


# ---------------------------------------------------------------------- 2 and 3. training speed
def sb3_run(env_id: str, timesteps: int) -> dict[str, Any]:
    """SB3 PPO with our settings, one env, no evaluation: wall time around ``learn`` after a warm-up."""
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    venv = VecNormalize(
        DummyVecEnv([lambda env_id=env_id: gym.make(env_id)]),
        norm_obs=True,
        norm_reward=True,
        clip_obs=10.0,
        gamma=0.99,
    )
    model = SB3PPO(
        "MlpPolicy",
        venv,
        n_steps=N_STEPS,
        batch_size=64,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        vf_coef=0.5,
        max_grad_norm=0.5,
        policy_kwargs=dict(
            net_arch=dict(pi=[64, 64], vf=[64, 64]),
            activation_fn=torch.nn.Tanh,
            log_std_init=0.0,
            ortho_init=True,
        ),
        device="cpu",
        seed=0,
        verbose=0,
    )
    model.learn(N_STEPS)  # warm-up iteration, not timed
    t0 = time.perf_counter()
    model.learn(timesteps, reset_num_timesteps=False)
    wall = time.perf_counter() - t0
    venv.close()
    return {"wall_s": wall, "steps_per_s": timesteps / wall}


PHASES = tuple(f"time_{phase}" for phase in TRAINER_PHASES)  # the metrics rows' timing columns


def discrl_run(cls: Any, env_id: str, timesteps: int, threads: int = 1, device: str = "cpu") -> dict[str, Any]:
    """Our PPO or DISC, no evaluation: wall time around ``learn`` and the per-phase split.

    One torch thread unless ``threads`` says otherwise (0: automatic); ``device`` holds the store,
    recomputation and update (bench/gpu.py's end-to-end rows).
    """
    torch.set_num_threads(1)
    rows: list[dict[str, Any]] = []
    model = cls(env_id, seed=0, eval_interval=0, torch_threads=threads, device=device)
    try:
        model.learn(N_STEPS)  # warm-up iteration, not timed (it also builds the environment)
        t0 = time.perf_counter()
        model.learn(timesteps, callback=lambda m, row: rows.append(row), reset_num_timesteps=False)
        wall = time.perf_counter() - t0
    finally:
        model.close()
    split = {p: sum(r[p] for r in rows) for p in PHASES}
    return {"wall_s": wall, "steps_per_s": timesteps / wall, "phase_s": split,
            "batches_used": [r["batches_used"] for r in rows]}


def measure_training(timesteps: int, rounds: int) -> dict[str, Any]:
    """SB3 PPO, our PPO and our DISC in turn, ``rounds`` times, so that load changes hit all alike."""
    from discrl import DISC, PPO

    runs: dict[str, list[dict[str, Any]]] = {}
    for _ in range(rounds):
        for env_id in TRAIN_ENVS:
            runs.setdefault(f"SB3/{env_id}", []).append(sb3_run(env_id, timesteps))
            for name, cls in (("PPO", PPO), ("DISC", DISC)):
                runs.setdefault(f"{name}/{env_id}", []).append(discrl_run(cls, env_id, timesteps))
    return runs


def median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the median wall time (its phases stay consistent with its wall time)."""
    return sorted(runs, key=lambda r: r["wall_s"])[len(runs) // 2]


def section_sb3(runs: dict[str, Any], timesteps: int) -> tuple[dict[str, Any], list[str]]:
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


def section_discrl(
    runs: dict[str, Any], timesteps: int, raw: dict[str, Any], sb3: dict[str, Any]
) -> tuple[dict[str, Any], list[str]]:
    """discrl PPO and DISC: steps/s against SB3 and the per-phase split of the median round."""
    results: dict[str, Any] = {}
    speed_rows, phase_rows = [], []
    for env_id in TRAIN_ENVS:
        for name in ("PPO", "DISC"):
            all_runs = runs[f"{name}/{env_id}"]
            med = median_run(all_runs)
            wall, split, rate = med["wall_s"], med["phase_s"], med["steps_per_s"]
            speedup = rate / sb3[env_id]["steps_per_s"]
            sampling_rates = sorted(timesteps / r["phase_s"]["time_sample"] for r in all_runs)
            sampling = statistics.median(sampling_rates)
            raw_rate = raw[env_id]["median_steps_per_s"]
            shares = ", ".join(f"{100 * x / raw_rate:.0f}" for x in sampling_rates)
            # the issue's speed target is for our PPO; DISC's ratio is a reference figure
            target = (f">= {TARGET_SPEEDUP:.0f}x", verdict(speedup >= TARGET_SPEEDUP))
            speed_target = target if name == "PPO" else NO_TARGET
            results[f"{name}/{env_id}"] = {
                "timesteps": timesteps,
                **med,
                "speedup_vs_sb3": speedup,
                "sampling_steps_per_s": sampling,
                "sampling_fraction_of_raw": sampling / raw_rate,
                "rounds": all_runs,
            }
            speed_rows.append(
                [
                    name,
                    env_id,
                    fmt(rate),
                    fmt(sb3[env_id]["steps_per_s"]),
                    f"{speedup:.2f}x",
                    *speed_target,
                    fmt(sampling),
                    f"{100 * sampling / raw_rate:.0f}% ({shares})",
                    f">= {100 * TARGET_SAMPLING:.0f}%",
                    verdict(sampling / raw_rate >= TARGET_SAMPLING),
                ]
            )
            phase_rows.append(
                [
                    name,
                    env_id,
                    fmt(wall, 2),
                    *[f"{split[p]:.2f} ({100 * split[p] / wall:.0f}%)" for p in PHASES],
                    fmt(wall - sum(split.values()), 2),
                    *NO_TARGET,
                ]
            )
    iterations = timesteps // N_STEPS
    rounds = len(all_runs)
    md = [
        "## 3. discrl PPO and DISC",
        "",
        f"`PPO(env_id, seed=0, eval_interval=0, torch_threads=1)` and `DISC(env_id, seed=0, eval_interval=0, "
        f"torch_threads=1)` (DISC otherwise at its defaults), T = {timesteps:,} steps ({iterations} iteration(s)); "
        "steps/s from the wall time around `learn()`, phases summed over the iterations' metrics rows. "
        "Sampling rate = T / time_sample, against the raw rate of section 1 (median over the rounds; each round's "
        "share in brackets). Both libraries get one untimed warm-up iteration first; "
        f"{rounds} round(s) of SB3, PPO and DISC in turn, the round with the median wall time shown.",
        "",
        *table(
            [
                "algo",
                "env",
                "steps/s",
                "SB3 steps/s",
                "ours/SB3",
                "target",
                "status",
                "sampling steps/s",
                "of raw",
                "target",
                "status",
            ],
            speed_rows,
        ),
        "Per-phase split of that round (seconds, share of wall time):",
        "",
        *table(
            ["algo", "env", "wall s", "sample", "prepare", "update", "eval", "other s", "target", "status"], phase_rows
        ),
        f"DISC's per-iteration cost grows with the number of stored batches L (its minibatches are 64 per "
        f"included batch and the recomputation covers all L x 2048 steps); a run this short holds at most "
        f"{iterations} batch(es), so it understates DISC's steady-state cost. Section 4 measures it at L = 64.",
        "",
    ]
    return results, md


# ---------------------------------------------------------------------- 4. update arithmetic
def sgemm_rate(threads: int, size: int, repeats: int) -> dict[str, Any]:
    torch.set_num_threads(threads)
    a, b = torch.randn(size, size), torch.randn(size, size)
    times = time_calls(lambda: a @ b, repeats, warmup=2)
    torch.set_num_threads(1)
    med = statistics.median(times)
    return {"threads": threads, "size": size, "times_s": times, "median_s": med, "gflops": 2 * size**3 / med / 1e9}


def mlp_macs(in_dim: int, out_dim: int, hidden: int = 64, layers: int = 2) -> int:
    dims = [in_dim] + [hidden] * layers + [out_dim]
    return sum(a * b for a, b in zip(dims[:-1], dims[1:]))


def flops_per_sample(obs_dim: int, act_dim: int) -> int:
    """Forward + backward (= 3 x forward, 2 FLOPs per multiply-add) of the mean and value MLPs."""
    return 3 * 2 * (mlp_macs(obs_dim, act_dim) + mlp_macs(obs_dim, 1))


def disc_grad_step(obs_dim: int, act_dim: int, m: int, fresh_bytes: int = 0) -> Callable[[], None]:
    """One DISC gradient step on ``m`` samples, as in the trainer's update (index gathering excluded).

    With ``fresh_bytes`` the steps cycle through that many bytes of observations, a new minibatch
    each step as in training, instead of one minibatch that stays in the caches.
    """
    from discrl.objectives import clipped_value_loss, disc_policy_loss_from_log, gaussian_log_prob_per_dim, is_loss
    from discrl.policy import ActorCritic
    from discrl.trainer import _adam

    torch.manual_seed(0)
    pol = ActorCritic(obs_dim, act_dim)
    opt = _adam(pol.parameters(), lr=3e-4, eps=1e-5)  # the trainer's optimiser (fused Adam)
    sets = max(1, fresh_bytes // (4 * m * obs_dim))
    n = sets * m
    all_obs = torch.randn(n, obs_dim)
    with torch.no_grad():
        all_mu_mean = pol.mean(all_obs) + 0.05 * torch.randn(n, act_dim)
        all_actions = all_mu_mean + torch.randn(n, act_dim)
        all_behaviour_logp = gaussian_log_prob_per_dim(all_actions, all_mu_mean, torch.zeros(n, act_dim))
        all_old_values = pol.value(all_obs)
    all_adv = torch.randn(n)
    all_targets = all_old_values + torch.randn(n)
    turn = [0]

    def step() -> None:
        r = slice(turn[0] * m, (turn[0] + 1) * m)
        turn[0] = (turn[0] + 1) % sets
        obs, actions, behaviour_logp = all_obs[r], all_actions[r], all_behaviour_logp[r]
        log_ratio_dim = gaussian_log_prob_per_dim(actions, pol.mean(obs), pol.log_std) - behaviour_logp
        policy_loss = disc_policy_loss_from_log(log_ratio_dim, all_adv[r], 0.4, True)  # as the trainer does
        j_is = is_loss(log_ratio_dim[:64].sum(-1))
        value_loss = clipped_value_loss(pol.value(obs), all_old_values[r], all_targets[r], 0.4)
        loss = policy_loss + 1.0 * j_is + 0.5 * value_loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def networks_only(obs_dim: int, act_dim: int, m: int) -> Callable[[], None]:
    """Forward and backward of both MLPs alone (sum as the loss, no optimiser): the GEMM-shaped part."""
    from discrl.policy import ActorCritic

    pol = ActorCritic(obs_dim, act_dim)
    obs = torch.randn(m, obs_dim)

    def step() -> None:
        pol.zero_grad(set_to_none=True)
        (pol.mean(obs).sum() + pol.value(obs).sum()).backward()

    return step


def recompute(obs_dim: int, act_dim: int, steps: int) -> Callable[[], None]:
    """The per-iteration recomputation over ``steps`` stored steps: normalise, mean and value, rho, GAE-V."""
    from discrl.estimators import gae_v
    from discrl.normalization import ObservationNormalizer
    from discrl.objectives import gaussian_log_prob_per_dim
    from discrl.policy import ActorCritic

    torch.manual_seed(0)
    pol = ActorCritic(obs_dim, act_dim)
    norm = ObservationNormalizer((obs_dim,), 10.0)
    norm.update(np.random.default_rng(0).standard_normal((1000, obs_dim)) * 3 + 1)
    raw_obs = torch.randn(steps, obs_dim) * 3 + 1
    actions = torch.randn(steps, act_dim)
    mu_mean = torch.randn(steps, act_dim) * 0.01
    mu_log_std = torch.zeros(steps, act_dim)
    rewards = torch.randn(steps, 1)
    ends = torch.rand(steps) < 1e-3

    obs = torch.empty(steps, obs_dim)
    values, log_rho = torch.empty(steps), torch.empty(steps, act_dim)

    @torch.no_grad()
    def run() -> None:
        for start in range(0, steps, N_STEPS):  # batch by batch, as the trainer's _prepare
            r = slice(start, start + N_STEPS)
            norm.normalize_into(raw_obs[r], obs[r])
            behaviour = gaussian_log_prob_per_dim(actions[r], mu_mean[r], mu_log_std[r])
            log_rho[r] = gaussian_log_prob_per_dim(actions[r], pol.mean(obs[r]), pol.log_std) - behaviour
            values[r] = pol.value(obs[r])
        rho = torch.exp(log_rho.sum(-1))
        next_values = torch.cat([values[1:], values[-1:]]).masked_fill(ends, 0.0)
        gae_v(rewards, values[:, None], next_values[:, None], ends[:, None], rho[:, None], 0.99, 0.95)

    return run


def trainer_iteration(env_id: str, batches: int, update_repeats: int) -> dict[str, Any]:
    """DISC's own ``_prepare`` and ``_update`` on one thread, the store holding ``batches`` copies of one batch.

    Copies all pass the inclusion rule, so every gradient step draws M = 64 x ``batches`` samples;
    this is the trainer's whole update (index gathering, advantage normalisation, diagnostics).
    """
    from discrl import DISC

    model = DISC(env_id, seed=0, eval_interval=0, torch_threads=1)
    try:
        model._start_envs()
        batch = model._collect()[0]
        for _ in range(batches):
            model.store.append(batch)
        prepared = model._prepare()  # the untimed warm-up; its result feeds the update
        prepare = time_calls(model._prepare, 2 if batches > 8 else 5, warmup=0)
        update = time_calls(lambda: model._update(prepared), update_repeats, warmup=0)
    finally:
        model.close()
        torch.set_num_threads(1)
    return {
        "batches_used": prepared.batches_used,
        "samples_per_step": 64 * prepared.batches_used,
        "prepare_times_s": prepare,
        "prepare_s": statistics.median(prepare),
        "update_times_s": update,
        "update_s": statistics.median(update),
        "step_s": statistics.median(update) / GRAD_STEPS_PER_ITERATION,
    }


def section_update(quick: bool) -> tuple[dict[str, Any], list[str]]:
    results: dict[str, Any] = {"sgemm": {}, "grad_step": {}, "recompute": {}}
    size = 1024
    for threads in (1, 2):
        results["sgemm"][str(threads)] = sgemm_rate(threads, size, 5 if quick else 15)
    rate1 = results["sgemm"]["1"]["gflops"]
    sgemm_rows = [
        [t, f"{size}x{size} @ {size}x{size}", f"{r['median_s'] * 1e3:.2f}", f"{r['gflops']:.1f}", *NO_TARGET]
        for t, r in results["sgemm"].items()
    ]

    grad_reps = {1: 50, 8: 15, 64: 5} if quick else {1: 200, 8: 60, 64: 20}
    grad_rows = []
    for task, (obs_dim, act_dim) in TASK_DIMS.items():
        fps = flops_per_sample(obs_dim, act_dim)
        for n in BATCHES:
            m = 64 * n
            times = time_calls(disc_grad_step(obs_dim, act_dim, m), grad_reps[n], warmup=3)
            med = statistics.median(times)
            floor = m * fps / (rate1 * 1e9)
            ratio = med / floor
            nets = statistics.median(time_calls(networks_only(obs_dim, act_dim, m), grad_reps[n], warmup=3))
            stored = n * N_STEPS * obs_dim * 4  # the observations of n stored batches, as the trainer cycles them
            fresh = statistics.median(time_calls(disc_grad_step(obs_dim, act_dim, m, stored), grad_reps[n], warmup=3))
            results["grad_step"][f"{task}/{n}"] = {
                "obs_dim": obs_dim,
                "act_dim": act_dim,
                "samples": m,
                "flops_per_sample": fps,
                "times_s": times,
                "median_s": med,
                "gflops": m * fps / med / 1e9,
                "floor_s": floor,
                "ratio_to_floor": ratio,
                "iteration_update_s": GRAD_STEPS_PER_ITERATION * med,
                "networks_only_s": nets,
                "fresh_data_s": fresh,
            }
            grad_rows.append(
                [
                    task,
                    n,
                    fmt(m),
                    fmt(fps),
                    f"{med * 1e3:.2f}",
                    f"{m * fps / med / 1e9:.1f}",
                    f"{floor * 1e3:.2f}",
                    f"{ratio:.2f}x",
                    f"{nets * 1e3:.2f} ({m * fps / nets / 1e9:.0f} GFLOP/s)",
                    f"{fresh * 1e3:.2f} ({fresh / floor:.2f}x)",
                    f"{GRAD_STEPS_PER_ITERATION * med:.2f}",
                    *NO_TARGET,
                ]
            )

    # the trainer's own recomputation and update with L stored batches, all included (n = L)
    results["trainer"] = {}
    trainer_rows = []
    update_repeats = 1 if quick else 3
    for task, (obs_dim, act_dim) in TASK_DIMS.items():
        fps = flops_per_sample(obs_dim, act_dim)
        for n in BATCHES:
            res = trainer_iteration(f"{task}-v5", n, update_repeats)
            m = res["samples_per_step"]
            floor = m * fps / (rate1 * 1e9)
            res.update(floor_s=floor, ratio_to_floor=res["step_s"] / floor)
            results["trainer"][f"{task}/{n}"] = res
            isolated = results["grad_step"][f"{task}/{n}"]["median_s"]
            has_target = task == "Humanoid" and n == 64
            trainer_rows.append(
                [
                    task,
                    n,
                    fmt(m),
                    f"{res['prepare_s']:.3f}",
                    f"{res['update_s']:.2f}",
                    f"{res['prepare_s'] + res['update_s']:.2f}",
                    f"{res['step_s'] * 1e3:.2f}",
                    f"{isolated * 1e3:.2f}",
                    f"{floor * 1e3:.2f}",
                    f"{res['ratio_to_floor']:.2f}x",
                    *(
                        (f"<= {TARGET_FLOOR_RATIO}x", verdict(res["ratio_to_floor"] <= TARGET_FLOOR_RATIO))
                        if has_target
                        else NO_TARGET
                    ),
                ]
            )

    # the Humanoid n = 64 step with a second thread and with bfloat16 GEMMs (matmul_precision="medium")
    obs_dim, act_dim = TASK_DIMS["Humanoid"]
    m, fps = 64 * 64, flops_per_sample(*TASK_DIMS["Humanoid"])
    floors = {t: m * fps / (results["sgemm"][str(t)]["gflops"] * 1e9) for t in (1, 2)}
    variant_rows = []
    results["grad_step_variants"] = {}
    for threads, precision in ((1, "highest"), (2, "highest"), (1, "medium"), (2, "medium")):
        torch.set_num_threads(threads)
        torch.set_float32_matmul_precision(precision)
        try:
            times = time_calls(disc_grad_step(obs_dim, act_dim, m), grad_reps[64], warmup=3)
        finally:
            torch.set_float32_matmul_precision("highest")
            torch.set_num_threads(1)
        med = statistics.median(times)
        results["grad_step_variants"][f"{threads}/{precision}"] = {"times_s": times, "median_s": med}
        variant_rows.append(
            [
                threads,
                precision,
                f"{med * 1e3:.2f}",
                f"{med / floors[1]:.2f}x",
                f"{med / floors[threads]:.2f}x",
                *NO_TARGET,
            ]
        )

    rec_reps = {1: 5, 8: 3, 64: 2} if quick else {1: 20, 8: 10, 64: 5}
    rec_rows = []
    for task, (obs_dim, act_dim) in TASK_DIMS.items():
        base = None
        for n in BATCHES:
            steps = n * N_STEPS
            times = time_calls(recompute(obs_dim, act_dim, steps), rec_reps[n], warmup=1)
            med = statistics.median(times)
            base = base or med
            results["recompute"][f"{task}/{n}"] = {
                "obs_dim": obs_dim,
                "act_dim": act_dim,
                "stored_steps": steps,
                "times_s": times,
                "median_s": med,
            }
            rec_rows.append(
                [
                    task,
                    n,
                    fmt(steps),
                    f"{med * 1e3:.1f}",
                    f"{med * 1e6 / steps:.2f}",
                    f"{med / base:.1f}x",
                    *NO_TARGET,
                ]
            )
    # per-iteration cost against the action dimension D, Humanoid's observation size
    obs_dim = TASK_DIMS["Humanoid"][0]
    results["action_dim"] = {}
    dim_rows = []
    rounds = 1 if quick else 3  # all D in turn, each round a share of the repeats: slow drifts hit every D alike
    for n in (8, 64):
        base = None
        step_times: dict[int, list[float]] = {d: [] for d in ACTION_DIMS}
        rec_times: dict[int, list[float]] = {d: [] for d in ACTION_DIMS}
        steps = {d: disc_grad_step(obs_dim, d, 64 * n) for d in ACTION_DIMS}
        for _ in range(rounds):
            for d in ACTION_DIMS:
                step_times[d] += time_calls(steps[d], max(grad_reps[n] // rounds, 3), warmup=3)
                rec_times[d] += time_calls(recompute(obs_dim, d, n * N_STEPS), max(rec_reps[n] // rounds, 1))
        for d in ACTION_DIMS:
            step, rec = statistics.median(step_times[d]), statistics.median(rec_times[d])
            iteration = GRAD_STEPS_PER_ITERATION * step + rec
            fps = flops_per_sample(obs_dim, d)
            base = base or (iteration, fps)
            results["action_dim"][f"{n}/{d}"] = {
                "obs_dim": obs_dim,
                "act_dim": d,
                "batches": n,
                "step_s": step,
                "recompute_s": rec,
                "iteration_s": iteration,
                "flops_per_sample": fps,
            }
            dim_rows.append(
                [
                    n,
                    d,
                    fmt(fps),
                    f"{fps / base[1]:.2f}x",
                    f"{step * 1e3:.2f}",
                    f"{rec * 1e3:.1f}",
                    f"{iteration:.2f}",
                    f"{iteration / base[0]:.2f}x",
                    *NO_TARGET,
                ]
            )
    torch.set_num_threads(1)

    md = [
        "## 4. The update's arithmetic rate",
        "",
        "Machine sgemm rate (float32 matmul, median):",
        "",
        *table(["threads", "shape", "ms", "GFLOP/s", "target", "status"], sgemm_rows),
        "One DISC gradient step (`discrl.policy.ActorCritic`, 2x64 tanh MLPs: forward of the mean and value "
        "nets, `disc_policy_loss_from_log` (eps 0.4, self-normalised; the trainer's form) + `is_loss` on the "
        "first 64 samples + "
        "`clipped_value_loss`, backward, the trainer's fused Adam step; index gathering excluded) on M = 64 n "
        "samples, one thread. "
        "FLOPs per sample = 3 x (forward) with 2 in out FLOPs (one multiply-add = 2 FLOPs) per Linear, both "
        "networks (the backward is counted as 2x forward, although the first layer needs no input gradient). "
        'Floor = FLOPs / 1-thread sgemm rate. "Iteration update" = 10 epochs x 32 steps of that size, '
        "i.e. DISC's update with n batches included. \"Networks alone\" = forward and backward of the two MLPs "
        "with a plain sum as the loss and no optimiser: the GEMM-shaped part of the step, at the rate these "
        "skinny shapes reach (well below the square 1024 x 1024 sgemm rate). \"Fresh data\" = the same step, but "
        "each step on the next minibatch of the observations of n stored batches (n x 2,048 x obs_dim floats), "
        "as training meets them, instead of one minibatch that stays in the caches.",
        "",
        *table(
            [
                "task",
                "n",
                "M",
                "FLOPs/sample",
                "ms/step",
                "GFLOP/s",
                "floor ms",
                "time/floor",
                "networks alone ms",
                "fresh data ms (time/floor)",
                "iteration update s",
                "target",
                "status",
            ],
            grad_rows,
        ),
        "DISC's own recomputation (`Trainer._prepare`) and update (`Trainer._update`, 10 x 32 gradient steps) "
        "on one thread, with the store holding L copies of one sampled batch, so that all L pass the inclusion "
        "rule and every step draws M = 64 L samples: the per-iteration cost as training meets it, index "
        "gathering, advantage normalisation and the last epoch's diagnostics included. Medians of "
        f"{update_repeats} update(s). \"Isolated step\" is the table above. The target applies here, to the "
        "trainer's update per gradient step against the floor.",
        "",
        *table(
            ["task", "L = n", "M", "prepare s", "update s", "iteration s", "ms/step", "isolated step ms",
             "floor ms", "time/floor", "target", "status"],
            trainer_rows,
        ),
        "Per-iteration cost against the action dimension D at Humanoid's observation size "
        f"({TASK_DIMS['Humanoid'][0]}): 320 x the isolated step above on M = 64 n samples, plus the recomputation "
        "over n x 2,048 stored steps (section 4's functions, one thread), with n batches stored and included; "
        f"{rounds} round(s) over all D in turn, medians over the rounds' repeats. "
        "D enters the FLOPs only through the mean head; it enters DISC's dimension-wise ratios, clipping and "
        "product as M x D elementwise work.",
        "",
        *table(
            ["n = L", "D", "FLOPs/sample", "FLOPs vs D=1", "step ms", "recompute ms", "iteration s", "vs D=1",
             "target", "status"],
            dim_rows,
        ),
        "The Humanoid n = 64 step again, with two threads and with `torch.set_float32_matmul_precision"
        '("medium")` (what `matmul_precision="medium"` sets: oneDNN multiplies in bfloat16 on CPUs with AMX; '
        "not the float32 arithmetic the target is about), against the float32 floor at one thread and at the "
        "row's thread count:",
        "",
        *table(
            ["threads", "matmul precision", "ms/step", "time / 1-thread floor", "time / floor at these threads",
             "target", "status"],
            variant_rows,
        ),
        "Per-iteration recomputation over L x 2048 stored steps (`torch.no_grad`, batch by batch as in "
        "`Trainer._prepare`: observation normalisation, mean and value forward, per-dimension log-ratios; then rho "
        "and `discrl.estimators.gae_v` over [L x 2048, 1]; the copy of the other stored fields is excluded), one "
        "thread:",
        "",
        *table(["task", "L", "steps", "ms", "us/step", "vs L=1", "target", "status"], rec_rows),
    ]
    return results, md


# ---------------------------------------------------------------------- 5. GAE-V
def section_gae_v(calls: int = 20) -> tuple[dict[str, Any], list[str]]:
    from discrl.estimators import gae_v

    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    t = 64 * N_STEPS
    rewards, values, next_values = (torch.randn(t, 1, generator=gen) for _ in range(3))
    ends = torch.rand(t, 1, generator=gen) < 1e-3
    rho = torch.rand(t, 1, generator=gen) * 2
    times = time_calls(lambda: gae_v(rewards, values, next_values, ends, rho, 0.99, 0.95), calls, warmup=2)
    med_ms = statistics.median(times) * 1e3
    results = {"steps": t, "calls": calls, "times_s": times, "median_ms": med_ms}
    md = [
        "## 5. GAE-V alone",
        "",
        f"`discrl.estimators.gae_v` on [{t:,}, 1] float32 tensors (64 x 2048 steps), median of {calls} calls, "
        "one thread.",
        "",
        *table(
            ["steps", "median ms", "target", "status"],
            [[fmt(t), f"{med_ms:.2f}", f"< {TARGET_GAE_V_MS:.0f} ms", verdict(med_ms < TARGET_GAE_V_MS)]],
        ),
    ]
    return results, md


# ---------------------------------------------------------------------- 6. evaluation overhead
EVAL_CHECKPOINTS = ("docs/results/checkpoints/ppo_Hopper-v5_s0.pt", "docs/results/checkpoints/disc_Hopper-v5_s0.pt")


def seconds_per_iteration(path: str | Path, iterations: int, overrides: dict[str, Any],
                          evaluator_niceness: int | None = None) -> float:
    """Wall time per iteration of training on from checkpoint ``path`` with ``overrides``, after one warm-up.

    ``evaluator_niceness``: start the background evaluator at this priority instead of the default.
    """
    from discrl import Trainer
    from discrl.evaluation import BackgroundEvaluator

    model = Trainer.load(path)
    try:
        model.settings = s = model.settings.replace(**overrides)
        if evaluator_niceness is not None:
            model._background = BackgroundEvaluator(model.env_id, s.eval_episodes, s.eval_max_steps,
                                                    niceness=evaluator_niceness, env_kwargs=s.env_kwargs)
        model.learn(N_STEPS, reset_num_timesteps=False)  # warm-up: envs, child process, store
        t0 = time.perf_counter()
        model.learn(N_STEPS * iterations, reset_num_timesteps=False)
        return (time.perf_counter() - t0) / iterations
    finally:
        model.close()


def section_eval(iterations: int, rounds: int = 3, threaded_rounds: int = 2) -> tuple[dict[str, Any], list[str]]:
    """The paper's protocol (10 episodes after every iteration) from a trained Hopper policy, three ways.

    The three ways alternate within each of ``rounds`` rounds; the share comes from the medians.
    """
    results: dict[str, Any] = {}
    rows = []
    modes = (("off", {"eval_interval": 0}), ("foreground", {"eval_async": False}), ("background", {"eval_async": True}))
    for path in EVAL_CHECKPOINTS:
        if not Path(path).is_file():
            continue
        walls: dict[str, list[float]] = {mode: [] for mode, _ in modes}
        for _ in range(rounds):
            for mode, overrides in modes:
                walls[mode].append(seconds_per_iteration(path, iterations, overrides))
        name = f"{Path(path).stem}"
        med = {m: statistics.median(v) for m, v in walls.items()}
        share = {m: (med[m] - med["off"]) / med[m] for m in ("foreground", "background")}
        per_round = {m: [(w - off) / w for w, off in zip(walls[m], walls["off"])] for m in share}
        results[name] = {"s_per_iteration": walls, "median": med, "eval_share": share, "share_per_round": per_round}
        for mode in ("foreground", "background"):
            rows.append([name, mode, fmt(med["off"], 2), fmt(med[mode], 2), f"{100 * share[mode]:.0f}%",
                         ", ".join(f"{100 * x:.0f}" for x in per_round[mode]), "< 25%", verdict(share[mode] < 0.25)])
    md = [
        "## 6. Evaluation under the paper's protocol",
        "",
        f"A trained Hopper-v5 policy (checkpoints from docs/results), {iterations} iterations of 2,048 steps after "
        "one warm-up iteration, evaluating 10 episodes after every iteration in the foreground "
        "(`eval_async=false`) or in a background process (`eval_async=true`, the default; a trainer that has to "
        "wait for it runs queued episodes itself). Share = the wall time evaluation adds, over the wall time per "
        f"iteration, from the medians of {rounds} alternating rounds (each round's share in its own column).",
        "",
        *(table(["checkpoint", "evaluation", "s/iteration, eval off", "s/iteration", "eval share", "per round (%)",
                 "target", "status"], rows)
          if rows else ["(no checkpoints found: run experiments/paper_runs.sh first)", ""]),
    ]
    threaded, threaded_md = eval_beside_threaded_update(iterations, rounds=threaded_rounds)
    results["threaded_update"] = threaded
    return results, md + threaded_md


THREADED_BATCHES = 48  # stored batches, all included: 3,136 samples a step, two threads
THREADED_MODES = {  # evaluation -> (eval_interval, evaluator niceness, eval_yield_threads)
    "off": (0, 19, False),
    "background, evaluator at niceness 0": (1, 0, False),
    "background (default: evaluator at niceness 19)": (1, 19, False),
    "background, eval_yield_threads": (1, 19, True),
}


def eval_beside_threaded_update(iterations: int, episodes: tuple[int, ...] = (10, 30),
                                rounds: int = 2) -> tuple[dict[str, Any], list[str]]:
    """The background evaluator beside a two-thread update (the regime of Humanoid's 16+ batches).

    The trained DISC Hopper policy with its store filled by copies of one batch and every batch
    included (``batch_eps=10``), so each gradient step has 64 x 49 samples and the update runs
    on two threads; 10 evaluation episodes (1,000 steps each, shorter than the iteration's work)
    and 30 (longer: Humanoid's late evaluations outlast sampling the same way).
    """
    from discrl import Trainer

    path = EVAL_CHECKPOINTS[-1]
    threads = min(2, os.cpu_count() or 1)
    if not Path(path).is_file() or threads < 2:
        return {}, ["(skipped: needs the DISC Hopper checkpoint and two cores)", ""]
    tmp = tempfile.TemporaryDirectory()
    filled = Path(tmp.name) / "filled.pt"
    model = Trainer.load(path)
    model.settings = model.settings.replace(batch_eps=10.0, torch_threads=threads, eval_interval=0)
    model._start_envs()
    batch = model._collect()[0]
    for _ in range(THREADED_BATCHES):
        model.store.append(batch)
    model.save(filled, include_replay=True)
    model.close()
    walls: dict[int, dict[str, list[float]]] = {n: {m: [] for m in THREADED_MODES} for n in episodes}
    try:
        for _ in range(rounds):
            for n in episodes:
                for mode, (interval, niceness, yield_threads) in THREADED_MODES.items():
                    overrides = {"eval_interval": interval, "eval_episodes": n, "eval_max_steps": 1000 * n,
                                 "eval_async": True, "eval_yield_threads": yield_threads}
                    walls[n][mode].append(seconds_per_iteration(filled, iterations, overrides,
                                                                niceness if interval else None))
    finally:
        tmp.cleanup()
    results: dict[str, Any] = {"batches": THREADED_BATCHES + 1, "threads": threads, "rounds": rounds}
    rows = []
    for n in episodes:
        med = {m: statistics.median(v) for m, v in walls[n].items()}
        off = med["off"]
        results[f"episodes_{n}"] = {"s_per_iteration": walls[n], "median": med,
                                    "eval_share": {m: (t - off) / t for m, t in med.items()}}
        for mode, t in med.items():
            share = (t - off) / t
            rows.append([n, mode, fmt(off, 2), fmt(t, 2), "—" if mode == "off" else f"{100 * share:.0f}%"])
    md = [
        "### 6b. The evaluator beside a two-thread update",
        "",
        f"The trained DISC Hopper policy with {THREADED_BATCHES} copies of one batch in its store and every batch "
        f"included (`batch_eps=10`): {64 * (THREADED_BATCHES + 1):,} samples a gradient step on {threads} threads, "
        "the regime of Humanoid runs (16 or more batches). Evaluation of 10 episodes (10,000 steps) and of 30 "
        f"(longer than the iteration's own work, as Humanoid's late evaluations are); {iterations} iterations after "
        f"one warm-up, median of {rounds} round(s). A busy evaluator at normal priority stalls the update's "
        "parallel regions; at niceness 19 it takes only the cycles the trainer leaves; `eval_yield_threads` "
        "drops the update to one thread while an evaluation runs (not bit-reproducible).",
        "",
        *table(["episodes", "evaluation", "s/iteration, eval off", "s/iteration", "eval share"], rows),
    ]
    return results, md


# ---------------------------------------------------------------------- 7. EnvPool
ENVPOOL_ENVS = (1, 8)


def section_envpool(raw: dict[str, Any], repeats: int) -> tuple[dict[str, Any], list[str]]:
    """Our sampling phase (``_collect`` of 2,048 steps) with ``sampler="envpool"`` against Gymnasium."""
    try:
        import envpool  # noqa: F401
    except ImportError:
        return {"skipped": "envpool not installed"}, ["## 7. Sampling with EnvPool", "", "Not installed.", ""]
    from discrl import PPO

    results: dict[str, Any] = {}
    rows = []
    for env_id in TRAIN_ENVS:
        configs = [("gymnasium", 1)] + [("envpool", e) for e in ENVPOOL_ENVS]
        models = {
            c: PPO(env_id, seed=0, eval_interval=0, torch_threads=1,
                   sampler=c[0], num_envs=c[1], n_steps=N_STEPS // c[1])
            for c in configs
        }
        rates: dict[tuple[str, int], list[float]] = {c: [] for c in configs}
        for model in models.values():
            model._start_envs()
            model._collect()  # warm-up
        for _ in range(repeats):  # alternate, so that load changes hit every configuration alike
            for c, model in models.items():
                t0 = time.perf_counter()
                model._collect()
                rates[c].append(N_STEPS / (time.perf_counter() - t0))
        for c, model in models.items():
            model.close()
            med = statistics.median(rates[c])
            results[f"{env_id}/{c[0]}/{c[1]}"] = {"rates": rates[c], "median_steps_per_s": med}
            raw_rate = raw[env_id]["median_steps_per_s"]
            base = statistics.median(rates[("gymnasium", 1)])
            rows.append(
                [env_id, c[0], c[1], fmt(med), f"{med / base:.2f}x", f"{med / raw_rate:.0%}", *NO_TARGET]
            )
    md = [
        "## 7. Sampling with EnvPool",
        "",
        f"The trainer's sampling phase (`PPO(env, sampler=..., num_envs=E, n_steps={N_STEPS} // E)._collect()`: "
        "policy forward, observation and reward statistics, stepping, storing) for 2,048 steps, "
        f"median of {repeats} alternating repeats. EnvPool steps its E environments in a C++ thread pool; "
        "a finished one is reset in the same step.",
        "",
        *table(["env", "sampler", "envs", "steps/s", "vs gymnasium x1", "of raw (sec. 1)", "target", "status"], rows),
    ]
    return results, md


# ---------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="1 training iteration and fewer repeats (< 3 minutes)")
    parser.add_argument("--out", default="docs", help="folder for benchmarks.md and benchmarks.json (default: docs)")
    args = parser.parse_args(argv)

    torch.set_num_threads(1)
    started = time.perf_counter()
    command = shlex.join(["python", *(sys.argv if argv is None else ["bench/speed.py", *argv])])
    date = datetime.datetime.now().astimezone().isoformat(timespec="seconds")
    info = machine_info()
    timesteps = N_STEPS * (1 if args.quick else 3)

    results: dict[str, Any] = {}
    markdown: list[str] = []

    def run(name: str, fn: Callable[[], tuple[dict[str, Any], list[str]]]) -> dict[str, Any]:
        t0 = time.perf_counter()
        res, md = fn()
        print(f"[{time.perf_counter() - started:6.1f}s] {name} done in {time.perf_counter() - t0:.1f}s", flush=True)
        results[name] = res
        markdown.extend(md)
        return res

    raw = run("raw_env", lambda: section_raw_env(3_000 if args.quick else 20_000))
    t0 = time.perf_counter()
    training = measure_training(timesteps, 1 if args.quick else 3)
    print(f"[{time.perf_counter() - started:6.1f}s] training runs done in {time.perf_counter() - t0:.1f}s", flush=True)
    sb3 = run("sb3_ppo", lambda: section_sb3(training, timesteps))
    run("discrl", lambda: section_discrl(training, timesteps, raw, sb3))
    run("update", lambda: section_update(args.quick))
    run("gae_v", section_gae_v)
    run("evaluation", lambda: section_eval(2 if args.quick else 5, 1 if args.quick else 3, 1 if args.quick else 2))
    run("envpool", lambda: section_envpool(raw, 3 if args.quick else 7))

    info["load_average_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    total = time.perf_counter() - started
    header = [
        "# Speed benchmarks",
        "",
        f"- date: {date}",
        f"- command: `{command}`" + (" (quick mode: 1 iteration, fewer repeats)" if args.quick else ""),
        f"- machine: {info['platform']}, {info['cpu']}, os.cpu_count() = {info['cpu_count']}, Python {info['python']}",
        f"- versions: torch {info['torch']}, numpy {info['numpy']}, gymnasium {info['gymnasium']}, "
        f"mujoco {info['mujoco']}, stable-baselines3 {info['stable_baselines3']}, envpool {info['envpool']}, "
        f"discrl {info['discrl']}"
        + (f" (commit {info['git_commit']})" if info["git_commit"] else ""),
        "- torch threads: 1 (`torch.set_num_threads(1)`) unless a section says otherwise",
        "- load average (1, 5, 15 min) at start / end: "
        + (
            f"{', '.join(f'{x:.2f}' for x in info['load_average_start'])} / "
            f"{', '.join(f'{x:.2f}' for x in info['load_average_end'])}"
            if info["load_average_start"] is not None
            else "unavailable"
        ),
        f"- total benchmark time: {total:.0f} s",
        "",
        'Timings use `time.perf_counter`; "median" is over repeats within this one process. Every row states its '
        "target and whether it is met; rows without a target are reference figures.",
        "",
    ]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "benchmarks.md").write_text("\n".join(header + markdown).rstrip() + "\n")
    payload = {
        "date": date,
        "command": command,
        "quick": args.quick,
        "timesteps": timesteps,
        "machine": info,
        "total_s": total,
        **results,
    }
    (out / "benchmarks.json").write_text(json.dumps(jsonable(payload), indent=1) + "\n")
    print(f"wrote {out / 'benchmarks.md'} and {out / 'benchmarks.json'} in {total:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
