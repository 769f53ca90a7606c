"""Section 4: the update's arithmetic rate, from the gradient step alone to the trainer's whole iteration.

Tables in order: the machine's sgemm rate; the step alone (``arithmetic``); ``prepare`` and
``update`` with L batches stored (``iteration``), where the floor target is judged; the cost
against the action dimension; the step on two threads and in bfloat16; the recomputation alone.
"""

from __future__ import annotations

from typing import Any

from bench.harness import N_STEPS, NO_TARGET, Section, fmt, table, verdict
from bench.sections.arithmetic import (
    BATCHES,
    GRAD_STEPS_PER_ITERATION,
    SGEMM_SIZE,
    TASK_DIMS,
    VARIANTS,
    flops_per_sample,
    isolated_step,
    sgemm_rate,
    step_variants,
)
from bench.sections.iteration import ACTION_DIMS, action_dim_sweep, trainer_iteration

TARGET_FLOOR_RATIO = 1.5  # grad step time / (FLOPs / sgemm rate), Humanoid, n = 64


def _floor(m: int, fps: int, gflops: float) -> float:
    return m * fps / (gflops * 1e9)


def grad_step_rows(reps: dict[int, int], rate1: float) -> tuple[dict[str, Any], list[list[Any]]]:
    """The step alone on each task and n: its rate, the floor, the networks alone and a fresh gather."""
    results, rows = {}, []
    for task, (obs_dim, act_dim) in TASK_DIMS.items():
        fps = flops_per_sample(obs_dim, act_dim)
        for n in BATCHES:
            res = isolated_step(f"{task}-v5", n, reps[n])
            m, med, nets, fresh = res["samples"], res["median_s"], res["networks_only_s"], res["fresh_data_s"]
            floor = _floor(m, fps, rate1)
            results[f"{task}/{n}"] = {"obs_dim": obs_dim, "act_dim": act_dim, "flops_per_sample": fps, **res,
                                      "gflops": m * fps / med / 1e9, "floor_s": floor, "ratio_to_floor": med / floor,
                                      "iteration_update_s": GRAD_STEPS_PER_ITERATION * med}
            rows.append([task, n, fmt(m), fmt(fps), f"{med * 1e3:.2f}", f"{m * fps / med / 1e9:.1f}",
                         f"{floor * 1e3:.2f}", f"{med / floor:.2f}x",
                         f"{nets * 1e3:.2f} ({m * fps / nets / 1e9:.0f} GFLOP/s)",
                         f"{fresh * 1e3:.2f} ({fresh / floor:.2f}x)", f"{GRAD_STEPS_PER_ITERATION * med:.2f}",
                         *NO_TARGET])
    return results, rows


def trainer_rows(rec_reps: dict[int, int], update_repeats: int, rate1: float,
                 isolated: dict[str, Any]) -> tuple[dict[str, Any], list[list[Any]], dict[str, Any], list[list[Any]]]:
    """``prepare`` and ``update`` with L = n stored batches; the recomputation table from the same timings."""
    results, rows, recompute, rec_rows = {}, [], {}, []
    for task, (obs_dim, act_dim) in TASK_DIMS.items():
        fps, base = flops_per_sample(obs_dim, act_dim), None
        for n in BATCHES:
            res = trainer_iteration(f"{task}-v5", n, update_repeats, prepare_repeats=rec_reps[n])
            m = res["samples_per_step"]
            floor = _floor(m, fps, rate1)
            res.update(floor_s=floor, ratio_to_floor=res["step_s"] / floor)
            results[f"{task}/{n}"] = res
            has_target = task == "Humanoid" and n == 64
            target = (f"<= {TARGET_FLOOR_RATIO}x", verdict(res["ratio_to_floor"] <= TARGET_FLOOR_RATIO))
            rows.append([task, n, fmt(m), f"{res['prepare_s']:.3f}", f"{res['update_s']:.2f}",
                         f"{res['prepare_s'] + res['update_s']:.2f}", f"{res['step_s'] * 1e3:.2f}",
                         f"{isolated[f'{task}/{n}']['median_s'] * 1e3:.2f}", f"{floor * 1e3:.2f}",
                         f"{res['ratio_to_floor']:.2f}x", *(target if has_target else NO_TARGET)])
            steps, med = n * N_STEPS, res["prepare_s"]
            base = base or med
            recompute[f"{task}/{n}"] = {"obs_dim": obs_dim, "act_dim": act_dim, "stored_steps": steps,
                                        "times_s": res["prepare_times_s"], "median_s": med}
            rec_rows.append([task, n, fmt(steps), f"{med * 1e3:.1f}", f"{med * 1e6 / steps:.2f}", f"{med / base:.1f}x",
                             *NO_TARGET])
    return results, rows, recompute, rec_rows


