"""Section 5: ``discrl.math.estimators.gae_v`` alone over a full store of 64 x 2048 steps."""

from __future__ import annotations

import statistics

import torch

from bench.harness import N_STEPS, Section, fmt, table, time_calls, verdict
from discrl.math.estimators import gae_v

TARGET_GAE_V_MS = 20.0


def section_gae_v(calls: int = 20) -> Section:
    """The estimator on random ``[T, 1]`` inputs: it runs once per iteration over the whole store."""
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
        f"`discrl.math.estimators.gae_v` on [{t:,}, 1] float32 tensors (64 x 2048 steps), median of {calls} calls, "
        "one thread.",
        "",
        *table(
            ["steps", "median ms", "target", "status"],
            [[fmt(t), f"{med_ms:.2f}", f"< {TARGET_GAE_V_MS:.0f} ms", verdict(med_ms < TARGET_GAE_V_MS)]],
        ),
    ]
    return results, md
