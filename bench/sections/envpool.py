"""Section 7: the sampling phase (``discrl.training.rollout.collect``) with the optional EnvPool sampler
against Gymnasium."""

from __future__ import annotations

import statistics
import time
from typing import Any

from bench.harness import N_STEPS, NO_TARGET, Section, fmt, table
from bench.sections.sb3 import TRAIN_ENVS
from bench.workload import sample
from discrl import PPO

ENVPOOL_ENVS = (1, 8)


def collect_rates(env_id: str, repeats: int) -> dict[tuple[str, int], list[float]]:
    """Steps/s of ``collect`` per (sampler, envs), 2,048 steps a call, the configurations alternating."""
    configs = [("gymnasium", 1)] + [("envpool", e) for e in ENVPOOL_ENVS]
    models = {c: PPO(env_id, seed=0, eval_interval=0, torch_threads=1, sampler=c[0], num_envs=c[1],
                     n_steps=N_STEPS // c[1]) for c in configs}
    rates: dict[tuple[str, int], list[float]] = {c: [] for c in configs}
    try:
        for model in models.values():
            sample(model)  # warm-up: starts the environments
        for _ in range(repeats):  # alternate, so that load changes hit every configuration alike
            for c, model in models.items():
                t0 = time.perf_counter()
                sample(model)
                rates[c].append(N_STEPS / (time.perf_counter() - t0))
    finally:
        for model in models.values():
            model.close()
    return rates


def section_envpool(raw: dict[str, Any], repeats: int) -> Section:
    """Our sampling phase (``collect`` of 2,048 steps) with ``sampler="envpool"`` against Gymnasium."""
    try:
        import envpool  # noqa: F401
    except ImportError:
        return {"skipped": "envpool not installed"}, ["## 7. Sampling with EnvPool", "", "Not installed.", ""]
    results: dict[str, Any] = {}
    rows = []
    for env_id in TRAIN_ENVS:
        rates = collect_rates(env_id, repeats)
        base = statistics.median(rates[("gymnasium", 1)])
        raw_rate = raw[env_id]["median_steps_per_s"]
        for (sampler, envs), r in rates.items():
            med = statistics.median(r)
            results[f"{env_id}/{sampler}/{envs}"] = {"rates": r, "median_steps_per_s": med}
            rows.append([env_id, sampler, envs, fmt(med), f"{med / base:.2f}x", f"{med / raw_rate:.0%}", *NO_TARGET])
    md = [
        "## 7. Sampling with EnvPool",
        "",
        "The trainer's sampling phase (`discrl.training.rollout.collect` with the policy, statistics and generator of "
        f"`PPO(env, sampler=..., num_envs=E, n_steps={N_STEPS} // E)`: policy forward, observation and reward "
        f"statistics, stepping, storing) for 2,048 steps, median of {repeats} alternating repeats. EnvPool steps "
        "its E environments in a C++ thread pool; a finished one is reset in the same step.",
        "",
        *table(["env", "sampler", "envs", "steps/s", "vs gymnasium x1", "of raw (sec. 1)", "target", "status"], rows),
    ]
    return results, md
