"""Bring the campaign's and the peers' runs into docs/results/ and redraw their figures, tables and the report.

Usage: python experiments/collect.py [--campaign ~/campaign] [--docs docs/results] [--resume checkpoints/campaign]

- ``CAMPAIGN/NAME/RUN`` goes to ``DOCS/campaign/NAME/runs/RUN``; ``CAMPAIGN/peers/TASK/RUN`` to
  ``DOCS/peers/runs/RUN`` (``CAMPAIGN/code`` is the pinned checkout, not runs).
- A live run's config.json, metrics.csv and eval.csv replace the committed copy only when the live run
  is the same run (algorithm, task, schedule, the settings that change learning) and has got at least
  as far. A run restarted from nothing on a new machine so keeps its committed, longer copy until it
  passes it. Training is deterministic on the same floating-point kernels, so there the rerun repeats
  the committed rows; on a CPU with another instruction set (AVX2 against AVX512) it is another
  trajectory from its first batch on, and the line says from which step the two differ. Such a
  committed copy is not lost when the rerun passes it: it moves to ``NAME_earlier/runs/RUN`` beside
  its folder (``NAME_earlier2`` if that is taken), so the figures quoted from it stay reproducible.
- A live campaign run (a finished one too, a peer's too) is also packed (``discrl pack``: its CSVs and
  latest.pt without the replay store's samples, which a resume samples again; an off-policy peer's replay buffer
  as the actions that filled it) into ``RESUME/NAME/RUN`` (default ``checkpoints/campaign`` in this checkout),
  whether or not its rows replaced the committed copy: that folder is where it stands, and experiments/campaign.sh
  puts a run back from it when the run's own folder is gone or behind, so a new machine loses no more than the
  steps since the stop. A finished run stays packed, so that on a new machine the sweep that holds it counts it
  done instead of training it again from nothing; a run that cannot pack yet (a discrl before the sampling log)
  keeps its earlier packed copy, if any.
- A ``discrl tune`` folder (``CAMPAIGN/NAME`` with a ``tune.json`` or ``tune.db``) goes to ``DOCS/tune/NAME``: what
  the tune hands back (``trials.md``, ``trials.csv``, ``tune.json``, ``best.toml``, ``figures/``) and each trial's
  small files under ``trials/``, for ``discrl plot`` and ``status``; its SQLite study is copied to
  ``RESUME/NAME/tune.db``, where experiments/campaign.sh puts it back. Trials are not packed, and they stay out of
  the report: a trial is a search's probe at a short budget, not a result at the paper's.
- Every figure and table is drawn from the committed copies, so the runs whose folders are gone stay in:
  each folder's curves, diagnostics and table.md; ``TASK_all.png`` for a task whose runs sit in more than
  one campaign folder (Ant-v5 with PPO-AMBER, Humanoid-v5 with the ablations); each peers' task against
  steps and wall-clock time; and ``discrl report`` over all of DOCS into ``DOCS/report``, with the results
  page ``DOCS.md`` (docs/results.md) and its prose from ``DOCS/notes``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import re
import shutil
from pathlib import Path

from make_results import RUN_FILES, draw

from discrl.analysis.plotting import plot_runs
from discrl.analysis.report import write_report
from discrl.analysis.runs import find_runs, run_label
from discrl.common.config import differing_settings
from discrl.peers.packing import pack_checkpoint
from discrl.training.checkpoint import CheckpointError, read_checkpoint
from discrl.training.resample import PackError, pack_run_folder
from discrl.training.run_folder import TIMING_COLUMNS, RunPaths, last_step, read_rows

PEERS_TITLE = "{env}, 300k steps, seed 0: DISC, PPO and the SB3 peers"


def differences(live: Path, committed: Path) -> list[str]:
    """What makes ``live`` another run than ``committed``: its algorithm, task, schedule or a setting that
    changes learning (versions, threads and the like aside)."""
    if not (committed / "config.json").is_file():
        return []
    a, b = (json.loads((p / "config.json").read_text()) for p in (live, committed))
    keys = [k for k in ("algo", "env_id", "schedule_timesteps") if a.get(k) != b.get(k)]
    return keys + differing_settings(a.get("settings", {}), b.get("settings", {}))


def first_difference(live: Path, committed: Path) -> tuple[int, str] | None:
    """The ``global_step`` and column of the first metrics row where the two runs differ, over the columns
    both files have outside the clock's; None where they agree over the rows both have."""
    for a, b in zip(*(read_rows(RunPaths(p).metrics, ("global_step",)) for p in (live, committed))):
        column = next((k for k in a if k in b and k not in TIMING_COLUMNS and a[k] != b[k]), None)
        if column is not None:
            return int(float(a["global_step"])), column
    return None


