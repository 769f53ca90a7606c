"""Section 3: discrl PPO and DISC end to end, ``Trainer.learn``, against SB3 (section 2) and the raw rate.

The phase split comes from the trainer's own metrics rows (``time_sample``, ``time_prepare``, ...),
handed to a ``learn`` callback: the whole iteration runs as in training, nothing is re-timed.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import torch

from bench.harness import N_STEPS, NO_TARGET, Section, fmt, median_run, table, verdict
from bench.sections.sb3 import TRAIN_ENVS, sb3_run
from discrl import DISC, PPO, Trainer
from discrl.training.trainer import PHASES as TRAINER_PHASES

PHASES = tuple(f"time_{phase}" for phase in TRAINER_PHASES)  # the metrics rows' timing columns
TARGET_SPEEDUP = 2.0  # ours / SB3 steps per second
TARGET_SAMPLING = 0.75  # sampling steps/s / raw env steps/s


def discrl_run(cls: type[Trainer], env_id: str, timesteps: int, threads: int = 1,
               device: str = "cpu") -> dict[str, Any]:
    """Our PPO or DISC, no evaluation: wall time around ``learn`` and the per-phase split.

    One torch thread unless ``threads`` says otherwise (0: automatic); ``device`` holds the store,
    recomputation and update (``bench.gpu``'s end-to-end rows).
    """
    torch.set_num_threads(1)
    rows: list[dict[str, Any]] = []
    model = cls(env_id, seed=0, eval_interval=0, torch_threads=threads, device=device)
    try:
        model.learn(N_STEPS)  # warm-up iteration, not timed (it also builds the environment)
        t0 = time.perf_counter()
        model.learn(timesteps, callback=lambda m, row: rows.append(row), reset_num_timesteps=False)
        wall = time.perf_counter() - t0
    finally:
        model.close()
    split = {p: sum(r[p] for r in rows) for p in PHASES}
    return {"wall_s": wall, "steps_per_s": timesteps / wall, "phase_s": split,
            "batches_used": [r["batches_used"] for r in rows]}


def measure_training(timesteps: int, rounds: int) -> dict[str, list[dict[str, Any]]]:
    """SB3 PPO, our PPO and our DISC in turn, ``rounds`` times, so that load changes hit all alike."""
    runs: dict[str, list[dict[str, Any]]] = {}
    for _ in range(rounds):
        for env_id in TRAIN_ENVS:
            runs.setdefault(f"SB3/{env_id}", []).append(sb3_run(env_id, timesteps))
            for name, cls in (("PPO", PPO), ("DISC", DISC)):
                runs.setdefault(f"{name}/{env_id}", []).append(discrl_run(cls, env_id, timesteps))
    return runs


def _rows(name: str, env_id: str, all_runs: list[dict[str, Any]], timesteps: int, raw_rate: float,
          sb3_rate: float) -> tuple[dict[str, Any], list[Any], list[Any]]:
    """One algorithm on one task: its result, its row of the speed table and its row of the phase table."""
    med = median_run(all_runs)
    wall, split, rate = med["wall_s"], med["phase_s"], med["steps_per_s"]
    speedup = rate / sb3_rate
    sampling_rates = sorted(timesteps / r["phase_s"]["time_sample"] for r in all_runs)
    sampling = statistics.median(sampling_rates)
    shares = ", ".join(f"{100 * x / raw_rate:.0f}" for x in sampling_rates)
    # the speed target is for our PPO; DISC's ratio is a reference figure
    target = (f">= {TARGET_SPEEDUP:.0f}x", verdict(speedup >= TARGET_SPEEDUP)) if name == "PPO" else NO_TARGET
    result = {"timesteps": timesteps, **med, "speedup_vs_sb3": speedup, "sampling_steps_per_s": sampling,
              "sampling_fraction_of_raw": sampling / raw_rate, "rounds": all_runs}
    speed_row = [name, env_id, fmt(rate), fmt(sb3_rate), f"{speedup:.2f}x", *target, fmt(sampling),
                 f"{100 * sampling / raw_rate:.0f}% ({shares})", f">= {100 * TARGET_SAMPLING:.0f}%",
                 verdict(sampling / raw_rate >= TARGET_SAMPLING)]
    phase_row = [name, env_id, fmt(wall, 2), *[f"{split[p]:.2f} ({100 * split[p] / wall:.0f}%)" for p in PHASES],
                 fmt(wall - sum(split.values()), 2), *NO_TARGET]
    return result, speed_row, phase_row


def section_discrl(runs: dict[str, Any], timesteps: int, raw: dict[str, Any], sb3: dict[str, Any]) -> Section:
    """discrl PPO and DISC: steps/s against SB3 and the per-phase split of the median round."""
    results: dict[str, Any] = {}
    speed_rows, phase_rows = [], []
    for env_id in TRAIN_ENVS:
        for name in ("PPO", "DISC"):
            result, speed_row, phase_row = _rows(name, env_id, runs[f"{name}/{env_id}"], timesteps,
                                                 raw[env_id]["median_steps_per_s"], sb3[env_id]["steps_per_s"])
            results[f"{name}/{env_id}"] = result
            speed_rows.append(speed_row)
            phase_rows.append(phase_row)
    iterations, rounds = timesteps // N_STEPS, len(runs[f"DISC/{TRAIN_ENVS[0]}"])
    md = [
        "## 3. discrl PPO and DISC",
        "",
        f"`PPO(env_id, seed=0, eval_interval=0, torch_threads=1)` and `DISC(env_id, seed=0, eval_interval=0, "
        f"torch_threads=1)` (DISC otherwise at its defaults), T = {timesteps:,} steps ({iterations} iteration(s)); "
        "steps/s from the wall time around `learn()`, phases summed over the iterations' metrics rows. "
        "Sampling rate = T / time_sample, against the raw rate of section 1 (median over the rounds; each round's "
        "share in brackets). Both libraries get one untimed warm-up iteration first; "
        f"{rounds} round(s) of SB3, PPO and DISC in turn, the round with the median wall time shown.",
        "",
        *table(["algo", "env", "steps/s", "SB3 steps/s", "ours/SB3", "target", "status", "sampling steps/s",
                "of raw", "target", "status"], speed_rows),
        "Per-phase split of that round (seconds, share of wall time):",
        "",
        *table(["algo", "env", "wall s", "sample", "prepare", "update", "eval", "other s", "target", "status"],
               phase_rows),
        f"DISC's per-iteration cost grows with the number of stored batches L (its minibatches are 64 per "
        f"included batch and the recomputation covers all L x 2048 steps); a run this short holds at most "
        f"{iterations} batch(es), so it understates DISC's steady-state cost. Section 4 measures it at L = 64.",
        "",
    ]
    return results, md
