"""How many torch threads each phase uses, and the matmul precision of the recomputation and the update.

Small minibatches run fastest on one thread (threading overhead exceeds the work); from about
1,024 samples a step every core pays, so ``torch_threads=0`` switches per iteration, by the
minibatch size that the inclusion rule gave (docs/performance.md has the measurements).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = [
    "usable_cores", "available_threads", "update_thread_count", "set_threads", "matmul_precision",
    "AUTO_THREADS_MIN_SAMPLES"]

AUTO_THREADS_MIN_SAMPLES = 1024  # minibatch size from which the update uses every torch thread


def available_threads() -> int:
    """Threads for ``torch_threads=0``: ``OMP_NUM_THREADS`` if set, else the cores this process may use."""
    env = os.environ.get("OMP_NUM_THREADS", "")
    if env.isdigit() and int(env) > 0:
        return int(env)
    return usable_cores()


def usable_cores() -> int:
    """The cores this process may use (its CPU affinity where the platform has one)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def update_thread_count(torch_threads: int, max_threads: int, samples_per_step: int) -> int:
    """The update's threads: ``max_threads``, or one under ``AUTO_THREADS_MIN_SAMPLES`` when automatic (0)."""
    auto = torch_threads == 0 and samples_per_step < AUTO_THREADS_MIN_SAMPLES
    return 1 if auto else max_threads


def set_threads(wanted: int) -> None:
    """``torch.set_num_threads`` only when the count changes (the call itself is not free)."""
    if wanted != torch.get_num_threads():
        torch.set_num_threads(wanted)


@contextmanager
def matmul_precision(precision: str) -> Iterator[None]:
    """``torch.set_float32_matmul_precision`` for a block, restored after (it is process-wide)."""
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(previous)


def cpu_vendor() -> str | None:
    """The CPU's maker as Linux names it (``GenuineIntel``, ``AuthenticAMD``), ``None`` where unknown. With the
    same torch kernels, Intel and AMD CPUs still give other numbers (the math libraries pick their code paths by
    maker), so a run repeats exactly only on both alike."""
    try:
        with open("/proc/cpuinfo") as f:
            return next((line.split(":", 1)[1].strip() for line in f if line.startswith("vendor_id")), None)
    except OSError:
        return None
