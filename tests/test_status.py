"""discrl status on hand-made run folders: the state, the target, the speed and the time to go."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from discrl.cli import main
from discrl.common.locks import FolderLock
from discrl.sweeps.status import find_run_folders, run_status, status_markdown
from discrl.training.run_folder import RunPaths


def _run(folder: Path, steps: list[int], wall: list[float], schedule: int = 20480) -> RunPaths:
    paths = RunPaths(folder)
    paths.checkpoints.mkdir(parents=True)
    paths.config.write_text(json.dumps({"algo": "disc", "env_id": "Hopper-v5", "schedule_timesteps": schedule}))
    paths.metrics.write_text("iteration,global_step,wall_time\n"
                             + "".join(f"{i},{s},{w}\n" for i, (s, w) in enumerate(zip(steps, wall), 1)))
    paths.eval.write_text("global_step,iteration,eval_return,episode_returns\n"
                          + "".join(f"{s},{i},{100.0 * i},x\n" for i, s in enumerate(steps, 1)))
    return paths


def test_a_running_run_its_speed_over_the_last_rows_and_the_time_to_its_target(tmp_path: Path) -> None:
    steps = [2048 * k for k in range(1, 31)]
    wall = [100.0 * k for k in range(1, 11)] + [1000.0 + 10.0 * k for k in range(1, 21)]  # a slow start
    paths = _run(tmp_path / "r", steps, wall, schedule=100_000)
    with FolderLock(paths.lock):  # held by this (live) process, as a discrl train holds it
        s = run_status(paths.root)
    assert s.state == "running" and s.steps == 61_440 and s.target == 100_000
    assert s.steps_per_second == pytest.approx(2048 / 10.0)  # the last 20 intervals, not the slow start
    assert s.eta_s == pytest.approx((100_000 - 61_440) / 204.8)
    assert (s.last_eval, s.best_eval) == (3000.0, 3000.0)


def test_done_stopped_failed_and_a_lock_left_by_a_process_that_ended(tmp_path: Path) -> None:
    done = _run(tmp_path / "done", [10240, 20480], [1.0, 2.0])
    stopped = _run(tmp_path / "stopped", [10240], [1.0])
    stopped.latest.write_bytes(b"x")
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stopped.lock.write_text(f"pid {ended.stdout.strip()} on {socket.gethostname()} since then\n")
    failed = _run(tmp_path / "failed", [10240], [1.0])
    failed.error.write_text("Traceback ...")
    bare = _run(tmp_path / "bare", [10240], [1.0])
    fresh = _run(tmp_path / "fresh", [], [])  # its folder made, no row written yet
    states = {p.root.name: run_status(p.root).state for p in (done, stopped, failed, bare, fresh)}
    assert states == {"done": "done", "stopped": "stopped", "failed": "failed", "bare": "stopped (no checkpoint)",
                      "fresh": "not started"}
    assert run_status(stopped.root).eta_s is None  # no time to go for a run that is not running
    assert run_status(fresh.root).last_row_age_s is None


def test_without_proc_locks_the_pid_in_the_lock_file_tells_a_live_holder_from_one_that_ended(
        tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    import discrl.sweeps.status as status

    monkeypatch.setattr(status, "_held", lambda lock, table=None: None)  # as where /proc/locks cannot be read
    paths = _run(tmp_path / "r", [10240], [1.0])
    paths.latest.write_bytes(b"x")
    ended = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    states = {}
    for name, pid in (("ended", ended.stdout.strip()), ("this process", os.getpid()), ("init", 1)):
        paths.lock.write_text(f"pid {pid} on {socket.gethostname()} since then\n")
        states[name] = run_status(paths.root).state
    assert states == {"ended": "stopped", "this process": "running", "init": "running"}  # init: alive, another's


def test_the_table_row_of_a_running_run_and_the_age_of_its_last_row(tmp_path: Path) -> None:
    paths = _run(tmp_path / "r", [2048, 4096, 6144], [10.0, 20.0, 30.0], schedule=20480)
    paths.eval.write_text("global_step,iteration,eval_return,episode_returns\n"
                          "2048,1,500.0,x\n4096,2,900.0,x\n6144,3,700.0,x\n")
    os.utime(paths.metrics, (1_000.0, 1_000.0))  # the last row written at t = 1000 s
    with FolderLock(paths.lock):
        s = run_status(paths.root, now=8_200.0)
    assert s.last_row_age_s == 7_200.0
    assert (s.last_eval, s.best_eval) == (700.0, 900.0)
    # 4,096 steps in 20 s: 204.8 steps/s; 14,336 steps to go: 70 s
    assert status_markdown([s]).splitlines()[2] == (
        f"| {paths.root.resolve()} | running | 6,144 of 20,480 (30%) | 205 | 70 s | 700.0 | 900.0 | 2.0 h ago |")
    not_running = run_status(paths.root, now=1_030.0)
    assert status_markdown([not_running]).splitlines()[2].endswith(
        "| stopped (no checkpoint) | 6,144 of 20,480 (30%) | 205 | — | 700.0 | 900.0 | 30 s ago |")


def test_a_run_stopped_at_its_own_stop_after_is_done(tmp_path: Path) -> None:
    paths = _run(tmp_path / "r", [10240], [1.0], schedule=20480)
    paths.latest.write_bytes(b"x")
    assert run_status(paths.root).state == "stopped"  # an older config.json: the schedule is the target
    config = json.loads(paths.config.read_text())
    paths.config.write_text(json.dumps({**config, "target_timesteps": 10240}))  # train --stop-after 10240
    assert (run_status(paths.root).state, run_status(paths.root).target) == ("done", 10240)


def test_a_sweep_s_target_and_another_host_s_lock(tmp_path: Path) -> None:
    run = _run(tmp_path / "sweep" / "disc_Hopper-v5_s0", [10240], [1.0], schedule=10_000_000)
    (tmp_path / "sweep" / "sweep.json").write_text(json.dumps({"runs": {run.root.name: {"target": 2_000_000}}}))
    run.lock.write_text("pid 1 on node-7 since 2026-12-18T00:00:00+0000\n")
    s = run_status(run.root)
    assert s.target == 2_000_000 and s.state == "held on node-7"  # --stop-after's target, not the schedule's


def test_a_sweep_that_refused_a_finished_run_leaves_it_done(tmp_path: Path) -> None:
    run = _run(tmp_path / "sweep" / "ppo_Pendulum-v1_s0", [1024, 2048], [1.0, 2.0], schedule=2048)
    config = json.loads(run.config.read_text())
    run.config.write_text(json.dumps({**config, "target_timesteps": 2048}))
    for entry in ({"state": "refused", "target": 4096, "error": "runs on a schedule of 2,048 steps, not 4,096"},
                  {"state": "failed", "target": 4096, "error": "exit 2: runs on a schedule of 2,048 steps"}):
        (tmp_path / "sweep" / "sweep.json").write_text(json.dumps({"runs": {run.root.name: entry}}))
        s = run_status(run.root)
        assert (s.state, s.steps, s.target) == ("done", 2048, 2048)  # the run's own target, not the refused one's


def test_the_command_finds_the_runs_below_a_folder_and_refuses_an_empty_one(tmp_path: Path, capsys) -> None:
    _run(tmp_path / "a" / "disc_Hopper-v5_s0", [2048, 4096], [1.0, 3.0], schedule=8192)
    _run(tmp_path / "a" / "ppo_Hopper-v5_s0", [2048, 4096, 6144, 8192], [1.0, 2.0, 3.0, 4.0], schedule=8192)
    assert len(find_run_folders([tmp_path / "a"])) == 2
    assert main(["status", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    assert "disc_Hopper-v5_s0 | stopped (no checkpoint) | 4,096 of 8,192 (50%) | 1,024 |" in out
    assert "ppo_Hopper-v5_s0 | done | 8,192 of 8,192 (100%) | 2,048 |" in out
    assert main(["status", "--json", str(tmp_path / "a" / "ppo_Hopper-v5_s0"), str(tmp_path / "a")]) == 0
    listed = json.loads(capsys.readouterr().out)  # each run once, in the order named
    assert [(r["run"], r["state"], r["steps"], r["target"]) for r in listed] == [
        (str((tmp_path / "a" / "ppo_Hopper-v5_s0").resolve()), "done", 8192, 8192),
        (str((tmp_path / "a" / "disc_Hopper-v5_s0").resolve()), "stopped (no checkpoint)", 4096, 8192)]
    assert listed[1]["steps_per_second"] == pytest.approx(1024.0) and listed[1]["eta_s"] is None
    assert listed[1]["best_eval"] == 200.0 and listed[1]["algo"] == "disc" and "last_row_age_s" in listed[1]
    (tmp_path / "empty").mkdir()
    assert main(["status", str(tmp_path / "empty")]) == 2
    copies = tmp_path / "copies" / "runs" / "ppo_Hopper-v5_s0"  # a run's CSVs committed without its checkpoints
    copies.mkdir(parents=True)
    for name in ("config.json", "metrics.csv", "eval.csv"):
        (copies / name).write_bytes((tmp_path / "a" / "ppo_Hopper-v5_s0" / name).read_bytes())
    capsys.readouterr()
    assert main(["status", str(tmp_path / "copies")]) == 2
    assert "checkpoints/" in capsys.readouterr().err  # the reason, not "without config.json and metrics.csv"
    assert main(["status", str(copies)]) == 0  # named itself, a copy is still a run folder


@pytest.mark.skipif(not Path("/proc/locks").is_file(), reason="Linux's /proc/locks")
def test_what_a_lock_file_s_text_alone_does_not_make_running(tmp_path: Path) -> None:
    """A live pid in the text (a sweep that once took the lock and still runs) is not a holder."""
    paths = _run(tmp_path / "r", [2048], [1.0], schedule=20480)
    paths.latest.write_bytes(b"x")
    paths.lock.write_text(f"pid {os.getpid()} on {socket.gethostname()} since then\n")  # alive, holds nothing
    assert run_status(paths.root).state == "stopped"


@pytest.mark.skipif(not Path("/proc/locks").is_file(), reason="Linux's /proc/locks")
def test_a_lock_whose_device_proc_locks_names_otherwise_as_btrfs_does(tmp_path: Path) -> None:
    """On btrfs /proc/locks gives another device number than stat: the file's inode and the pid that the
    lock file names then tell the holder; the inode alone, with another pid, does not."""
    from discrl.sweeps.status import _held

    paths = _run(tmp_path / "r", [2048], [1.0])
    with FolderLock(paths.lock):
        ino = str(paths.lock.stat().st_ino)
        ours = [ln for ln in Path("/proc/locks").read_text().splitlines() if ln.split()[5].endswith(f":{ino}")]
        assert ours and _held(paths.lock) is True
        other_device = "\n".join(ln.replace(ln.split()[5], f"00:99:{ino}") for ln in ours)
        assert _held(paths.lock, other_device) is True
        assert _held(paths.lock, other_device.replace(f" {os.getpid()} ", " 1 ")) is False
    assert _held(paths.lock) is False


def test_a_resumed_run_s_old_error_a_peer_at_its_target_and_odd_folders(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    resumed = _run(tmp_path / "resumed", [2048, 4096], [1.0, 2.0])
    resumed.latest.write_bytes(b"x")
    resumed.error.write_text("an old failure")
    os.utime(resumed.error, (1.0, 1.0))  # older than the rows logged since
    assert run_status(resumed.root).state == "stopped"

    peer = _run(tmp_path / "peer", [2048 * k for k in range(1, 147)], [float(k) for k in range(1, 147)],
                schedule=300_000)  # SB3 stops at 300,000, a row every 2,048 steps: the last at 299,008
    config = json.loads(peer.config.read_text())
    peer.config.write_text(json.dumps({**config, "algo": "sb3-sac"}))
    assert run_status(peer.root).state == "done"
    half = _run(tmp_path / "half", [2048], [1.0], schedule=4096)  # --stop-after 2048 of 4096, or a stop there
    half.config.write_text(json.dumps({**config, "algo": "sb3-ppo", "schedule_timesteps": 4096}))
    half.latest.write_bytes(b"x")
    assert run_status(half.root).state == "stopped"  # its target is on a row's step: one row to go
    ours = _run(tmp_path / "ours", [2048 * k for k in range(1, 147)], [float(k) for k in range(1, 147)],
                schedule=300_000)
    ours.latest.write_bytes(b"x")
    assert run_status(ours.root).state == "stopped"  # ours end past the target: one iteration short is not done

    with ours.metrics.open("a") as f:
        f.write("147,3010")  # a row being written: no wall_time yet
    assert run_status(ours.root).steps == 2048 * 146

    monkeypatch.chdir(ours.root)
    assert run_status(Path(".")).run == ours.root.resolve()
    broken = _run(tmp_path / "broken", [2048], [1.0])
    broken.config.write_text("{not json")
    assert run_status(broken.root).state.startswith("unreadable")


def test_copies_of_a_run_s_csvs_below_a_folder_are_not_runs(tmp_path: Path) -> None:
    _run(tmp_path / "campaign" / "ant" / "disc_Ant-v5_s0", [2048], [1.0])
    copy = tmp_path / "campaign" / "code" / "docs" / "runs" / "disc_Ant-v5_s0"
    copy.mkdir(parents=True)
    for name in ("config.json", "metrics.csv", "eval.csv"):
        (copy / name).write_bytes((tmp_path / "campaign" / "ant" / "disc_Ant-v5_s0" / name).read_bytes())
    hidden = _run(tmp_path / "campaign" / ".venv" / "x" / "disc_Ant-v5_s0", [2048], [1.0])
    found = find_run_folders([tmp_path / "campaign"])
    assert found == [tmp_path / "campaign" / "ant" / "disc_Ant-v5_s0"]
    assert find_run_folders([copy, hidden.root]) == [copy, hidden.root]  # named: taken as they are
