"""DISC's recomputation and update on a GPU against the CPU, in one process.

    python -m bench.gpu [--device cuda] [--env Humanoid-v5] [--batches 1 8 28 64] [--out docs]

writes ``OUT/gpu.md`` and ``OUT/gpu.json``. For each L in ``--batches`` two DISC workloads
(``bench.workload``), one on the CPU and one on ``--device``, hold L copies of the same sampled
batch (all pass the inclusion rule, so every gradient step draws 64 L samples, as in
``bench.speed`` section 4) and the same weights. It times ``discrl.training.prepare.prepare`` and
``discrl.training.update.update`` (10 epochs x 32 gradient steps) on each, synchronising the device around
every timed call, and checks that the two devices compute the same thing: the recomputed
advantages and value targets, and the weights after one epoch of gradient steps
(``discrl.training.update.loss``, backward, Adam) on the same minibatch indices. Then ``learn()`` for a few
iterations on each device gives steps/s end to end with the phase split (sampling always runs on
the CPU).

``--device cpu`` runs the same code with two CPU workloads (the test suite's smoke run). On the
workplace's GPU machine, which has torch but neither Gymnasium nor MuJoCo, first fetch their wheels
here with ``bench/gpu_wheels.sh``, then run there (``carry: [".whl"]``)::

    python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl && \\
    PYTHONPATH=/tmp/site:src python3 -m bench.gpu --out $OUT
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch

from bench.harness import N_STEPS, command_line, now, time_calls
from bench.sections.training import discrl_run
from bench.workload import Workload, fill, sample
from discrl import DISC
from discrl.training.update import minibatch_indices


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn: Callable[[], Any], device: torch.device, repeats: int) -> list[float]:
    """``time_calls`` with the device drained after each call (so also before the next)."""
    return time_calls(lambda: (fn(), synchronize(device)), repeats, warmup=1)


@contextmanager
def twin_workloads(env_id: str, device: str, batches: int, threads: int) -> Iterator[tuple[Workload, Workload]]:
    """A CPU workload and a ``device`` one with the same weights, statistics and L stored copies of one batch."""
    cpu = DISC(env_id, seed=0, eval_interval=0, torch_threads=threads)
    other = DISC(env_id, seed=0, eval_interval=0, torch_threads=threads, device=device)
    try:
        batch = sample(cpu)
        other.policy.load_state_dict(cpu.policy.state_dict())
        other.obs_norm.load_state_dict(cpu.obs_norm.state_dict())
        other.reward_scaler.load_state_dict(cpu.reward_scaler.state_dict())
        fill(cpu.store, batch, batches)
        fill(other.store, batch.to(other.device), batches)
        yield Workload.of(cpu), Workload.of(other)
    finally:
        cpu.close()
        other.close()


def max_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.detach().double() - b.detach().double().cpu()).abs().max())


def parity(cpu: Workload, other: Workload) -> dict[str, float]:
    """Largest differences between the devices: recomputation, and weights after one epoch on the same minibatches."""
    other.policy.load_state_dict(cpu.policy.state_dict())
    other.optimizer.load_state_dict(cpu.optimizer.state_dict())
    p_cpu, p_other = cpu.prepare(), other.prepare()
    out = {name: max_difference(p_cpu.samples.column(name), p_other.samples.column(name))
           for name in ("values", "advantages", "targets")}
    out["batches_used"] = float(p_cpu.batches_used == p_other.batches_used)
    before = [w.detach().clone() for w in cpu.policy.parameters()]
    indices = minibatch_indices(cpu.settings, p_cpu, cpu.device)  # one epoch, the same on both devices
    for w, p, device in ((cpu, p_cpu, cpu.device), (other, p_other, other.device)):
        for rows in indices:
            w.step(p.samples.gather(rows.to(device)), p.use_current)
    out["weights_after_epoch"] = max(
        max_difference(a, b) for a, b in zip(cpu.policy.parameters(), other.policy.parameters()))
    out["weights_moved"] = max(max_difference(a, b) for a, b in zip(cpu.policy.parameters(), before))
    return out


def iteration_times(env_id: str, device: str, batches: int, threads: int, repeats: int) -> dict[str, Any]:
    """Seconds per ``prepare`` and per ``update`` on either device, and their parity."""
    with twin_workloads(env_id, device, batches, threads) as (cpu, other):
        result: dict[str, Any] = {"batches": batches, "parity": parity(cpu, other)}
        for name, w in (("cpu", cpu), ("device", other)):
            prepared = w.prepare()
            result[name] = {
                "samples_per_step": w.settings.minibatch_size * prepared.batches_used,
                "prepare_s": statistics.median(timed(w.prepare, w.device, repeats)),
                "update_s": statistics.median(timed(lambda w=w, p=prepared: w.update(p), w.device, repeats)),
            }
            steps = w.settings.epochs * w.settings.grad_steps
            result[name]["step_ms"] = result[name]["update_s"] / steps * 1e3
    return result


def report(results: dict[str, Any], device: str) -> list[str]:
    info = results["machine"]
    md = [
        "# DISC on a GPU against the CPU",
        "",
        f"- date: {info['date']}",
        f"- command: `{info['command']}`",
        f"- machine: {info['platform']}, {info['cpu_count']} CPU threads for torch, device: {info['device_name']}",
        f"- versions: torch {info['torch']}, Python {info['python']}",
        "",
        f"`{results['env']}`, the store holding L copies of one batch (64 L samples per gradient step); medians of "
        f"{results['repeats']} timed call(s) after a warm-up. \"ratio\" = {device} time / CPU time. Parity: the "
        "largest absolute difference between the devices in the recomputed values, advantages and targets, and "
        "in any weight after one epoch (32 steps) on the same minibatches, both from the same weights (\"moved\": how "
        "far that epoch moved the CPU's weights, the scale to read the difference against).",
        "",
        f"| L | samples/step | CPU prepare s | {device} prepare s | CPU update s | {device} update s | CPU ms/step | "
        f"{device} ms/step | update ratio | max diff advantages | max diff weights | weights moved |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results["iterations"]:
        c, g, par = r["cpu"], r["device"], r["parity"]
        md.append(
            f"| {r['batches']} | {c['samples_per_step']:,} | {c['prepare_s']:.3f} | {g['prepare_s']:.3f} | "
            f"{c['update_s']:.2f} | {g['update_s']:.2f} | {c['step_ms']:.2f} | {g['step_ms']:.2f} | "
            f"{g['update_s'] / c['update_s']:.2f}x | {par['advantages']:.1e} | {par['weights_after_epoch']:.1e} | "
            f"{par['weights_moved']:.1e} |"
        )
    md += ["", "End to end, `DISC(env, device=...).learn()`, evaluation off (sampling on the CPU either way):", "",
           "| device | steps/s | sample s | prepare s | update s | batches used |", "|---|---|---|---|---|---|"]
    for name, r in results["end_to_end"].items():
        ph = r["phase_s"]
        label = "CPU" if name == "cpu" else device
        md.append(f"| {label} | {r['steps_per_s']:,.0f} | {ph['time_sample']:.2f} | {ph['time_prepare']:.2f} | "
                  f"{ph['time_update']:.2f} | {', '.join(map(str, r['batches_used']))} |")
    return md + [""]


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m bench.gpu", description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda", help="the device to time against the CPU (default: cuda)")
    parser.add_argument("--env", default="Humanoid-v5")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8, 28, 64], help="stored batches L")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per figure (default: 3)")
    parser.add_argument("--iterations", type=int, default=3, help="timed learn() iterations (default: 3)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads on the CPU (default 0: all cores)")
    parser.add_argument("--out", default="docs", help="folder for gpu.md and gpu.json (default: docs)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("CUDA is not available here: nothing to time (use --device cpu for a smoke run)", file=sys.stderr)
        return 2
    results: dict[str, Any] = {
        "env": args.env,
        "repeats": args.repeats,
        "machine": {
            "date": now(),
            "command": command_line("bench.gpu", argv),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cpu_count": args.threads or torch.get_num_threads(),
            "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        },
        "iterations": [],
        "end_to_end": {},
    }
    for batches in args.batches:
        results["iterations"].append(iteration_times(args.env, args.device, batches, args.threads, args.repeats))
        print(json.dumps(results["iterations"][-1]), flush=True)
    for name, dev in (("cpu", "cpu"), ("device", args.device)):
        results["end_to_end"][name] = discrl_run(DISC, args.env, args.iterations * N_STEPS, args.threads, dev)
        print(name, json.dumps(results["end_to_end"][name]), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "gpu.json").write_text(json.dumps(results, indent=1))
    (out / "gpu.md").write_text("\n".join(report(results, args.device)))
    print(f"wrote {out / 'gpu.md'} and {out / 'gpu.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
