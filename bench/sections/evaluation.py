"""Section 6: evaluation's share of the wall time under the paper's protocol, ``Trainer.learn`` from checkpoints.

Training goes on from a trained policy with evaluation off, in the foreground or in the background
(``eval_async``); the share is the wall time that evaluation adds. 6b repeats it beside a
two-thread update, where a busy evaluator can stall the update's parallel regions.
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.harness import N_STEPS, Section, fmt, table, verdict
from bench.workload import fill, sample
from discrl import Trainer
from discrl.algorithms import settings_class, trainer_class
from discrl.training.background import BackgroundEvaluator
from discrl.training.checkpoint import read_checkpoint

EVAL_CHECKPOINTS = ("docs/results/checkpoints/ppo_Hopper-v5_s0.pt", "docs/results/checkpoints/disc_Hopper-v5_s0.pt")
MODES = (("off", {"eval_interval": 0}), ("foreground", {"eval_async": False}), ("background", {"eval_async": True}))
THREADED_BATCHES = 48  # stored batches, all included: 3,136 samples a step, two threads
THREADED_MODES = {  # evaluation -> (eval_interval, evaluator niceness, eval_yield_threads)
    "off": (0, 19, False),
    "background, evaluator at niceness 0": (1, 0, False),
    "background (default: evaluator at niceness 19)": (1, 19, False),
    "background, eval_yield_threads": (1, 19, True),
}


def load_with(path: str | Path, **overrides: Any) -> Trainer:
    """``Trainer.load(path)`` with settings changed before the trainer is built (``load`` takes none)."""
    state = read_checkpoint(Path(path))
    settings = settings_class(state["algo"]).from_dict(state["settings"])
    model = trainer_class(state["algo"])(state["env_id"], settings=settings, **overrides)
    model.load_state_dict(state)
    return model


def seconds_per_iteration(path: str | Path, iterations: int, overrides: dict[str, Any],
                          evaluator_niceness: int | None = None) -> float:
    """Wall time per iteration of training on from checkpoint ``path`` with ``overrides``, after one warm-up.

    ``evaluator_niceness``: start the background evaluator at this priority instead of the default.
    """
    model = load_with(path, **overrides)
    try:
        s = model.settings
        if evaluator_niceness is not None:
            model.evaluations.background = BackgroundEvaluator(model.env_id, s.eval_episodes, s.eval_max_steps,
                                                               niceness=evaluator_niceness, env_kwargs=s.env_kwargs)
        model.learn(N_STEPS, reset_num_timesteps=False)  # warm-up: envs, child process, store
        t0 = time.perf_counter()
        model.learn(N_STEPS * iterations, reset_num_timesteps=False)
        return (time.perf_counter() - t0) / iterations
    finally:
        model.close()


def alternating(
    path: str | Path, iterations: int, rounds: int, modes: tuple[tuple[str, dict[str, Any]], ...] = MODES
) -> tuple[dict[str, list[float]], dict[str, float]]:
    """Seconds per iteration of each mode, the modes alternating within each of ``rounds`` rounds; the medians."""
    walls: dict[str, list[float]] = {mode: [] for mode, _ in modes}
    for _ in range(rounds):
        for mode, overrides in modes:
            walls[mode].append(seconds_per_iteration(path, iterations, overrides))
    return walls, {m: statistics.median(v) for m, v in walls.items()}


def eval_shares(path: str, iterations: int, rounds: int) -> dict[str, Any]:
    """The three modes alternating within each of ``rounds`` rounds; the shares from the medians."""
    walls, med = alternating(path, iterations, rounds)
    share = {m: (med[m] - med["off"]) / med[m] for m in ("foreground", "background")}
    per_round = {m: [(w - off) / w for w, off in zip(walls[m], walls["off"])] for m in share}
    return {"s_per_iteration": walls, "median": med, "eval_share": share, "share_per_round": per_round}


def section_eval(iterations: int, rounds: int = 3, threaded_rounds: int = 2) -> Section:
    """The paper's protocol (10 episodes after every iteration) from a trained Hopper policy, three ways."""
    results: dict[str, Any] = {}
    rows = []
    for path in EVAL_CHECKPOINTS:
        if not Path(path).is_file():
            continue
        name = Path(path).stem
        res = results[name] = eval_shares(path, iterations, rounds)
        med, share, per_round = res["median"], res["eval_share"], res["share_per_round"]
        for mode in ("foreground", "background"):
            rows.append([name, mode, fmt(med["off"], 2), fmt(med[mode], 2), f"{100 * share[mode]:.0f}%",
                         ", ".join(f"{100 * x:.0f}" for x in per_round[mode]), "< 25%", verdict(share[mode] < 0.25)])
    md = [
        "## 6. Evaluation under the paper's protocol",
        "",
        f"A trained Hopper-v5 policy (checkpoints from docs/results), {iterations} iterations of 2,048 steps after "
        "one warm-up iteration, evaluating 10 episodes after every iteration in the foreground "
        "(`eval_async=false`) or in a background process (`eval_async=true`, the default; a trainer that has to "
        "wait for it runs queued episodes itself). Share = the wall time evaluation adds, over the wall time per "
        f"iteration, from the medians of {rounds} alternating rounds (each round's share in its own column).",
        "",
        *(table(["checkpoint", "evaluation", "s/iteration, eval off", "s/iteration", "eval share", "per round (%)",
                 "target", "status"], rows)
          if rows else ["(no checkpoints found: run experiments/paper_runs.sh first)", ""]),
    ]
    threaded, threaded_md = eval_beside_threaded_update(iterations, rounds=threaded_rounds)
    results["threaded_update"] = threaded
    return results, md + threaded_md


