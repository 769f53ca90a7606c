"""Section 1: the raw environment step rate with random actions, the ceiling for sampling.

Gymnasium alone, no discrl code: what the sampling phase (section 3) is measured against.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import gymnasium as gym

from bench.harness import NO_TARGET, Section, fmt, table

RAW_ENVS = ("Hopper-v5", "Ant-v5", "Humanoid-v5")


def step_rates(env_id: str, steps: int, repeats: int) -> list[float]:
    """Steps per second of ``gymnasium.make(env_id)`` with ``action_space.sample()``, reset on done."""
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
    return rates


def section_raw_env(steps: int, repeats: int = 3) -> Section:
    """Random actions, reset on done: steps per second, median of ``repeats``."""
    results: dict[str, Any] = {}
    rows = []
    for env_id in RAW_ENVS:
        rates = step_rates(env_id, steps, repeats)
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