def set_aside(dest: Path) -> Path:
    """Where the committed copy ``dest`` (``FOLDER/runs/RUN``) of another trajectory goes before a live run
    replaces it: ``FOLDER_earlier/runs/RUN``, or ``FOLDER_earlier2`` and so on where that is taken."""
    folder = dest.parents[1]
    for n in itertools.count(1):
        aside = folder.with_name(f"{folder.name}_earlier{n if n > 1 else ''}") / "runs" / dest.name
        if not aside.exists():
            return aside
    raise AssertionError("unreachable")


def sync(live: list[Path], runs_dir: Path) -> list[str]:
    """Copy each live run's small files into ``runs_dir/RUN`` unless the committed copy is further along
    or another run (other settings) under the same name."""
    lines = []
    for run in live:
        dest = runs_dir / run.name
        mine, kept = last_step(RunPaths(run).metrics), last_step(RunPaths(dest).metrics)
        differ = differences(run, dest)
        if differ:
            lines.append(f"refused {run}: its {', '.join(differ)} differ from {dest}'s; move one of them")
            continue
        differ_at = first_difference(run, dest)
        other = (f"; another trajectory: the rows differ from step {differ_at[0]:,} on ({differ_at[1]})"
                 if differ_at is not None else "")
        if kept > mine:
            lines.append(f"kept    {dest} ({kept:,} steps; the live run has {mine:,}{other})")
            continue
        if differ_at is not None and kept:  # another trajectory: the committed one stays, beside
            aside = set_aside(dest)
            shutil.copytree(dest, aside)
            other += f"; the committed copy set aside in {aside}"
        dest.mkdir(parents=True, exist_ok=True)
        for name in RUN_FILES:
            shutil.copy(run / name, dest / name)
        lines.append(f"copied  {run} -> {dest} ({mine:,} steps; was {kept:,}{other})")
    return lines


def _checkpoint_step(path: Path) -> int:
    """The step of a checkpoint (-1 where none reads)."""
    try:
        return int(read_checkpoint(path, tensors=False, trusted=True)["num_timesteps"])
    except (OSError, CheckpointError):
        return -1


def pack_into(run: Path, dest: Path) -> str | None:
    """``dest``: the live run packed (``discrl pack``), so that a new machine goes on from it (experiments/
    campaign.sh restores it), unless ``dest`` has got as far (a rerun from nothing, or a run not yet at its first
    checkpoint, leaves it); a peer's by its own rule (``discrl.peers.packing``). A finished run stays packed too:
    restored on a new machine, its checkpoint at the target tells the sweep it is done, where a missing folder
    would start it over from nothing.
    The line to say, if any."""
    mine, kept = _checkpoint_step(RunPaths(run).latest), _checkpoint_step(RunPaths(dest).latest)
    if kept >= mine:
        return f"kept    {dest} (step {kept:,}; {run}'s latest.pt is at {max(mine, 0):,})" if kept >= 0 else None
    try:
        # our own runs (trusted); the pack is data only
        state, size = pack_run_folder(run, dest, trusted=True, packer=pack_checkpoint)
    except (PackError, CheckpointError) as exc:  # nothing written: dest, if any, stays whole as it was
        return f"not packed {run}: {exc}"
    return f"packed  {run} -> {dest} (step {state['num_timesteps']:,}, {size / 2**20:.1f} MiB)"


TUNE_FILES = ("trials.md", "trials.csv", "tune.json", "best.toml")  # what discrl tune hands back, beside figures/


def is_tune(folder: Path) -> bool:
    """Whether a campaign folder is a ``discrl tune``'s (its trials are run folders too)."""
    return (folder / "tune.json").is_file() or (folder / "tune.db").is_file()


