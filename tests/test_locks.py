"""One writer per run folder: a model's ``learn`` holds the folder's lock, as ``discrl train`` does."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from discrl import DISC, PPO
from discrl.cli import main
from discrl.locks import EXIT_BUSY, FolderBusy, FolderLock
from discrl.run_folder import RunPaths, read_rows


def _iterations(run: Path) -> list[int]:
    return [int(row["iteration"]) for row in read_rows(RunPaths(run).metrics)]


def test_learn_holds_the_run_folder_so_discrl_train_resume_is_refused_meanwhile(tmp_path: Path, tiny, capsys) -> None:
    run = tmp_path / "run"
    PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny).learn(128).close()
    model = PPO.load(RunPaths(run).latest, run_dir=run)
    seen: list[int] = []

    def resume_meanwhile(m, row) -> None:  # noqa: ANN001 - the callback's (model, row)
        seen.append(main(["train", "--resume", str(run), "--stop-after", "512", "--no-progress"]))
        with pytest.raises(FolderBusy, match=f"in use by pid {os.getpid()}"):
            FolderLock(RunPaths(run).lock).acquire()

    model.learn(128, callback=resume_meanwhile, reset_num_timesteps=False)
    assert seen == [EXIT_BUSY, EXIT_BUSY]
    err = capsys.readouterr().err
    assert f"{run} is in use by pid {os.getpid()}" in err
    assert _iterations(run) == [1, 2, 3, 4]  # the refused resumes wrote nothing
    FolderLock(RunPaths(run).lock).acquire().release()  # learn let go when it returned
    model.close()


def test_a_second_model_cannot_train_in_a_folder_that_another_model_trains_in(tmp_path: Path, tiny) -> None:
    run = tmp_path / "run"
    first = DISC("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny)
    second = DISC("Pendulum-v1", seed=1, run_dir=run, tensorboard=False, **tiny)
    refusals: list[str] = []

    def second_meanwhile(m, row) -> None:  # noqa: ANN001
        with pytest.raises(FolderBusy) as caught:
            second.learn(64)
        refusals.append(str(caught.value))

    first.learn(128, callback=second_meanwhile)
    assert len(refusals) == 2 and all(f"{run} is in use by pid {os.getpid()}" in r for r in refusals)
    assert _iterations(run) == [1, 2] and second.num_timesteps == 0
    first.close()
    second.learn(64)  # once the first has finished, the folder is free (here it would be a second run's rows)
    second.close()


def test_a_folder_that_another_process_holds_is_refused_before_anything_is_written(tmp_path: Path, tiny,
                                                                                      processes) -> None:
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; from discrl.locks import FolderLock; "
                               f"FolderLock(Path({str(RunPaths(run).lock)!r})).acquire(); print('held', flush=True); "
                               "time.sleep(60)"],
        stdout=subprocess.PIPE, text=True)
    processes.append(holder)
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    model = PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny)
    with pytest.raises(FolderBusy, match=f"in use by pid {holder.pid} "):
        model.learn(128)
    assert model.num_timesteps == 0 and sorted(p.name for p in run.iterdir()) == [".lock"]
    holder.kill()
    holder.wait(timeout=30)
    model.learn(128)  # the kernel let the lock go with the process
    assert _iterations(run) == [1, 2]
    model.close()


def test_a_lent_hold_nests_and_its_nested_release_keeps_it(tmp_path: Path) -> None:
    path = tmp_path / "run" / ".lock"
    outer = FolderLock(path, nests=True).acquire()
    inner = FolderLock(path).acquire()  # as the model that discrl train builds
    inner.release()
    other = subprocess.run([sys.executable, "-c", "from pathlib import Path; from discrl.locks import FolderLock; "
                            f"FolderLock(Path({str(path)!r})).acquire()"], capture_output=True, text=True)
    assert other.returncode == 1 and "FolderBusy" in other.stderr  # the outer hold is still there
    outer.release()
    FolderLock(path).acquire().release()
