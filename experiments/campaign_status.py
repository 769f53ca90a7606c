"""Where each run of the evidence campaign stands: steps, cost per million steps, returns, diagnostics.

    python experiments/campaign_status.py ~/campaign/*/*/   # run folders (a folder without metrics.csv is skipped)

The cost per million steps is the wall time per step so far, leaving out iterations that took
over ten times the median (a pause of the whole machine lands in one iteration). The returns are
the best evaluation, the best 10-point trailing moving average over full windows, and the mean of
the last 10 evaluations.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

import numpy as np

from discrl.training.run_folder import read_rows


def status(run: Path) -> dict | None:
    rows = read_rows(run / "metrics.csv", ("global_step", "wall_time"))  # a row being written left out
    if len(rows) < 2:
        return None
    config = json.loads((run / "config.json").read_text())
    wall = np.array([float(r["wall_time"]) for r in rows])
    samples = int(rows[0]["global_step"])
    steps_so_far = np.diff(wall)
    per_iteration = statistics.median(steps_so_far)
    busy = steps_so_far[steps_so_far < 10 * per_iteration].sum() * len(steps_so_far) / max(
        (steps_so_far < 10 * per_iteration).sum(), 1)
    evals = np.array([float(r["eval_return"]) for r in rows if r["eval_return"]])
    windows = np.convolve(evals, np.ones(10) / 10, mode="valid") if len(evals) >= 10 else np.array([np.nan])

    def mean(column: str) -> float:
        return float(np.nanmean([float(r[column]) if r.get(column) else np.nan for r in rows]))

    return {
        "run": f"{run.parent.name}/{run.name}", "algo": config["algo"], "env": config["env_id"],
        "steps": int(rows[-1]["global_step"]), "schedule": config.get("schedule_timesteps"),
        "s_per_iteration": per_iteration, "min_per_1M": busy / (len(steps_so_far) * samples) * 1e6 / 60,
        "best_eval": float(evals.max()) if len(evals) else np.nan, "best_ma10": float(np.nanmax(windows)),
        "last10": float(evals[-10:].mean()) if len(evals) else np.nan,
        "batches_used": mean("batches_used"), "vanish_frac": mean("vanish_frac"),
        "alpha_is_last": rows[-1].get("alpha_is"),  # a peer's rows have none of these three
    }


def main(paths: list[str]) -> None:
    found = [s for s in (status(Path(p)) for p in paths) if s]
    print("| run | steps | s/iteration (median) | min per 1M steps | best evaluation | best 10-point average | "
          "mean of last 10 | batches used (mean) | zero-gradient share (mean) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for s in found:
        print(f"| {s['run']} | {s['steps']:,} of {s['schedule']:,} | {s['s_per_iteration']:.2f} | "
              f"{s['min_per_1M']:.0f} | "
              f"{s['best_eval']:.1f} | {s['best_ma10']:.1f} | {s['last10']:.1f} | {s['batches_used']:.1f} | "
              f"{s['vanish_frac']:.3f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
