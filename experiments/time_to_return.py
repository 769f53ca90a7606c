"""When did a run first reach a return, how was its time spent, and what is the arithmetic floor of that work?

Usage: python experiments/time_to_return.py RUN [RUN ...] [--return 700] [--bench docs/benchmarks.json]
                                            [--plot FIGURE.png] [--sb3-minutes M]

For each run folder: the first evaluation at or above the return (steps and wall time), the time
of each phase up to that iteration (from metrics.csv), and two lower bounds for the same work on
this machine, taken from the benchmark's measured rates: the update's FLOPs (every gradient step
of 64 x batches_used samples, 3 x forward FLOPs per sample) at the sgemm rate with one and two
threads, and the sampled steps at the raw environment rate. ``--plot`` draws the evaluation
return against wall-clock minutes, with the return and, given ``--sb3-minutes``, half of SB3's time.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parents[1]))  # the repository root, for the bench package
from bench.sections.arithmetic import flops_per_sample  # noqa: E402
from bench.sections.training import PHASES  # noqa: E402

from discrl.training.envs import check_env_id  # noqa: E402


def analyse(run: Path, threshold: float, bench: dict) -> dict:
    config = json.loads((run / "config.json").read_text())
    env_id, settings = config["env_id"], config["settings"]
    rows = list(csv.DictReader((run / "metrics.csv").open()))
    evals = list(csv.DictReader((run / "eval.csv").open()))
    hit = next((e for e in evals if float(e["eval_return"]) >= threshold), None)
    last_step = int(hit["global_step"]) if hit else int(rows[-1]["global_step"])
    upto = [r for r in rows if int(r["global_step"]) <= last_step]
    obs_dim, act_dim = check_env_id(env_id, settings.get("env_kwargs"))
    per_step = settings["epochs"] * settings["grad_steps"]
    flops = sum(
        settings["minibatch_size"] * float(r["batches_used"]) * flops_per_sample(obs_dim, act_dim) * per_step
        for r in upto
    )
    sgemm = {t: bench["update"]["sgemm"][t]["gflops"] * 1e9 for t in ("1", "2")}
    raw = bench["raw_env"].get(env_id, {}).get("median_steps_per_s")
    return {
        "run": f"{run.parent.name}/{run.name}",
        "env_id": env_id,
        "reached": hit is not None,
        "steps": last_step,
        "wall_min": float(upto[-1]["wall_time"]) / 60,
        "phases_min": {p: sum(float(r[p]) for r in upto) / 60 for p in PHASES},
        "mean_batches_used": sum(float(r["batches_used"]) for r in upto) / len(upto),
        "update_tflop": flops / 1e12,
        "update_floor_min": {t: flops / rate / 60 for t, rate in sgemm.items()},
        "sampling_floor_min": last_step / raw / 60 if raw else None,
    }


def plot(runs: list[Path], output: Path, threshold: float, sb3_minutes: float | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from discrl.analysis.plotting import read_eval, read_metrics
    from discrl.analysis.statistics import moving_average

    fig, ax = plt.subplots(figsize=(7, 4))
    for run in runs:
        wall = dict(zip(*read_metrics(run, "wall_time")))
        steps, returns = read_eval(run)
        minutes = [wall[s] / 60 for s in steps if s in wall]
        raw = [r for s, r in zip(steps, returns) if s in wall]
        (line,) = ax.plot(minutes, moving_average(raw, 10), label=f"{run.parent.name}/{run.name}")
        ax.plot(minutes, raw, color=line.get_color(), alpha=0.25, lw=0.6)
    ax.axhline(threshold, color="grey", lw=0.8, ls="--", label=f"return {threshold:g}")
    if sb3_minutes:
        label = f"half of SB3's 1M steps ({sb3_minutes / 2:.1f} min)"
        ax.axvline(sb3_minutes / 2, color="red", lw=0.8, ls=":", label=label)
    ax.set_xlabel("wall-clock minutes")
    ax.set_ylabel("evaluation return (bold: 10-point mean)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--return", dest="threshold", type=float, default=700.0)
    parser.add_argument("--bench", type=Path, default=Path("docs/benchmarks.json"))
    parser.add_argument("--plot", type=Path, help="figure of return against wall-clock minutes")
    parser.add_argument("--sb3-minutes", type=float, help="SB3 PPO's wall time for 1M steps, for the figure")
    args = parser.parse_args()
    bench = json.loads(args.bench.read_text())
    print(
        f"| run | first eval >= {args.threshold:g} | wall min | sample | prepare | update | eval (foreground) "
        "| mean L | update floor min (1 / 2 threads) | sampling floor min |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    runs = [r for r in args.runs if (r / "metrics.csv").is_file()]
    for run in runs:
        a = analyse(run, args.threshold, bench)
        ph = a["phases_min"]
        reached = f"{a['steps']:,} steps" if a["reached"] else f"not by {a['steps']:,} steps"
        sampling = f"{a['sampling_floor_min']:.1f}" if a["sampling_floor_min"] is not None else "—"
        print(
            f"| {a['run']} | {reached} | {a['wall_min']:.1f} | {ph['time_sample']:.1f} | {ph['time_prepare']:.1f} "
            f"| {ph['time_update']:.1f} | {ph['time_eval']:.1f} | {a['mean_batches_used']:.1f} "
            f"| {a['update_floor_min']['1']:.1f} / {a['update_floor_min']['2']:.1f} | {sampling} |"
        )

    if args.plot:
        plot(runs, args.plot, args.threshold, args.sb3_minutes)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