def write_filled(path: str | Path, out: Path, batches: int, threads: int) -> None:
    """``path``'s trainer with ``batches`` copies of one sampled batch in its store, all included, saved to ``out``."""
    model = load_with(path, batch_eps=10.0, torch_threads=threads, eval_interval=0)
    try:
        fill(model.store, sample(model), batches)
        model.save(out, include_replay=True)
    finally:
        model.close()


def threaded_walls(filled: Path, iterations: int, episodes: tuple[int, ...], rounds: int) -> dict[int, Any]:
    """Seconds per iteration of each of ``THREADED_MODES`` for each episode count, alternating in every round."""
    walls: dict[int, dict[str, list[float]]] = {n: {m: [] for m in THREADED_MODES} for n in episodes}
    for _ in range(rounds):
        for n in episodes:
            for mode, (interval, niceness, yield_threads) in THREADED_MODES.items():
                overrides = {"eval_interval": interval, "eval_episodes": n, "eval_max_steps": 1000 * n,
                             "eval_async": True, "eval_yield_threads": yield_threads}
                walls[n][mode].append(seconds_per_iteration(filled, iterations, overrides,
                                                            niceness if interval else None))
    return walls


def eval_beside_threaded_update(iterations: int, episodes: tuple[int, ...] = (10, 30), rounds: int = 2) -> Section:
    """The background evaluator beside a two-thread update (the regime of Humanoid's 16+ batches).

    The trained DISC Hopper policy with its store filled by copies of one batch and every batch
    included (``batch_eps=10``), so each gradient step has 64 x 49 samples and the update runs
    on two threads; 10 evaluation episodes (1,000 steps each, shorter than the iteration's work)
    and 30 (longer: Humanoid's late evaluations outlast sampling the same way).
    """
    path, threads = EVAL_CHECKPOINTS[-1], min(2, os.cpu_count() or 1)
    if not Path(path).is_file() or threads < 2:
        return {}, ["(skipped: needs the DISC Hopper checkpoint and two cores)", ""]
    with tempfile.TemporaryDirectory() as tmp:
        filled = Path(tmp) / "filled.pt"
        write_filled(path, filled, THREADED_BATCHES, threads)
        walls = threaded_walls(filled, iterations, episodes, rounds)
    results: dict[str, Any] = {"batches": THREADED_BATCHES + 1, "threads": threads, "rounds": rounds}
    rows = []
    for n in episodes:
        med = {m: statistics.median(v) for m, v in walls[n].items()}
        off = med["off"]
        results[f"episodes_{n}"] = {"s_per_iteration": walls[n], "median": med,
                                    "eval_share": {m: (t - off) / t for m, t in med.items()}}
        rows += [[n, mode, fmt(off, 2), fmt(t, 2), "—" if mode == "off" else f"{100 * (t - off) / t:.0f}%"]
                 for mode, t in med.items()]
    md = [
        "### 6b. The evaluator beside a two-thread update",
        "",
        f"The trained DISC Hopper policy with {THREADED_BATCHES} copies of one batch in its store and every batch "
        f"included (`batch_eps=10`): {64 * (THREADED_BATCHES + 1):,} samples a gradient step on {threads} threads, "
        "the regime of Humanoid runs (16 or more batches). Evaluation of 10 episodes (10,000 steps) and of 30 "
        f"(longer than the iteration's own work, as Humanoid's late evaluations are); {iterations} iterations after "
        f"one warm-up, median of {rounds} round(s). A busy evaluator at normal priority stalls the update's "
        "parallel regions; at niceness 19 it takes only the cycles the trainer leaves; `eval_yield_threads` "
        "drops the update to one thread while an evaluation runs (not bit-reproducible).",
        "",
        *table(["episodes", "evaluation", "s/iteration, eval off", "s/iteration", "eval share"], rows),
    ]
    return results, md