def sync_tune(folder: Path, dest: Path, resume: Path) -> list[str]:
    """A tune's hand-back files and its trials' small files into ``dest``; its SQLite study into ``resume``."""
    dest.mkdir(parents=True, exist_ok=True)
    lines = sync(find_runs([folder]), dest / "trials")
    for name in TUNE_FILES:
        if (folder / name).is_file():
            shutil.copy(folder / name, dest / name)
    for figure in sorted((folder / "figures").glob("*.png")):
        (dest / "figures").mkdir(exist_ok=True)
        shutil.copy(figure, dest / "figures" / figure.name)
    if (folder / "tune.db").is_file():
        resume.mkdir(parents=True, exist_ok=True)
        shutil.copy(folder / "tune.db", resume / "tune.db")
        lines.append(f"copied  {folder / 'tune.db'} -> {resume / 'tune.db'}")
    return lines + [f"copied  {folder}'s tables, best.toml and figures -> {dest}"]


def report_runs(docs: Path) -> list[Path]:
    """The committed runs that the report reads: all under ``docs`` but the tunes' trials."""
    return [run for run in find_runs([docs]) if run.relative_to(docs).parts[0] != "tune"]


def by_task(runs: list[Path]) -> dict[str, list[Path]]:
    """Runs by their task (its env_kwargs included), each config.json read once."""
    tasks: dict[str, list[Path]] = {}
    for run in runs:
        tasks.setdefault(run_label(run)[0], []).append(run)
    return dict(sorted(tasks.items()))


def file_name(task: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", task).strip("_")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaign", type=Path, default=Path.home() / "campaign")
    parser.add_argument("--docs", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "results")
    parser.add_argument("--resume", type=Path, default=Path(__file__).resolve().parents[1] / "checkpoints" / "campaign",
                        help="where each campaign run is packed (experiments/campaign.sh's RESUME)")
    args = parser.parse_args()
    campaign, peers = args.docs / "campaign", args.docs / "peers"

    live = sorted(d for d in args.campaign.iterdir() if d.is_dir()) if args.campaign.is_dir() else []
    for folder in live:
        if folder.name == "code":
            continue
        if is_tune(folder):
            print("\n".join(sync_tune(folder, args.docs / "tune" / folder.name, args.resume / folder.name)))
        elif folder.name == "peers":
            for task in sorted(p for p in folder.iterdir() if p.is_dir()):
                print("\n".join(sync(find_runs([task]), peers / "runs")))
        else:
            print("\n".join(sync(find_runs([folder]), campaign / folder.name / "runs")))
            for run in find_runs([folder]):
                line = pack_into(run, args.resume / folder.name / run.name)
                if line:
                    print(line)

    folders_of: dict[str, list[list[Path]]] = {}  # a task's runs in each campaign folder
    for folder in sorted(p for p in campaign.iterdir() if (p / "runs").is_dir()) if campaign.is_dir() else []:
        runs = find_runs([folder / "runs"])
        draw(runs, folder)
        if "_earlier" in folder.name:  # a trajectory set aside: its own figures, not in TASK_all.png twice
            continue
        for task, members in by_task(runs).items():
            folders_of.setdefault(task, []).append(members)
    for task, folders in folders_of.items():
        if len(folders) > 1:
            plot_runs([r for runs in folders for r in runs], campaign / f"{file_name(task)}_all.png",
                      title=f"{task}: every campaign run")

    if (peers / "runs").is_dir():
        runs = find_runs([peers / "runs"])
        draw(runs, peers)
        for task, members in by_task(runs).items():
            plot_runs(members, peers / f"{file_name(task)}_steps_and_wall.png",
                      title=PEERS_TITLE.format(env=task), against=("steps", "wall"))
    for aside in sorted(args.docs.glob("peers_earlier*")):  # peers' trajectories set aside
        if (aside / "runs").is_dir():
            draw(find_runs([aside / "runs"]), aside)

    page = args.docs.parent / f"{args.docs.name}.md"  # docs/results.md, the results page
    for path in write_report(report_runs(args.docs), args.docs / "report", page=page, notes=args.docs / "notes"):
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
