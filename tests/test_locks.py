"""One writer and one run per run folder: a model's ``learn`` holds the folder's lock, as ``discrl train``
does, and writes only into a folder that is empty or holds its own run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from discrl import DISC, PPO
from discrl.cli import main
from discrl.common.config import SettingsError
from discrl.common.locks import FolderBusy, FolderLock, wait_for_lock
from discrl.training.run_folder import RunPaths, read_rows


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
    assert seen == [75, 75]  # EX_TEMPFAIL, the documented status of a busy folder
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
    with pytest.raises(SettingsError, match=r"holds a run of disc on Pendulum-v1 \(seed 0\)"):
        second.learn(64)  # once the first has finished the lock is free, but the folder holds the first's run
    second.close()


def test_a_folder_that_another_process_holds_is_refused_before_anything_is_written(tmp_path: Path, tiny,
                                                                                      processes) -> None:
    run = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from pathlib import Path; "
         "from discrl.common.locks import FolderLock; "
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


def test_discrl_train_into_a_folder_that_another_process_holds_exits_75_and_writes_nothing(tmp_path: Path) -> None:
    run = tmp_path / "run"
    with FolderLock(RunPaths(run).lock):  # another discrl train writes the folder
        refused = subprocess.run([sys.executable, "-m", "discrl.cli", "train", "--algo", "ppo", "--env", "Pendulum-v1",
                                  "--out", str(run), "--no-progress"], capture_output=True, text=True, timeout=300)
    assert refused.returncode == 75, refused.stderr
    (line,) = refused.stderr.splitlines()
    assert line.startswith(f"discrl: error: {run} is in use by pid {os.getpid()} on "), line
    assert sorted(p.name for p in run.iterdir()) == [".lock"]


def test_a_lent_hold_nests_and_its_nested_release_keeps_it(tmp_path: Path) -> None:
    path = tmp_path / "run" / ".lock"
    outer = FolderLock(path, nests=True).acquire()
    inner = FolderLock(path).acquire()  # as the model that discrl train builds
    inner.release()
    other = subprocess.run([sys.executable, "-c", "from pathlib import Path; "
                            "from discrl.common.locks import FolderLock; "
                            f"FolderLock(Path({str(path)!r})).acquire()"], capture_output=True, text=True)
    assert other.returncode == 1 and "FolderBusy" in other.stderr  # the outer hold is still there
    outer.release()
    FolderLock(path).acquire().release()


def test_a_lent_hold_is_lent_to_its_own_thread_only(tmp_path: Path) -> None:
    import threading

    path = tmp_path / "run" / ".lock"
    outer = FolderLock(path, nests=True).acquire()
    refused: list[BaseException] = []

    def elsewhere() -> None:  # e.g. a second model learning in another thread under discrl train
        try:
            FolderLock(path).acquire()
        except FolderBusy as exc:
            refused.append(exc)

    thread = threading.Thread(target=elsewhere)
    thread.start()
    thread.join(timeout=30)
    assert len(refused) == 1 and f"pid {os.getpid()}" in str(refused[0])
    FolderLock(path).acquire().release()  # its own thread still borrows it
    outer.release()


def _files(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*"))
            if p.is_file() and p.name != ".lock"}


def test_a_new_model_is_refused_a_folder_that_holds_another_run(tmp_path: Path, tiny) -> None:
    run = tmp_path / "run"
    PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny).learn(256).close()
    before = _files(run)
    for model in (DISC("Pendulum-v1", seed=7, run_dir=run, tensorboard=False, **tiny),  # another run
                  PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny)):  # the same run, from step 0
        with pytest.raises(SettingsError, match=rf"{run} holds .*discrl.Trainer.load\('{run}/checkpoints/latest.pt', "
                                                rf"run_dir='{run}'\); discrl train --resume\), or give this model"):
            model.learn(128)
        model.close()
    assert _files(run) == before  # neither its rows, nor config.json, nor its checkpoints were touched


def test_a_checkpoint_of_another_run_is_refused_a_folder_and_its_own_goes_on(tmp_path: Path, tiny) -> None:
    ours, other = tmp_path / "ours", tmp_path / "other"
    PPO("Pendulum-v1", seed=0, run_dir=ours, tensorboard=False, **tiny).learn(256).close()
    PPO("Pendulum-v1", seed=1, run_dir=other, tensorboard=False, **tiny).learn(192).close()
    before = _files(ours)
    stranger = PPO.load(RunPaths(other).latest, run_dir=ours)
    with pytest.raises(SettingsError, match="holds a run of ppo on Pendulum-v1 \\(seed 0\\).*\\(seed 1\\)"):
        stranger.learn(128, reset_num_timesteps=False)
    stranger.close()
    assert _files(ours) == before
    own = PPO.load(RunPaths(ours).final, run_dir=ours)  # its own run: goes on
    own.learn(128, reset_num_timesteps=False)
    own.close()
    again = PPO.load(RunPaths(ours).latest)  # a model that closed its folder, given it back where it stands
    again.run_dir = ours
    again.learn(64, reset_num_timesteps=False)
    again.close()
    assert _iterations(ours) == [1, 2, 3, 4, 5, 6, 7]


def test_a_writer_that_came_between_two_learn_calls_is_found_by_the_next(tmp_path: Path, tiny, capsys) -> None:
    run = tmp_path / "run"
    model = PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny)
    model.learn(128, schedule_timesteps=1024)  # the folder stays open in the model, its lock free until the next
    assert main(["train", "--resume", str(run), "--stop-after", "256", "--no-progress"]) == 0
    with pytest.raises(SettingsError, match="has rows to step 256 that another writer added since this model's "
                                            "last learn \\(it wrote to step 128\\)"):
        model.learn(64, reset_num_timesteps=False)
    model.close()
    assert [int(r["global_step"]) for r in read_rows(RunPaths(run).metrics)] == [64, 128, 192, 256]


def test_a_run_folder_without_config_json_still_resumes(tmp_path: Path, tiny, capsys) -> None:
    run = tmp_path / "run"
    PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny).learn(128, schedule_timesteps=1024).close()
    RunPaths(run).config.unlink()  # lost: no evidence that the rows are another run's
    assert main(["train", "--resume", str(run), "--stop-after", "256", "--no-progress"]) == 0, capsys.readouterr().err
    assert _iterations(run) == [1, 2, 3, 4]


def test_a_refusal_through_the_cli_is_one_line_and_status_2(tmp_path: Path, tiny, capsys) -> None:
    run = tmp_path / "run"
    PPO("Pendulum-v1", seed=0, run_dir=run, tensorboard=False, **tiny).learn(128, schedule_timesteps=1024).close()
    config = json.loads(RunPaths(run).config.read_text())
    config["settings"]["seed"] = 5  # as if another run had written it
    RunPaths(run).config.write_text(json.dumps(config))
    assert main(["train", "--resume", str(run), "--stop-after", "256", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("discrl: error: ") and "holds a run of ppo on Pendulum-v1 (seed 5)" in err[-1], err
    assert not any("Traceback" in line for line in err)
    assert not RunPaths(run).error.exists()


# ---------------------------------------------------------------- the lock itself, without a model


def test_a_refusal_names_the_folder_and_its_holder_or_another_process_when_none_is_written() -> None:
    path = Path("/data/runs/disc_s0/.lock")
    named = FolderBusy(path, "pid 12 on node7 since 2026-12-24T10:00:00+0000")
    assert str(named) == "/data/runs/disc_s0 is in use by pid 12 on node7 since 2026-12-24T10:00:00+0000"
    assert (named.path, named.holder) == (path, "pid 12 on node7 since 2026-12-24T10:00:00+0000")
    unnamed = FolderBusy(path, "")  # a holder that has not written its line yet
    assert str(unnamed) == "/data/runs/disc_s0 is in use by another process"
    assert unnamed.holder == ""


def test_the_lock_file_is_one_line_naming_pid_host_and_since_when_and_another_process_is_told_it(
        tmp_path: Path) -> None:
    import datetime
    import socket

    path = tmp_path / "run" / ".lock"
    with FolderLock(path) as lock:
        assert path.read_text() == lock.holder + "\n"
        *words, when = lock.holder.split(" ")
        assert words == ["pid", str(os.getpid()), "on", socket.gethostname(), "since"]
        started = datetime.datetime.strptime(when, "%Y-%m-%dT%H:%M:%S%z")
        assert abs(started.timestamp() - datetime.datetime.now().timestamp()) < 3600
        other = subprocess.run([sys.executable, "-c", "from pathlib import Path; "
                                "from discrl.common.locks import FolderLock, "
                                f"FolderBusy\ntry: FolderLock(Path({str(path)!r})).acquire()\n"
                                "except FolderBusy as exc: print(exc.holder)"], capture_output=True, text=True)
        assert other.stdout == lock.holder + "\n"


def test_a_lock_in_folders_that_do_not_exist_yet_creates_them(tmp_path: Path) -> None:
    path = tmp_path / "sweep" / "disc_s0" / ".lock"
    with FolderLock(path):
        assert path.is_file()


def test_two_folders_are_held_at_once_by_one_process(tmp_path: Path) -> None:
    with FolderLock(tmp_path / "a" / ".lock"), FolderLock(tmp_path / "b" / ".lock"), pytest.raises(FolderBusy):
        FolderLock(tmp_path / "a" / ".lock").acquire()


def test_a_release_of_a_lock_never_held_or_released_twice_does_nothing(tmp_path: Path) -> None:
    path = tmp_path / "run" / ".lock"
    FolderLock(path).release()
    lock = FolderLock(path).acquire()
    lock.release()
    lock.release()
    FolderLock(path).acquire().release()


def test_a_lock_lent_a_nested_hold_can_later_hold_the_folder_itself_and_let_it_go(tmp_path: Path) -> None:
    path = tmp_path / "run" / ".lock"
    outer = FolderLock(path, nests=True).acquire()
    model_lock = FolderLock(path)  # a model's, across two learn calls
    model_lock.acquire()
    model_lock.release()
    outer.release()
    model_lock.acquire()  # now nobody else holds it
    model_lock.release()
    with FolderLock(path):  # let go: free for anyone
        pass


def test_a_lock_whose_file_fails_to_close_is_still_let_go(tmp_path: Path) -> None:
    path = tmp_path / "run" / ".lock"
    lock = FolderLock(path).acquire()
    real = lock._handle

    class Failing:
        def close(self) -> None:
            real.close()
            raise OSError("stale file handle")

    lock._handle = Failing()
    lock.release()
    FolderLock(path).acquire().release()


def test_without_fcntl_the_holds_of_this_process_still_exclude_each_other(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setitem(sys.modules, "fcntl", None)  # `import fcntl` fails, as on Windows
    path = tmp_path / "run" / ".lock"
    lock = FolderLock(path).acquire()
    with pytest.raises(FolderBusy, match="in use by another process$"):
        FolderLock(path).acquire()
    lock.release()
    FolderLock(path).acquire().release()


def test_wait_for_lock_takes_a_free_lock_at_once_and_a_held_one_once_it_is_let_go(tmp_path: Path) -> None:
    import threading
    import time

    path = tmp_path / "run" / ".lock"
    free = wait_for_lock(path, time.monotonic() + 60, 0.01)
    assert isinstance(free, FolderLock) and free.path == path
    timer = threading.Timer(0.3, free.release)
    timer.start()
    waited = wait_for_lock(path, time.monotonic() + 60, 0.01)
    timer.join()
    assert waited is not None
    with pytest.raises(FolderBusy):
        FolderLock(path).acquire()  # the waiter holds it now
    waited.release()


def test_wait_for_lock_gives_up_at_the_deadline_or_when_asked_without_another_wait(tmp_path: Path,
                                                                                   monkeypatch) -> None:  # noqa: ANN001
    import discrl.common.locks as locks

    path = tmp_path / "run" / ".lock"
    held = FolderLock(path).acquire()
    sleeps: list[float] = []
    monkeypatch.setattr(locks.time, "sleep", sleeps.append)
    clock = iter([100.0, 100.0, 100.5, 101.0, 200.0])
    monkeypatch.setattr(locks.time, "monotonic", lambda: next(clock))
    assert wait_for_lock(path, deadline=100.0, poll_s=0.5) is None  # the clock reads the deadline itself
    assert sleeps == []
    asked: list[bool] = []
    assert wait_for_lock(path, deadline=150.0, poll_s=0.5, give_up=lambda: asked.append(True) or True) is None
    assert (asked, sleeps) == ([True], [])
    assert wait_for_lock(path, deadline=100.8, poll_s=0.5) is None  # 100.5: one wait of poll_s, then 101.0
    assert sleeps == [0.5]
    held.release()
