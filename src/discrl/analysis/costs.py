"""What each run cost (its wall time, steps per second) and the machine it ran on, named by what it is.

A run folder's config.json records its platform string (``versions.platform``) and, from a later
discrl on, its torch kernels (``versions.cpu_capability``) and CPU maker (``versions.cpu_vendor``;
the checkpoints record both). A committed table, ``machines.toml`` beside the runs' notes, names
the machine behind each platform string (its maker and model family, cores, and the kernels for the
runs that did not record them); what a run recorded itself wins over the table.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import tomllib

from discrl.analysis.runs import read_metrics, run_label, run_seed
from discrl.training.run_folder import RunPaths

__all__ = ["machine_of", "read_machines", "costs_markdown"]

VENDORS = {"AuthenticAMD": "AMD", "GenuineIntel": "Intel"}


def read_machines(path: Path | None) -> dict[str, dict]:
    """``machines.toml``'s ``[platforms."..."]`` tables by platform string; empty without the file."""
    if path is None or not path.is_file():
        return {}
    return tomllib.loads(path.read_text()).get("platforms", {})


def machine_of(run: Path, machines: dict[str, dict]) -> str:
    """``2-core AMD EPYC VM, AVX2 torch kernels``: the run's own record first, ``machines`` for the rest."""
    versions = json.loads(RunPaths(run).config.read_text()).get("versions", {})
    platform = versions.get("platform", "")
    known = machines.get(platform, {})
    vendor = known.get("vendor") or VENDORS.get(versions.get("cpu_vendor", ""), versions.get("cpu_vendor"))
    kernels = versions.get("cpu_capability") or known.get("kernels")
    cores = f"{known['cores']}-core " if "cores" in known else ""
    name = f"{cores}{vendor} VM" if vendor else f"platform {platform or 'not recorded'}"
    note = f" ({known['note']})" if known.get("note") else ""
    return f"{name}{note}, {kernels + ' torch kernels' if kernels else 'torch kernels not recorded'}"


def _eval_every(run: Path) -> int:
    return int(json.loads(RunPaths(run).config.read_text())["settings"].get("eval_interval", 1))


def costs_markdown(groups: dict[tuple[str, str], list[Path]], machines: dict[str, dict]) -> str:
    """A row per run of ``groups``: its steps and wall-clock hours at its metrics.csv's last row (the clock
    goes on over a resume), steps per second, evaluation cadence and machine."""
    runs = sorted({r for members in groups.values() for r in members})
    root = Path(os.path.commonpath([r.resolve() for r in runs])) if len(runs) > 1 else runs[0].resolve().parent
    label_of = {r: label for (_, label), members in groups.items() for r in members}
    lines = ["| run folder | task | row | seed | steps | wall time (h) | steps/s | evaluated every | machine |",
             "|---|---|---|---|---|---|---|---|---|"]
    order = sorted(runs, key=lambda r: (run_label(r)[0], label_of[r], run_seed(r)))
    for run in order:
        at, clock = read_metrics(run, "wall_time")
        steps, seconds = (float(at[-1]), float(clock[-1])) if len(at) else (0.0, 0.0)
        rate = f"{steps / seconds:,.0f}" if seconds > 0 else "—"
        hours = f"{seconds / 3600:.1f}" if seconds > 0 else "—"
        every = _eval_every(run)
        lines.append(f"| {run.resolve().relative_to(root)} | {run_label(run)[0]} | {label_of[run]} | {run_seed(run)} | "
                     f"{steps:,.0f} | {hours} | {rate} | {'iteration' if every == 1 else f'{every} iterations'} | "
                     f"{machine_of(run, machines)} |")
    return "\n".join(lines)