def dim_rows(sweep: dict[str, dict[str, Any]]) -> list[list[Any]]:
    rows = []
    for n in sorted({r["batches"] for r in sweep.values()}):
        base = sweep[f"{n}/{ACTION_DIMS[0]}"]
        for d in ACTION_DIMS:
            r = sweep[f"{n}/{d}"]
            rows.append([n, d, fmt(r["flops_per_sample"]), f"{r['flops_per_sample'] / base['flops_per_sample']:.2f}x",
                         f"{r['step_s'] * 1e3:.2f}", f"{r['recompute_s'] * 1e3:.1f}", f"{r['iteration_s']:.2f}",
                         f"{r['iteration_s'] / base['iteration_s']:.2f}x", *NO_TARGET])
    return rows


def variant_rows(variants: dict[str, dict[str, Any]], sgemm: dict[str, Any]) -> list[list[Any]]:
    """The Humanoid n = 64 step per thread count and precision, against the float32 floors."""
    m, fps = 64 * 64, flops_per_sample(*TASK_DIMS["Humanoid"])
    floors = {t: _floor(m, fps, sgemm[str(t)]["gflops"]) for t in (1, 2)}
    rows = []
    for threads, precision in VARIANTS:
        med = variants[f"{threads}/{precision}"]["median_s"]
        rows.append([threads, precision, f"{med * 1e3:.2f}", f"{med / floors[1]:.2f}x",
                     f"{med / floors[threads]:.2f}x", *NO_TARGET])
    return rows


def section_update(quick: bool) -> Section:
    """Every table of section 4; ``quick`` cuts the repeats."""
    grad_reps = {1: 50, 8: 15, 64: 5} if quick else {1: 200, 8: 60, 64: 20}
    rec_reps = {1: 5, 8: 3, 64: 2} if quick else {1: 20, 8: 10, 64: 5}
    update_repeats, rounds = (1, 1) if quick else (3, 3)
    results: dict[str, Any] = {"sgemm": {str(t): sgemm_rate(t, SGEMM_SIZE, 5 if quick else 15) for t in (1, 2)}}
    rate1 = results["sgemm"]["1"]["gflops"]
    sgemm_table = [[t, f"{SGEMM_SIZE}x{SGEMM_SIZE} @ {SGEMM_SIZE}x{SGEMM_SIZE}", f"{r['median_s'] * 1e3:.2f}",
                    f"{r['gflops']:.1f}", *NO_TARGET] for t, r in results["sgemm"].items()]
    results["grad_step"], grad_table = grad_step_rows(grad_reps, rate1)
    results["trainer"], trainer_table, results["recompute"], rec_table = trainer_rows(
        rec_reps, update_repeats, rate1, results["grad_step"])
    results["grad_step_variants"] = step_variants("Humanoid-v5", 64, grad_reps[64])
    results["action_dim"] = action_dim_sweep(TASK_DIMS["Humanoid"][0], rounds, grad_reps, rec_reps)
    tables = {"sgemm": sgemm_table, "grad": grad_table, "trainer": trainer_table,
              "dims": dim_rows(results["action_dim"]),
              "variants": variant_rows(results["grad_step_variants"], results["sgemm"]), "recompute": rec_table}
    return results, markdown(tables, update_repeats, rounds)


