"""What every benchmark shares: timing, medians, Markdown tables, the machine, the report files.

Timings use ``time.perf_counter``, after untimed warm-up calls, and are summarised by medians,
which one slow repeat on a shared machine does not move. A report names its date, its machine and
the exact command that made it, so that figures from different runs can be told apart.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

N_STEPS = 2048  # steps per iteration, ours (the default n_steps) and SB3's
NO_TARGET = ("—", "no target")
REPO = Path(__file__).resolve().parents[1]

Section = tuple[dict[str, Any], list[str]]  # a section's raw figures (JSON) and its Markdown lines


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


def median_run(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the median wall time (its phases stay consistent with its wall time)."""
    return sorted(runs, key=lambda r: r["wall_s"])[len(runs) // 2]


def table(headers: list[str], rows: list[list[Any]]) -> list[str]:
    """A Markdown table, with a blank line after it."""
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


def now() -> str:
    """The local date and time, to the second, with its UTC offset."""
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def command_line(module: str, argv: list[str] | None) -> str:
    """The command that ran ``module``: ``python -m MODULE ARGS`` (``argv`` None: this process's arguments)."""
    return shlex.join(["python", "-m", module, *(sys.argv[1:] if argv is None else argv)])


def load_average() -> list[float] | None:
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


def _version(module: str) -> str | None:
    try:
        return __import__(module).__version__
    except ImportError:
        return None


def _cpu_name() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        return names[0] if names else cpu
    except OSError:
        return cpu


def git_commit(cwd: Path = REPO) -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
                             cwd=cwd)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip()


def machine_info() -> dict[str, Any]:
    """The machine, the library versions and the commit, for a report's header."""
    import gymnasium

    import discrl

    return {
        "platform": platform.platform(),
        "cpu": _cpu_name(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": _version("mujoco"),
        "envpool": _version("envpool"),
        "stable_baselines3": _version("stable_baselines3"),
        "discrl": discrl.__version__,
        "git_commit": git_commit(),
        "load_average_start": load_average(),
    }


def machine_line(info: dict[str, Any]) -> str:
    return f"{info['platform']}, {info['cpu']}, os.cpu_count() = {info['cpu_count']}, Python {info['python']}"


def write_report(out: Path, stem: str, markdown: list[str], payload: dict[str, Any]) -> tuple[Path, Path]:
    """``OUT/STEM.md`` and ``OUT/STEM.json`` (the figures as plain JSON)."""
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / f"{stem}.md", out / f"{stem}.json"
    md.write_text("\n".join(markdown).rstrip() + "\n")
    js.write_text(json.dumps(jsonable(payload), indent=1) + "\n")
    return md, js
