"""What ``discrl tune`` hands back, read from the study: the table of trials (``OUT/trials.md``,
``OUT/trials.csv``), the record of each trial's state (``OUT/tune.json``), the best trial's settings
(``OUT/best.toml``, which ``discrl train --config`` takes) and Optuna's figures (``OUT/figures/``).
"""

from __future__ import annotations

import csv
import json
import math
import os
import warnings
from pathlib import Path
from typing import Any

from discrl.sweeps.tune_space import TuneSpec
from discrl.sweeps.tune_trial import run_dir_of
from discrl.training.run_folder import RunPaths, last_step

__all__ = ["trial_rows", "write_table", "write_manifest", "best_toml", "write_best", "write_figures", "markdown"]

COLUMNS = ("trial", "state", "value", "steps", "run", "attempt", "error")


def _state(frozen: Any) -> str:
    return {"COMPLETE": "complete", "PRUNED": "pruned", "FAIL": "failed", "RUNNING": "running",
            "WAITING": "waiting"}.get(frozen.state.name, frozen.state.name.lower())


def trial_rows(study: Any, out: Path) -> list[dict[str, Any]]:
    """One row per trial: its number, state, objective (a pruned trial's last report), the steps its first run
    reached, its run folder, parameters, attempt and error; a retried failure is marked as retried."""
    spec = TuneSpec.from_attr(study.user_attrs["discrl"])
    trials = study.get_trials(deepcopy=False)
    retried = {t.user_attrs.get("retry_of"): t.number for t in trials}
    rows = []
    for t in trials:
        value = t.value
        if value is None and t.intermediate_values:
            value = t.intermediate_values[max(t.intermediate_values)]
        name = t.user_attrs.get("run_dir")
        run = run_dir_of(out, name, spec.seeds[0], spec.seeds) if name else None
        state = _state(t) if t.number not in retried else f"retried as {retried[t.number]}"
        rows.append({"trial": t.number, "state": state, "value": value,
                     "steps": last_step(RunPaths(run).metrics) if run is not None else 0,
                     "run": name or "", "attempt": t.user_attrs.get("attempt", 1),
                     "error": t.user_attrs.get("error", "") if t.state.name == "FAIL" else "", **t.params})
    return rows


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.4g}"
    return "" if value is None else str(value)


def markdown(rows: list[dict[str, Any]], params: list[str]) -> str:
    """The table of trials in Markdown, best value first (unfinished ones last)."""
    header = ["trial", "state", "value", *params, "steps", "run"]
    ordered = sorted(rows, key=lambda r: (r["value"] is None or r["state"] not in ("complete", "pruned"),
                                          -(r["value"] if r["value"] is not None else 0.0), r["trial"]))
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(_cell(r.get(c)) for c in header) + " |" for r in ordered]
    return "\n".join(lines)


def _atomic(path: Path, text: str) -> None:
    """Written whole or not at all: two drivers of one study may write it at once, from the same storage."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_table(study: Any, out: Path, params: list[str]) -> str:
    """``OUT/trials.md`` and ``OUT/trials.csv``; the Markdown table."""
    rows = trial_rows(study, out)
    table = markdown(rows, params)
    _atomic(out / "trials.md", table + "\n")
    tmp = out / f".trials.csv.{os.getpid()}.tmp"
    with tmp.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[*COLUMNS, *params], extrasaction="ignore")
        writer.writeheader()
        writer.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
    os.replace(tmp, out / "trials.csv")
    return table


def write_manifest(study: Any, out: Path) -> None:
    """``OUT/tune.json``: each trial's run folder, state (``complete``, ``pruned``, ``failed``, ``running``,
    ``waiting``, ``retried as N``), value, parameters and attempt, rewritten from the storage."""
    trials = {str(r["trial"]): {k: v for k, v in r.items() if k != "trial"} for r in trial_rows(study, out)}
    data = {"format": 1, "study": study.study_name, "trials": trials}
    _atomic(out / "tune.json", json.dumps(data, indent=1, sort_keys=True, default=str) + "\n")


def _toml_value(value: Any) -> str:
    """A TOML value: numbers, switches and names as they are; anything else as a string of JSON (as ``--set``
    reads a JSON object)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(value) if isinstance(value, int) else json.dumps(float(value))
    return json.dumps(value if isinstance(value, str) else json.dumps(value))


def best_toml(study: Any, threads: int) -> str | None:
    """The best complete trial as a config file of ``discrl train``; None without a complete trial."""
    from discrl.algorithms import settings_class
    from discrl.common.config import parse_overrides

    complete = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    if not complete:
        return None
    best = max(complete, key=lambda t: t.value)
    spec = TuneSpec.from_attr(study.user_attrs["discrl"])
    settings = {**parse_overrides(list(spec.overrides), settings_class(spec.algo)), **best.params}
    lines = [f"# trial {best.number} of study {study.study_name}: {spec.objective} {best.value:.6g} over seeds "
             f"{', '.join(map(str, spec.seeds))}", f"algo = {_toml_value(spec.algo)}",
             f"env = {_toml_value(spec.env_id)}", f"seed = {spec.seeds[0]}", f"timesteps = {spec.timesteps}"]
    if threads:
        lines.append(f"threads = {threads}")
    lines += ["", "[settings]", *(f"{k} = {_toml_value(v)}" for k, v in sorted(settings.items()))]
    return "\n".join(lines) + "\n"


def write_best(study: Any, out: Path, threads: int) -> Path | None:
    text = best_toml(study, threads)
    if text is None:
        return None
    _atomic(out / "best.toml", text)
    return out / "best.toml"


def write_figures(study: Any, out: Path) -> list[str]:
    """Optimisation history, parameter importance and slices as PNGs in ``OUT/figures``; one note per figure
    left out (too few complete trials or parameters)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from optuna.visualization import matplotlib as views

    from discrl.sweeps.tune_store import quiet_optuna

    complete = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    params = {name for t in complete for name in t.params}
    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    figures = {"history": lambda: views.plot_optimization_history(study),
               "slice": lambda: views.plot_slice(study),
               "importance": lambda: views.plot_param_importances(
                   study, evaluator=optuna.importance.PedAnovaImportanceEvaluator())}
    notes = []
    for name, draw in figures.items():
        if not complete or (name == "importance" and (len(complete) < 2 or len(params) < 2)):
            needs = "2 complete trials and 2 parameters" if name == "importance" else "a complete trial"
            notes.append(f"{name}.png left out: it needs {needs}")
            continue
        try:
            with quiet_optuna(), warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # matplotlib on a slice of one value
                axes = draw()
        except Exception as exc:  # too little variation for an importance, a plot Optuna cannot draw
            notes.append(f"{name}.png left out: {' '.join(str(exc).split())}")
            continue
        first = axes.flat[0] if hasattr(axes, "flat") else axes
        first.figure.savefig(folder / f"{name}.png", dpi=100, bbox_inches="tight")
        plt.close(first.figure)
    return notes