STEP_TEXT = (
    "One DISC gradient step (`bench.workload.Workload.step`: `discrl.training.update.loss` at DISC's defaults, i.e. "
    "the dimension-wise clipped loss from log-ratios (eps 0.4, self-normalised) + alpha_IS x `is_loss` on the "
    "first 64 samples + `clipped_value_loss`, backward, the trainer's fused Adam (`discrl.training.update.adam`)) on "
    "M = 64 n samples of a real recomputed table (`discrl.training.prepare.prepare` over n copies of one sampled "
    "batch), "
    "gathered once by `PackedColumns.gather` (index draws and gather excluded), one thread. "
    "FLOPs per sample = 3 x (forward) with 2 in out FLOPs (one multiply-add = 2 FLOPs) per Linear, both "
    "networks (the backward is counted as 2x forward, although the first layer needs no input gradient). "
    'Floor = FLOPs / 1-thread sgemm rate. "Iteration update" = 10 epochs x 32 steps of that size, '
    "i.e. DISC's update with n batches included. \"Networks alone\" = forward and backward of the two "
    "`ActorCritic` MLPs with a plain sum as the loss and no optimiser: the GEMM-shaped part of the step, at the "
    "rate these skinny shapes reach (well below the square 1024 x 1024 sgemm rate). \"Fresh data\" = the same "
    "step, each on a minibatch newly gathered (`PackedColumns.gather`, rows from `minibatch_indices`) out of the "
    "n stored batches' table, as training meets it, instead of one minibatch that stays in the caches."
)
TRAINER_TEXT = (
    "DISC's own recomputation (`discrl.training.prepare.prepare`) and update (`discrl.training.update.update`, "
    "10 x 32 gradient "
    "steps), called as `Trainer.learn` calls them (`bench.workload`), on one thread, with the store holding L "
    "copies of one sampled batch, so that all L pass the inclusion rule and every step draws M = 64 L samples: "
    "the per-iteration cost as training meets it, index gathering, advantage normalisation and the last epoch's "
    "diagnostics included. Medians of {updates} update(s). \"Isolated step\" is the table above. The target "
    "applies here, to the trainer's update per gradient step against the floor."
)
DIMS_TEXT = (
    "Per-iteration cost against the action dimension D at Humanoid's observation size ({obs_dim}): 320 x the "
    "isolated step above on M = 64 n samples, plus `discrl.training.prepare.prepare` over n x 2,048 stored steps, one "
    "thread, on a made-up task (`bench.workload.synthetic`: random observations, actions from the policy itself) "
    "with n batches stored and included; {rounds} round(s) over all D in turn, medians over the rounds' repeats. "
    "D enters the FLOPs only through the mean head; it enters DISC's dimension-wise ratios, clipping and "
    "product as M x D elementwise work."
)
VARIANTS_TEXT = (
    "The Humanoid n = 64 step again, with two threads and under `discrl.common.threads.matmul_precision(\"medium\")` "
    '(what `matmul_precision="medium"` sets: oneDNN multiplies in bfloat16 on CPUs with AMX; '
    "not the float32 arithmetic the target is about), against the float32 floor at one thread and at the "
    "row's thread count:"
)
RECOMPUTE_TEXT = (
    "Per-iteration recomputation over L x 2048 stored steps (`discrl.training.prepare.prepare`, the trainer's table "
    "reused between calls: the copy of each stored batch into the table, observation normalisation, mean and "
    "value forward, per-dimension log-ratios, bootstrap values, `gae_v`, the inclusion rule), one thread; the "
    "same timings as the \"prepare s\" column above:"
)


def markdown(tables: dict[str, list[list[Any]]], update_repeats: int, rounds: int) -> list[str]:
    """Section 4's text and tables."""
    return [
        "## 4. The update's arithmetic rate",
        "",
        "Machine sgemm rate (float32 matmul, median):",
        "",
        *table(["threads", "shape", "ms", "GFLOP/s", "target", "status"], tables["sgemm"]),
        STEP_TEXT,
        "",
        *table(["task", "n", "M", "FLOPs/sample", "ms/step", "GFLOP/s", "floor ms", "time/floor",
                "networks alone ms", "fresh data ms (time/floor)", "iteration update s", "target", "status"],
               tables["grad"]),
        TRAINER_TEXT.format(updates=update_repeats),
        "",
        *table(["task", "L = n", "M", "prepare s", "update s", "iteration s", "ms/step", "isolated step ms",
                "floor ms", "time/floor", "target", "status"], tables["trainer"]),
        DIMS_TEXT.format(obs_dim=TASK_DIMS["Humanoid"][0], rounds=rounds),
        "",
        *table(["n = L", "D", "FLOPs/sample", "FLOPs vs D=1", "step ms", "recompute ms", "iteration s", "vs D=1",
                "target", "status"], tables["dims"]),
        VARIANTS_TEXT,
        "",
        *table(["threads", "matmul precision", "ms/step", "time / 1-thread floor", "time / floor at these threads",
                "target", "status"], tables["variants"]),
        RECOMPUTE_TEXT,
        "",
        *table(["task", "L", "steps", "ms", "us/step", "vs L=1", "target", "status"], tables["recompute"]),
    ]
