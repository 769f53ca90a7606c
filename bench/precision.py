"""The networks' precision: fp32, ``matmul_precision=medium`` and ``precision=bf16``, side by side in one process.

    python -m bench.precision [--envs Hopper-v5 Humanoid-v5] [--algos disc ppo] [--repeats 3] [--steps 60]
                              [--steps-only] [--out docs]

For each task and algorithm one trainer (seed 0, one torch thread, no evaluation) samples a batch; DISC's
store then holds a late iteration's: 64 batches, of which ``INCLUDED`` pass the inclusion rule (copies of the
batch) and the rest fail it (copies whose behaviour mean is shifted), so each step draws 64 x 32 = 2,048
samples. The variants share that trainer, its store and its networks, and take turns within each round:

- the update step: ``discrl.training.update.step`` (the two networks forward and backward, the loss, Adam)
  on ``--steps`` minibatches drawn and gathered as the update draws them, the median per step;
- the iteration: ``collect`` of 2,048 new steps, ``prepare`` over the store and ``update`` (epochs x grad_steps
  steps), the median over ``--repeats`` rounds, with its split.

Writes OUT/precision.md and OUT/precision.json (again after each task and algorithm). ``--steps-only`` times
the step alone (for runs under ``ATEN_CPU_CAPABILITY``/``ONEDNN_MAX_CPU_ISA`` that emulate a CPU without native
bfloat16); ``--checkpoints PATH ...`` measures instead what bfloat16's rounding alone does to trained policies'
ratios (``rounding``), one JSON line each.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch

from bench.harness import command_line, fmt, machine_info, machine_line, now, table, write_report
from bench.workload import Workload, sample
from discrl import DISC, PPO, Trainer
from discrl.common.precision import cpu_flags, native_bf16_cpu, networks, to_float32
from discrl.math.objectives import dim_inclusion_stat, gaussian_log_prob_per_dim, is_loss
from discrl.training.update import minibatch_indices

VARIANTS = {"fp32": {}, "medium": {"matmul_precision": "medium"}, "bf16": {"precision": "bf16"}}
INCLUDED = 32  # of DISC's 64 stored batches, the current one among them: 2,048 samples a step
FP32_HUMANOID_HOURS = 9.0  # a 10M-step Humanoid-v5 DISC run alone on the 2-core machine, fp32 (the campaign's)


def late_store(model: Trainer) -> None:
    """A late DISC iteration's store: ``INCLUDED`` copies of one sampled batch that pass the inclusion rule and
    copies with the behaviour mean shifted by 1 that fail it, up to ``replay_batches``."""
    batch = sample(model)
    stale = dataclasses.replace(batch, mu_mean=batch.mu_mean + 1.0)
    if model.settings.replay_batches > 1:
        for _ in range(model.settings.replay_batches - INCLUDED):
            model.store.append(stale)
        for _ in range(INCLUDED - 1):
            model.store.append(batch)
    model.store.append(batch)


class Snapshot:
    """The networks, Adam and the observation statistics as they were, put back before each timing, so that
    every variant and round sees the same inclusion (training on would move the policy off the stored batches)."""

    def __init__(self, model: Trainer) -> None:
        self.model = model
        self.saved = copy.deepcopy((model.policy.state_dict(), model.optimizer.state_dict(), model.obs_norm.__dict__))

    def restore(self) -> None:
        policy, optimizer, obs_norm = copy.deepcopy(self.saved)
        self.model.policy.load_state_dict(policy)
        self.model.optimizer.load_state_dict(optimizer)
        self.model.obs_norm.__dict__.update(obs_norm)


def clock() -> tuple[float, float]:
    """Wall and CPU seconds (this process's, all its threads): the CPU time is what other processes on a shared
    machine move least, so the ratios are taken of it."""
    return time.perf_counter(), time.process_time()


def time_steps(w: Workload, steps: int) -> dict[str, float]:
    """Median wall and CPU seconds of ``steps`` update steps, each on a new minibatch drawn and gathered as
    ``update`` does."""
    p = w.prepare()
    rows: list[torch.Tensor] = []
    while len(rows) < steps + 5:
        rows += minibatch_indices(w.settings, p, w.device)
    wall, cpu = [], []
    for i, r in enumerate(rows):
        mb = p.samples.gather(r)
        t0 = clock()
        w.step(mb, p.use_current)
        t1 = clock()
        if i >= 5:  # the first few warm the caches and oneDNN's kernels
            wall.append(t1[0] - t0[0])
            cpu.append(t1[1] - t0[1])
    return {"wall": statistics.median(wall), "cpu": statistics.median(cpu)}


def time_iteration(model: Trainer, w: Workload) -> dict[str, float]:
    """One iteration's phases in CPU seconds: 2,048 new steps sampled (not stored: the store stays the same),
    the recomputation over the store and the epochs of gradient steps; and its wall seconds."""
    t0 = clock()
    sample(model)
    t1 = clock()
    p = w.prepare()
    t2 = clock()
    w.update(p)
    t3 = clock()
    return {"sample": t1[1] - t0[1], "prepare": t2[1] - t1[1], "update": t3[1] - t2[1], "iteration": t3[1] - t0[1],
            "wall": t3[0] - t0[0], "batches_used": p.batches_used}


def measure(algo: str, env_id: str, repeats: int, steps: int, steps_only: bool) -> dict[str, Any]:
    """Each variant's step time and (unless ``steps_only``) iterations, taking turns on one trainer."""
    cls = DISC if algo == "disc" else PPO
    model = cls(env_id, seed=0, eval_interval=0, torch_threads=1)
    try:
        late_store(model)
        base = Workload.of(model)
        snapshot = Snapshot(model)
        works = {name: dataclasses.replace(base, settings=model.settings.replace(**v)) for name, v in VARIANTS.items()}
        for w in works.values():  # warm-up: one untimed step run and iteration each
            time_steps(w, 5)
        step_s: dict[str, list[dict[str, float]]] = {name: [] for name in works}
        iters: dict[str, list[dict[str, float]]] = {name: [] for name in works}
        for r in range(repeats):
            order = list(works) if r % 2 == 0 else list(works)[::-1]
            for name in order:
                snapshot.restore()
                step_s[name].append(time_steps(works[name], steps))
                if not steps_only:
                    snapshot.restore()
                    iters[name].append(time_iteration(model, works[name]))
        snapshot.restore()
        p = base.prepare()
        samples = model.settings.minibatch_size * p.batches_used
    finally:
        model.close()
        torch.set_num_threads(1)
    out: dict[str, Any] = {"samples_per_step": samples, "variants": {}}
    for name in works:
        row: dict[str, Any] = {"step_s": statistics.median(x["cpu"] for x in step_s[name]),
                               "step_wall_s": statistics.median(x["wall"] for x in step_s[name]),
                               "step_rounds": step_s[name]}
        if iters[name]:
            mid = sorted(iters[name], key=lambda x: x["iteration"])[len(iters[name]) // 2]
            row.update({"iteration": mid, "iteration_rounds": iters[name]})
        out["variants"][name] = row
    return out


def rows_of(results: dict[str, Any]) -> list[list[Any]]:
    """The table's rows: per task, algorithm and variant, the step and the iteration against fp32."""
    rows = []
    for key, r in results.items():
        env_id, algo = key.split("/")
        fp32 = r["variants"]["fp32"]
        for name, v in r["variants"].items():
            cells = [env_id, algo, r["samples_per_step"], name, fmt(v["step_s"] * 1e3, 2),
                     f"{v['step_s'] / fp32['step_s']:.2f}"]
            if "iteration" in v:
                it = v["iteration"]
                cells += [f"{it['sample']:.2f} / {it['prepare']:.2f} / {it['update']:.2f}", f"{it['iteration']:.2f}",
                          f"{it['iteration'] / fp32['iteration']['iteration']:.2f}", f"{it['wall']:.2f}"]
            else:
                cells += ["—", "—", "—", "—"]
            rows.append(cells)
    return rows


def projection(results: dict[str, Any]) -> list[str]:
    """A 10M-step Humanoid-v5 DISC run's hours: the fp32 run's, scaled by the measured iteration's ratio."""
    r = results.get("Humanoid-v5/disc", {}).get("variants", {})
    if "iteration" not in r.get("fp32", {}):
        return []
    lines = [f"A 10M-step Humanoid-v5 DISC run alone on this machine took about {FP32_HUMANOID_HOURS:g} h in fp32; "
             "scaled by each variant's iteration time over fp32's (evaluation runs beside it in its own process):", ""]
    for name, v in r.items():
        ratio = v["iteration"]["iteration"] / r["fp32"]["iteration"]["iteration"]
        lines.append(f"- {name}: {ratio:.2f} x {FP32_HUMANOID_HOURS:g} h = {ratio * FP32_HUMANOID_HOURS:.1f} h")
    return lines + [""]


@torch.no_grad()
def rounding(path: str, clip_eps: float = 0.4) -> dict[str, float]:
    """What bfloat16's rounding alone does to a trained policy's ratios: a checkpoint's policy on 2,048 steps it
    samples, its bf16 mean against its fp32 mean as if they were pi and mu (the parameters equal, so any
    difference is rounding): eq. (5)'s statistic, J_IS, the share of dimensions outside ``1 +- clip_eps``, and
    V's relative error."""
    model = Trainer.load(path)
    try:
        batch = sample(model)
        obs = model.obs_norm.normalize_torch(batch.obs.flatten(0, 1))
        policy, cpu = model.policy, torch.device("cpu")
        with networks("bf16", cpu):
            mean16, value16 = policy.mean(obs), policy.value(obs)
        mean32, value32 = policy.mean(obs), policy.value(obs)
        actions = batch.actions.flatten(0, 1)
        log_rho = (gaussian_log_prob_per_dim(actions, to_float32(mean16), policy.log_std)
                   - gaussian_log_prob_per_dim(actions, mean32, policy.log_std))
        rho = log_rho.exp()
        return {"steps": model.num_timesteps, "std_mean": float(policy.log_std.exp().mean()),
                "rho_dev_dim": float(dim_inclusion_stat(log_rho)), "j_is": float(is_loss(log_rho.sum(-1))),
                "outside_clip": float(((rho - 1).abs() > clip_eps).float().mean()),
                "value_rel_error": float(((to_float32(value16) - value32) / value32.clamp(min=1e-3)).abs().median())}
    finally:
        model.close()


def report(results: dict[str, Any], date: str, command: str, info: dict[str, Any]) -> list[str]:
    flags = cpu_flags()
    bf16_flags = sorted(f for f in (flags or ()) if "bf16" in f)
    chosen = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA")
    emulation = ", ".join(f"{k}={os.environ[k]}" for k in chosen if k in os.environ) or "none (the machine's own)"
    headers = ["task", "algo", "samples/step", "variant", "step CPU ms (median)", "step / fp32",
               "iteration CPU s: sample / prepare / update", "iteration CPU s (median)", "iteration / fp32",
               "its wall s"]
    return [
        "# The networks' precision", "",
        f"- date: {date}", f"- command: `{command}`", f"- machine: {machine_line(info)}",
        f"- torch {info['torch']}, kernels {torch.backends.cpu.get_cpu_capability()}, bfloat16 flags: "
        f"{', '.join(bf16_flags) or 'none'} (native: {native_bf16_cpu(flags)}), one torch thread",
        f"- kernels chosen by environment: {emulation}",
        f"- load average (1, 5, 15 min) at start: {', '.join(f'{x:.2f}' for x in info['load_average_start'] or [])}",
        "", "Times are this process's CPU seconds (`time.process_time`), medians over the rounds; the wall time of "
        "the median iteration is beside it. The ratios are of CPU time, within this one run.", "",
        *table(headers, rows_of(results)), *projection(results),
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.precision", description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=["Hopper-v5", "Humanoid-v5"])
    parser.add_argument("--algos", nargs="+", choices=["disc", "ppo"], default=["disc", "ppo"])
    parser.add_argument("--repeats", type=int, default=3, help="rounds of every variant (default 3)")
    parser.add_argument("--steps", type=int, default=60, help="timed update steps per round (default 60)")
    parser.add_argument("--steps-only", action="store_true", help="time the update step only")
    parser.add_argument("--checkpoints", nargs="*", default=[], help="trained checkpoints whose bfloat16 rounding "
                        "to measure (the ratios of pi in bf16 over pi in fp32, same parameters) instead of timing")
    parser.add_argument("--out", default="docs", help="folder for precision.md and precision.json (default: docs)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    command, date, info = command_line("bench.precision", argv), now(), machine_info()
    started = time.perf_counter()
    results = {}
    if args.checkpoints:
        for path in args.checkpoints:
            print(json.dumps({"checkpoint": path, **rounding(path)}), flush=True)
        return 0
    for env_id in args.envs:
        for algo in args.algos:
            results[f"{env_id}/{algo}"] = measure(algo, env_id, args.repeats, args.steps, args.steps_only)
            payload = {"date": date, "command": command, "machine": info, "total_s": time.perf_counter() - started,
                       "results": results}  # written after each measurement: a run cut short keeps what it has
            md, js = write_report(Path(args.out), "precision", report(results, date, command, info), payload)
            print(f"[{payload['total_s']:6.1f}s] {env_id} {algo} done: {md}, {js}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
