"""The networks' compute precision: bfloat16 autocast for the recomputation and the update, and whether the
machine multiplies bfloat16 natively.

``networks(precision, device)`` is the block around a forward pass of the policy or value network: with
``"bf16"`` it is ``torch.autocast(device.type, torch.bfloat16)``, so the linear layers (and their backward)
run in bfloat16; with ``"fp32"`` it does nothing. Callers cast the network's output to float32 right after
the block, so log-probabilities, ratios, losses and the optimiser's state stay float32.

On a CPU without native bfloat16 (AVX512_BF16 on AMD Zen 4 and later and Intel Cooper Lake; AMX on
Intel Sapphire Rapids and later; BF16 on Arm v8.6) the products are emulated and slower than float32
(docs/performance.md has the measurements), so ``bf16_warning`` says so.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable
from typing import Any

import torch

__all__ = ["networks", "to_float32", "cpu_flags", "native_bf16_cpu", "bf16_warning", "BF16_CPU_FLAGS",
           "EMULATED_SLOWDOWN"]

BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16", "bf16")  # x86 (/proc/cpuinfo flags) and Arm (its Features)
EMULATED_SLOWDOWN = "3.7x"  # the DISC step's time against float32 without native bfloat16 (docs/performance.md)


def networks(precision: str, device: torch.device) -> contextlib.AbstractContextManager[Any]:
    """The block for a network's forward pass: bfloat16 autocast on ``device``'s type, or nothing for fp32."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def to_float32(x: torch.Tensor) -> torch.Tensor:
    """A network's output as float32 (itself, not a copy, when it already is)."""
    return x.float()


def cpu_flags(path: str = "/proc/cpuinfo") -> frozenset[str] | None:
    """The CPU's feature flags as Linux lists them (x86 ``flags``, Arm ``Features``); ``None`` where unknown."""
    try:
        with open(path) as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("flags", "Features"):
                    return frozenset(value.split())
    except OSError:
        return None
    return None


def native_bf16_cpu(flags: Iterable[str] | None) -> bool | None:
    """Whether a CPU with these flags multiplies bfloat16 natively; ``None`` where the flags are unknown."""
    return None if flags is None else any(f in set(flags) for f in BF16_CPU_FLAGS)


def bf16_warning(precision: str, device: torch.device, flags: Iterable[str] | None = None) -> str | None:
    """Why ``precision="bf16"`` would be slow on ``device`` (a line to warn with), ``None`` when it is not."""
    if precision != "bf16":
        return None
    if device.type == "cuda":
        if torch.cuda.is_available() and not torch.cuda.is_bf16_supported():
            return "precision=bf16: this GPU has no native bfloat16; its products are emulated, slower than fp32"
        return None
    native = native_bf16_cpu(cpu_flags() if flags is None else flags)
    capability = torch.backends.cpu.get_cpu_capability()
    if native is None:
        return (f"precision=bf16: cannot read this CPU's flags (torch's kernels: {capability}); without "
                f"avx512_bf16 or amx_bf16 bfloat16 is emulated, about {EMULATED_SLOWDOWN} slower than fp32")
    if not native:
        return (f"precision=bf16: this CPU has no native bfloat16 (no avx512_bf16 or amx_bf16 flag; torch's kernels: "
                f"{capability}): emulated, the update measured {EMULATED_SLOWDOWN} slower than fp32; use fp32")
    return None
