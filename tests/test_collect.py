"""experiments/collect.py: a live run replaces its committed copy only once it has got as far."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

from discrl.training.run_folder import RunPaths, last_step

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _collect():
    sys.path.insert(0, str(EXPERIMENTS))
    try:
        return importlib.import_module("collect")
    finally:
        sys.path.remove(str(EXPERIMENTS))


def _run(folder: Path, steps: int, tag: str, kl: float = 0.01) -> Path:
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(f'{{"tag": "{tag}"}}')
    rows = "".join(f"{k},{2048 * k},{kl * k!r},{len(tag) * k}\n" for k in range(1, steps // 2048 + 1))
    (folder / "metrics.csv").write_text("iteration,global_step,kl,wall_time\n" + rows)
    (folder / "eval.csv").write_text("global_step,eval_return\n")
    return folder


def test_a_restarted_run_keeps_the_longer_committed_copy_until_it_passes_it(tmp_path: Path) -> None:
    collect = _collect()
    committed = tmp_path / "docs" / "runs"
    _run(committed / "disc_Humanoid-v5_s0", 20480, "old machine")
    live = _run(tmp_path / "live" / "disc_Humanoid-v5_s0", 4096, "rerun")
    new = _run(tmp_path / "live" / "ppo_Humanoid-v5_s0", 2048, "new")

    lines = collect.sync([live, new], committed)
    assert lines[0].startswith("kept") and "20,480 steps; the live run has 4,096" in lines[0]
    assert (committed / "disc_Humanoid-v5_s0" / "config.json").read_text() == '{"tag": "old machine"}'
    assert lines[1].startswith("copied") and last_step(RunPaths(committed / "ppo_Humanoid-v5_s0").metrics) == 2048

    live_on = tmp_path / "later" / "disc_Humanoid-v5_s0"
    _run(live_on, 22528, "rerun, further")
    assert collect.sync([live_on], committed)[0].startswith("copied")
    assert last_step(RunPaths(committed / "disc_Humanoid-v5_s0").metrics) == 22528
    assert last_step(RunPaths(tmp_path / "nowhere").metrics) == 0


def test_collect_says_from_which_step_a_rerun_is_another_trajectory(tmp_path: Path) -> None:
    collect = _collect()
    committed = _run(tmp_path / "docs" / "runs" / "disc_Humanoid-v5_s0", 8192, "AVX512 machine")
    repeat = _run(tmp_path / "same" / "disc_Humanoid-v5_s0", 4096, "same kernels, other clock")
    assert collect.first_difference(repeat, committed) is None
    assert "trajectory" not in collect.sync([repeat], committed.parent)[0]

    other = _run(tmp_path / "avx2" / "disc_Humanoid-v5_s0", 10240, "AVX2 machine")
    with (other / "metrics.csv").open("r+") as f:
        text = f.read().replace("4096,0.02,", "4096,0.020000001,")
        f.seek(0)
        f.write(text)
    assert collect.first_difference(other, committed) == (4096, "kl")
    line = collect.sync([other], committed.parent)[0]
    assert line.startswith("copied") and "another trajectory: the rows differ from step 4,096 on (kl)" in line
    aside = tmp_path / "docs_earlier" / "runs" / "disc_Humanoid-v5_s0"  # the committed trajectory, kept beside
    assert line.endswith(f"; the committed copy set aside in {aside})")
    assert (aside / "config.json").read_text() == '{"tag": "AVX512 machine"}'
    assert last_step(aside / "metrics.csv") == 8192
    assert last_step(RunPaths(committed).metrics) == 10240
    third = _run(tmp_path / "third" / "disc_Humanoid-v5_s0", 12288, "a third machine")
    (third / "metrics.csv").write_text((third / "metrics.csv").read_text().replace("2048,0.01,", "2048,0.5,"))
    assert "set aside in " + str(tmp_path / "docs_earlier2" / "runs") in collect.sync([third], committed.parent)[0]
    assert (aside / "config.json").read_text() == '{"tag": "AVX512 machine"}'  # the first one set aside stays

    older = _run(tmp_path / "older" / "disc_Humanoid-v5_s0", 2048, "written before a column was added")
    text = (older / "metrics.csv").read_text().replace("global_step,kl,", "global_step,").replace(",0.01,", ",")
    (older / "metrics.csv").write_text(text)
    assert text.splitlines()[0] == "iteration,global_step,wall_time" and text.splitlines()[1].startswith("1,2048,")
    assert collect.first_difference(repeat, older) is None  # a column only one of them has is no difference


def test_a_live_run_with_other_settings_or_a_cut_row_does_not_replace_the_committed_copy(tmp_path: Path) -> None:
    import json

    collect = _collect()
    committed = tmp_path / "docs" / "runs"
    kept = _run(committed / "disc_Hopper-v5_s0", 4096, "committed")
    (kept / "config.json").write_text(json.dumps({"algo": "disc", "env_id": "Hopper-v5",
                                                  "settings": {"lr": 3e-4, "torch_threads": 1}}))
    live = _run(tmp_path / "live" / "disc_Hopper-v5_s0", 8192, "live")
    (live / "config.json").write_text(json.dumps({"algo": "disc", "env_id": "Hopper-v5",
                                                  "settings": {"lr": 1e-3, "torch_threads": 1}}))
    line = collect.sync([live], committed)[0]
    assert line.startswith("refused") and "lr" in line
    assert last_step(RunPaths(kept).metrics) == 4096
    (live / "config.json").write_text(json.dumps({"algo": "disc", "env_id": "Hopper-v5",
                                                  "settings": {"lr": 3e-4, "torch_threads": 2}}))
    assert collect.sync([live], committed)[0].startswith("copied")  # threads do not change learning
    with (kept / "metrics.csv").open("a") as f:
        f.write("5")  # a row cut short, before its global_step: the last whole row counts
    assert last_step(RunPaths(kept).metrics) == 8192
    cut = _run(tmp_path / "cut" / "disc_Hopper-v5_s0", 6144, "cut")  # killed as it wrote the row at 8,192
    (cut / "config.json").write_text((live / "config.json").read_text())
    with (cut / "metrics.csv").open("a") as f:
        f.write("4,8192,0.04")
    line = collect.sync([cut], committed)[0]
    assert line.startswith("kept") and "8,192 steps; the live run has 6,144" in line, line
    assert (kept / "metrics.csv").read_text().endswith("\n4,8192,0.04,16\n5")  # the committed rows as they were


def test_a_live_run_that_can_go_on_is_packed_where_campaign_sh_restores_it(tmp_path: Path) -> None:
    """Whether or not its rows replace the committed copy, unless the packed folder has got as far; a finished
    run too, so that a sweep on a new machine counts it done; left whole when the run cannot pack."""
    import os
    import shutil
    import subprocess

    from discrl.training.checkpoint import read_checkpoint, write_checkpoint
    from discrl.training.resample import is_packed

    collect = _collect()
    live, resume = tmp_path / "live" / "disc_Hopper-v5_s0", tmp_path / "resume" / "disc_Hopper-v5_s0"
    args = ["train", "--algo", "disc", "--env", "Hopper-v5", "--timesteps", "1024", "--threads", "1", "--no-progress",
            "--out", str(live)]
    small = [x for item in ("n_steps=256", "epochs=1", "grad_steps=2", "minibatch_size=32", "eval_episodes=1",
                            "eval_max_steps=1000", "replay_batches=2") for x in ("--set", item)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    runner = Path(__file__).parent / "data" / "fault_runner.py"  # SIGTERM in iteration 2 (3): it stops after it

    def stop_in_the_next_iteration(*train: str) -> None:
        stopped = subprocess.run([sys.executable, str(runner), "term", "100", "--", *train], capture_output=True,
                                 env=env, timeout=240)
        assert stopped.returncode == 143, stopped.stderr

    subprocess.run([sys.executable, "-m", "discrl.cli", *args, *small, "--stop-after", "256"], check=True,
                   capture_output=True, env=env, timeout=240)  # stopped at 256, then on to 512:
    stop_in_the_next_iteration("train", "--resume", str(live), "--stop-after", "1024", "--no-progress")
    metrics = RunPaths(live).metrics.read_text()
    last = metrics.splitlines()[-1].split(",")
    RunPaths(live).metrics.write_text(metrics + ",".join(["3", "768", *last[2:]]) + "\n")  # a row past latest.pt
    line = collect.pack_into(live, resume)
    assert line is not None and line.startswith("packed") and "step 512" in line, line
    assert is_packed(read_checkpoint(RunPaths(resume).latest))
    assert last_step(RunPaths(resume).metrics) == 512  # its rows, to the checkpoint's step
    packed_bytes = RunPaths(resume).latest.read_bytes()

    behind = tmp_path / "rerun" / live.name  # a rerun from nothing, before its first checkpoint
    behind.mkdir(parents=True)
    shutil.copy(RunPaths(live).config, behind)
    assert collect.pack_into(behind, resume).startswith("kept")
    unlogged = read_checkpoint(RunPaths(live).latest)  # as one of a discrl before the log: it cannot pack yet
    write_checkpoint({**unlogged, "sampling_log": None}, RunPaths(live).latest)
    stop_in_the_next_iteration("train", "--resume", str(live), "--stop-after", "1024", "--no-progress")  # to 768
    line = collect.pack_into(live, resume)
    assert line is not None and "not packed" in line and "sampling log covers 1" in line, line
    assert RunPaths(resume).latest.read_bytes() == packed_bytes  # the one at 512 stays, whole
    subprocess.run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(live), "--stop-after", "1024",
                    "--no-progress"], check=True, capture_output=True, env=env, timeout=240)
    line = collect.pack_into(live, resume)
    assert line is not None and line.startswith("packed") and "step 1,024" in line, line  # finished: packed too,
    assert collect.pack_into(live, resume).startswith("kept")  # once
    sweep = tmp_path / "new_machine" / "sweep"  # its folder gone, put back as campaign.sh does: the sweep counts it
    restored = sweep / live.name  # done instead of training it again from nothing
    (restored / "checkpoints").mkdir(parents=True)
    for name in ("config.json", "metrics.csv", "eval.csv", "checkpoints/latest.pt"):
        shutil.copy(resume / name, restored / name)
    done = subprocess.run([sys.executable, "-m", "discrl.cli", "sweep", "--algo", "disc", "--env", "Hopper-v5",
                           "--seeds", "0", "--timesteps", "1024", "--threads", "1", *small, "--out", str(sweep)],
                          capture_output=True, text=True, env=env, timeout=240)
    assert done.returncode == 0 and f"done     {live.name} (at 1,024 steps)" in done.stdout, done.stdout + done.stderr
    assert RunPaths(restored).metrics.read_text() == RunPaths(resume).metrics.read_text()


def test_a_tune_goes_to_docs_tune_with_its_study_in_resume_and_stays_out_of_the_report(tmp_path: Path) -> None:
    collect = _collect()
    tune = tmp_path / "campaign" / "tune_hopper"
    for trial in ("trial_0000", "trial_0001"):
        (_run(tune / trial, 4096, trial) / "eval.csv").write_text("global_step,eval_return\n4096,1.0\n")
    (tune / "tune.db").write_bytes(b"SQLite format 3\0")
    for name in ("tune.json", "trials.md", "trials.csv", "best.toml"):
        (tune / name).write_text(name)
    (tune / "figures").mkdir()
    (tune / "figures" / "history.png").write_bytes(b"\x89PNG")
    assert collect.is_tune(tune) and not collect.is_tune(tmp_path / "campaign")
    docs, resume = tmp_path / "docs" / "results", tmp_path / "resume" / "tune_hopper"
    lines = collect.sync_tune(tune, docs / "tune" / "tune_hopper", resume)
    out = docs / "tune" / "tune_hopper"
    assert sum(line.startswith("copied") for line in lines) == 4, lines
    assert last_step(RunPaths(out / "trials" / "trial_0001").metrics) == 4096
    assert [(out / n).read_text() for n in ("tune.json", "trials.md", "trials.csv", "best.toml")] == \
        ["tune.json", "trials.md", "trials.csv", "best.toml"]
    assert (out / "figures" / "history.png").read_bytes() == b"\x89PNG"
    assert (resume / "tune.db").read_bytes() == b"SQLite format 3\0" and not (resume / "trial_0000").exists()
    result = _run(docs / "campaign" / "humanoid10m" / "runs" / "disc_Humanoid-v5_s0", 2048, "a result")
    (result / "eval.csv").write_text("global_step,eval_return\n2048,1.0\n")
    assert len(collect.find_runs([docs])) == 3  # the trials are run folders, which the report leaves out
    assert [r.name for r in collect.report_runs(docs)] == ["disc_Humanoid-v5_s0"]
