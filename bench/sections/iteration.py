"""Section 4's per-iteration costs: ``discrl.training.prepare.prepare`` and ``discrl.training.update.update``
with L stored batches.

The trainer's own recomputation and update as ``Trainer.learn`` calls them (``bench.workload``),
on one thread, with L copies of one sampled batch in the store, so that all pass the inclusion
rule and every gradient step draws M = 64 L samples: index draws, gather, advantage normalisation
and the last epoch's diagnostics included. The action-dimension sweep runs the same functions
on made-up tasks with Humanoid's observation size.
"""

from __future__ import annotations

import statistics
from typing import Any

from bench.harness import time_calls
from bench.sections.arithmetic import GRAD_STEPS_PER_ITERATION, fixed_minibatch, flops_per_sample
from bench.workload import prepared, synthetic

ACTION_DIMS = (1, 3, 8, 17, 32, 64)  # the action-dimension sweep
SWEEP_BATCHES = (8, 64)


def trainer_iteration(env_id: str, batches: int, update_repeats: int, prepare_repeats: int = 2) -> dict[str, Any]:
    """DISC's ``prepare`` and ``update`` on one thread, the store holding ``batches`` copies of one batch.

    Every update starts from the first recomputation's table, so each draws from the same L batches.
    """
    with prepared(env_id, batches) as (w, p):
        prepare_times = time_calls(w.prepare, prepare_repeats, warmup=0)  # each rewrites p's table alike
        update_times = time_calls(lambda: w.update(p), update_repeats, warmup=0)
    update_s = statistics.median(update_times)
    return {
        "batches_used": p.batches_used,
        "samples_per_step": w.settings.minibatch_size * p.batches_used,
        "prepare_times_s": prepare_times,
        "prepare_s": statistics.median(prepare_times),
        "update_times_s": update_times,
        "update_s": update_s,
        "step_s": update_s / GRAD_STEPS_PER_ITERATION,
    }


def sweep_point(obs_dim: int, act_dim: int, batches: int, step_repeats: int, prepare_repeats: int) -> tuple[
        list[float], list[float]]:
    """Seconds per cached gradient step on 64 ``batches`` samples and per ``prepare`` of ``batches`` batches."""
    w = synthetic(obs_dim, act_dim, batches)
    p = w.prepare()  # the warm-up: it maps the table's pages
    mb = fixed_minibatch(w, p)
    steps = time_calls(lambda: w.step(mb, p.use_current), step_repeats, warmup=3)
    return steps, time_calls(w.prepare, prepare_repeats, warmup=0)


def action_dim_sweep(obs_dim: int, rounds: int, step_repeats: dict[int, int],
                     prepare_repeats: dict[int, int]) -> dict[str, dict[str, Any]]:
    """Per-iteration cost (320 steps + one recomputation) against the action dimension D.

    All D in turn, each round a share of the repeats, so that slow drifts of the machine hit every D alike.
    """
    results = {}
    for n in SWEEP_BATCHES:
        step_times: dict[int, list[float]] = {d: [] for d in ACTION_DIMS}
        rec_times: dict[int, list[float]] = {d: [] for d in ACTION_DIMS}
        for _ in range(rounds):
            for d in ACTION_DIMS:
                steps, recs = sweep_point(obs_dim, d, n, max(step_repeats[n] // rounds, 3),
                                          max(prepare_repeats[n] // rounds, 1))
                step_times[d] += steps
                rec_times[d] += recs
        for d in ACTION_DIMS:
            step, rec = statistics.median(step_times[d]), statistics.median(rec_times[d])
            results[f"{n}/{d}"] = {"obs_dim": obs_dim, "act_dim": d, "batches": n, "step_s": step,
                                   "recompute_s": rec, "iteration_s": GRAD_STEPS_PER_ITERATION * step + rec,
                                   "flops_per_sample": flops_per_sample(obs_dim, d)}
    return results
