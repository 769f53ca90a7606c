"""Section 4's gradient step alone, against the machine's sgemm rate (the floor of its arithmetic).

The step is ``bench.workload.Workload.step`` (``discrl.training.update.loss``, backward, the trainer's fused
Adam) on a minibatch of a real ``Prepared`` table, gathered once by ``PackedColumns.gather``, so
that it stays in the caches: the arithmetic without the update's index draws and diagnostics.
Two variants isolate parts of it: the networks alone (the GEMM-shaped part) and the step with a
fresh gather each time (the minibatch from memory, as training meets it).
"""

from __future__ import annotations

import itertools
import statistics
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from bench.harness import time_calls
from bench.workload import Workload, prepared
from discrl.common.threads import matmul_precision, set_threads
from discrl.math.policy import ActorCritic
from discrl.training.prepare import Prepared
from discrl.training.update import minibatch_indices

TASK_DIMS = {"Hopper": (11, 3), "Humanoid": (348, 17)}  # (obs_dim, act_dim)
BATCHES = (1, 8, 64)  # n (grad step on 64 * n samples) and L (stored batches)
GRAD_STEPS_PER_ITERATION = 10 * 32  # epochs x grad_steps, our defaults
SGEMM_SIZE = 1024
VARIANTS = ((1, "highest"), (2, "highest"), (1, "medium"), (2, "medium"))  # (threads, matmul precision)


def mlp_macs(in_dim: int, out_dim: int, hidden: int = 64, layers: int = 2) -> int:
    dims = [in_dim] + [hidden] * layers + [out_dim]
    return sum(a * b for a, b in zip(dims[:-1], dims[1:]))


def flops_per_sample(obs_dim: int, act_dim: int) -> int:
    """Forward + backward (= 3 x forward, 2 FLOPs per multiply-add) of the mean and value MLPs."""
    return 3 * 2 * (mlp_macs(obs_dim, act_dim) + mlp_macs(obs_dim, 1))


def sgemm_rate(threads: int, size: int, repeats: int) -> dict[str, Any]:
    """The machine's float32 matmul rate on square matrices: the floor the update's arithmetic is judged by.

    Not discrl code, and not a copy of any: the one machine figure the floor target needs.
    """
    torch.set_num_threads(threads)
    a, b = torch.randn(size, size), torch.randn(size, size)
    times = time_calls(lambda: a @ b, repeats, warmup=2)
    torch.set_num_threads(1)
    med = statistics.median(times)
    return {"threads": threads, "size": size, "times_s": times, "median_s": med, "gflops": 2 * size**3 / med / 1e9}


def fixed_minibatch(w: Workload, p: Prepared) -> dict[str, Tensor]:
    """The first minibatch of one epoch's draw (``minibatch_indices``), gathered once.

    The gather's buffer is reused by the next gather of as many rows, so time this first.
    """
    return p.samples.gather(minibatch_indices(w.settings, p, w.device)[0])


def networks_only(policy: ActorCritic, obs: Tensor) -> Callable[[], None]:
    """Forward and backward of both MLPs alone (their outputs' sum as the loss, no optimiser).

    Isolates the GEMM-shaped part of the step from the loss's elementwise work and Adam.
    """
    def run() -> None:
        policy.zero_grad(set_to_none=True)
        (policy.mean(obs).sum() + policy.value(obs).sum()).backward()

    return run


def fresh_step(w: Workload, p: Prepared) -> Callable[[], None]:
    """The step on a newly gathered minibatch each call, from one epoch of ``minibatch_indices`` rows.

    Isolates what reading the minibatch out of the whole table (n stored batches) adds to the step.
    """
    draws = itertools.cycle(minibatch_indices(w.settings, p, w.device))

    def run() -> None:
        w.step(p.samples.gather(next(draws)), p.use_current)

    return run


def isolated_step(env_id: str, copies: int, repeats: int) -> dict[str, Any]:
    """DISC's step on M = 64 ``copies`` samples of ``env_id``: cached, networks alone, freshly gathered."""
    with prepared(env_id, copies) as (w, p):
        mb = fixed_minibatch(w, p)
        times = time_calls(lambda: w.step(mb, p.use_current), repeats, warmup=3)
        nets = time_calls(networks_only(w.policy, mb["obs"]), repeats, warmup=3)
        fresh = time_calls(fresh_step(w, p), repeats, warmup=3)
        return {"samples": len(mb["obs"]), "times_s": times, "median_s": statistics.median(times),
                "networks_only_s": statistics.median(nets), "fresh_data_s": statistics.median(fresh)}


def step_variants(env_id: str, copies: int, repeats: int) -> dict[str, dict[str, Any]]:
    """The cached step under each of ``VARIANTS``: torch threads and ``discrl.common.threads.matmul_precision``."""
    out = {}
    with prepared(env_id, copies) as (w, p):
        mb = fixed_minibatch(w, p)
        for threads, precision in VARIANTS:
            with matmul_precision(precision):
                set_threads(threads)
                try:
                    times = time_calls(lambda: w.step(mb, p.use_current), repeats, warmup=3)
                finally:
                    set_threads(1)
            out[f"{threads}/{precision}"] = {"times_s": times, "median_s": statistics.median(times)}
    return out
