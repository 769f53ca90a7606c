"""``discrl sweep``: the plan, what it starts, skips and resumes, and how it stops."""

from __future__ import annotations

import csv
import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from discrl.cli import main
from discrl.sweeps.sweep import Job, SweepError, command, plan
from discrl.training.checkpoint import read_checkpoint, write_checkpoint

TINY = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_episodes=2", "eval_max_steps=400"]


def _sweep_args(out: Path, *extra: str) -> list[str]:
    args = ["sweep", "--algo", "disc", "--env", "Pendulum-v1", "--seeds", "0", "1", "--jobs", "2", "--out", str(out)]
    for item in TINY:
        args += ["--set", item]
    return [*args, *extra]


def _iterations(run: Path) -> list[int]:
    with (run / "metrics.csv").open() as f:
        return [int(r["iteration"]) for r in csv.DictReader(f)]


def test_the_plan_is_every_algorithm_task_and_seed_at_the_paper_s_budget(tmp_path: Path) -> None:
    jobs = plan(["disc", "ppo"], ["Hopper-v5", "HalfCheetah-v5", "Pendulum-v1"], [0, 1], tmp_path)
    assert len(jobs) == 12 and len({j.run_dir for j in jobs}) == 12
    budgets = {(j.env_id, j.timesteps, j.target) for j in jobs}
    assert budgets == {("Hopper-v5", 1_000_000, 1_000_000), ("HalfCheetah-v5", 3_000_000, 3_000_000),
                       ("Pendulum-v1", 1_000_000, 1_000_000)}  # not a paper task: 1M
    assert jobs[0].run_dir == tmp_path / "disc_Hopper-v5_s0" and jobs[1].run_dir == tmp_path / "disc_Hopper-v5_s1"
    capped = plan(["disc"], ["HalfCheetah-v5", "Hopper-v5"], [0], tmp_path, timesteps=None, stop_after=2_000_000)
    assert [(j.timesteps, j.target) for j in capped] == [(3_000_000, 2_000_000), (1_000_000, 1_000_000)]
    assert len(plan(["disc", "disc"], ["Hopper-v5"] * 2, [0, 0, 1], tmp_path)) == 2  # one folder, one writer


def test_a_job_starts_resumes_or_is_done(tmp_path: Path) -> None:
    job = Job("ppo", "Hopper-v5", 2, 1_000_000, 500_000, tmp_path / "ppo_Hopper-v5_s2")
    args = command(job, ["lr=1e-4"], threads=3)
    assert args is not None and args[args.index("--stop-after") + 1] == "500000"
    assert args[args.index("--threads") + 1] == "3" and args[args.index("--timesteps") + 1] == "1000000"
    assert args[args.index("--set") + 1] == "lr=1e-4" and args[args.index("--seed") + 1] == "2"
    job.run_dir.mkdir()
    (job.run_dir / "metrics.csv").write_text("iteration,global_step\n1,2048\n")
    with pytest.raises(SweepError, match="holds no run"):  # rows without a config.json: not a run of discrl's
        command(job, [], threads=1)
    from discrl import PPOSettings

    config = {"algo": "ppo", "env_id": "Hopper-v5", "settings": PPOSettings(lr=1e-4).to_dict()}
    (job.run_dir / "config.json").write_text(json.dumps({**config, "schedule_timesteps": 1_000_000}))
    resume = ["--resume", str(job.run_dir), "--stop-after", "500000"]
    assert command(job, ["lr=1e-4"], threads=1)[-4:] == resume  # killed before its first checkpoint: started over
    rows = "".join(f"{i},{2048 * i}\n" for i in range(1, 61))
    (job.run_dir / "metrics.csv").write_text("iteration,global_step\n" + rows)
    with pytest.raises(SweepError, match="rows to iteration 60 but no checkpoint, though one was due at iteration 50"):
        command(job, ["lr=1e-4"], threads=1)  # its checkpoints were lost: never started over
    (job.run_dir / "metrics.csv").write_text("iteration,global_step\n1,2048\n")
    with pytest.raises(SweepError, match=r"other settings \(lr\)"):
        command(job, [], threads=1)
    (job.run_dir / "config.json").write_text(json.dumps({**config, "schedule_timesteps": 2_000_000}))
    with pytest.raises(SweepError, match="schedule of 2,000,000 steps"):
        command(job, ["lr=1e-4"], threads=1)
    (job.run_dir / "checkpoints").mkdir()
    (job.run_dir / "checkpoints" / "final.pt").write_bytes(b"x")
    with pytest.raises(SweepError, match="has checkpoints/final.pt but no checkpoints/latest.pt"):
        command(job, ["lr=1e-4"], threads=1)  # a run that ended: never started over
    (job.run_dir / "checkpoints" / "final.pt").unlink()
    latest = job.run_dir / "checkpoints" / "latest.pt"

    settings = PPOSettings(lr=1e-4).to_dict()
    write_checkpoint({"schedule_timesteps": 2_000_000, "target_timesteps": 2_000_000, "num_timesteps": 4096,
                      "settings": settings}, latest)
    with pytest.raises(SweepError, match="schedule of 2,000,000 steps, not 1,000,000"):
        command(job, ["lr=1e-4"], threads=1)  # resuming would anneal the learning rate on another schedule
    write_checkpoint({"schedule_timesteps": 1_000_000, "target_timesteps": 500_000, "num_timesteps": 4096,
                      "settings": settings}, latest)
    (job.run_dir / "metrics.csv").write_text("iteration,global_step\n1,2048\n2,4096\n3,")  # a cut last row
    args = command(job, ["lr=1e-4"], threads=1)
    assert args is not None and args[-4:] == ["--resume", str(job.run_dir), "--stop-after", "500000"]
    assert "--set" not in args  # a resumed run keeps its own settings
    with pytest.raises(SweepError, match=r"other settings \(lr\)"):
        command(job, [], threads=1)  # the sweep now asks for the default lr: not the run it started
    (job.run_dir / "metrics.csv").write_text("iteration,global_step\n1,499712\n2,501760\n")
    assert command(job, ["lr=1e-4"], threads=1) is not None  # the rows are there, the checkpoint is not: go on
    write_checkpoint({"schedule_timesteps": 1_000_000, "target_timesteps": 500_000, "num_timesteps": 501_760,
                      "settings": settings}, latest)
    assert command(job, ["lr=1e-4"], threads=1) is None


def test_a_sweep_runs_skips_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sweep"
    assert main(_sweep_args(out, "--timesteps", "192", "--stop-after", "64")) == 0
    text = capsys.readouterr().out
    assert text.count("start ") == 2 and text.count("finished") == 2
    assert re.search(r"\| Pendulum-v1 \| DISC \([^|]*\) \| 2 \| 64 \|", text), text  # DISC with TINY's settings
    assert main(_sweep_args(out, "--timesteps", "192", "--stop-after", "64")) == 0
    assert capsys.readouterr().out.count("done ") == 2  # nothing run twice
    assert main(_sweep_args(out, "--timesteps", "256")) == 1  # a mistyped schedule: refused, nothing started
    text = capsys.readouterr().out
    assert text.count("REFUSED  disc_Pendulum-v1_s") == 2 and "give --timesteps 192" in text, text
    assert "2 of 2 not started as they stand" in text and "start " not in text and "resume " not in text
    manifest = json.loads((out / "sweep.json").read_text())["runs"]
    assert {r["state"] for r in manifest.values()} == {"refused"}
    assert main(_sweep_args(out, "--timesteps", "192")) == 0  # the arguments mended: looked at again, resumed
    assert capsys.readouterr().out.count("resume ") == 2
    for seed in (0, 1):
        assert _iterations(out / f"disc_Pendulum-v1_s{seed}") == [1, 2, 3]
    log = (out / "disc_Pendulum-v1_s0.log").read_text().splitlines()
    assert sum(line.startswith("resuming ") for line in log) == 1


def test_bad_input_stops_a_sweep_before_any_run(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sweep"
    assert main(_sweep_args(out, "--set", "clip_eps=2")) == 2
    assert "disc: clip_eps: must be in" in capsys.readouterr().err and not out.exists()
    assert main(_sweep_args(out, "--set", "seed=3")) == 2
    assert "seed: give it as --seeds" in capsys.readouterr().err and not out.exists()


def test_a_failing_run_is_reported_and_the_others_go_on(tmp_path: Path, capsys) -> None:
    out = tmp_path / "sweep"
    # Pendulum builds with a string for gravity and fails at its first step, in the run, not in the sweep's checks
    assert main(_sweep_args(out, "--timesteps", "64", "--set", 'env_kwargs={"g": "x"}')) == 1
    text = capsys.readouterr().out
    assert text.count("FAILED") == 2 and "2 of 2 failed" in text and "| env |" not in text  # no table of nothing
    assert "TypeError" in (out / "disc_Pendulum-v1_s0.log").read_text()


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX file locks")
def test_two_sweeps_never_share_a_folder(tmp_path: Path, capsys) -> None:
    import fcntl

    out = tmp_path / "sweep"
    out.mkdir()
    with (out / ".sweep.lock").open("w") as held:
        fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)  # a sweep is running there
        assert main(_sweep_args(out, "--timesteps", "64")) == 2
    assert f"another sweep is running in {out}" in capsys.readouterr().err
    assert not (out / "disc_Pendulum-v1_s0").exists()


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and process groups")
@pytest.mark.parametrize("signum,to_group", [(signal.SIGTERM, False), (signal.SIGINT, True)])
def test_a_signal_to_the_sweep_stops_every_run_with_a_checkpoint_and_the_same_command_goes_on(
    signum, to_group, tmp_path: Path, start_with_ctrl_c, processes  # noqa: ANN001
) -> None:
    """``kill PID`` of the sweep alone, or a terminal's Ctrl-C: the sweep passes it on once to each run."""
    out = tmp_path / "sweep"
    args = _sweep_args(out, "--timesteps", str(64 * 100_000), "--set", "checkpoint_interval=100000")
    proc = subprocess.Popen([sys.executable, "-m", "discrl.cli", *args], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    processes.append(proc)
    runs = [out / f"disc_Pendulum-v1_s{seed}" for seed in (0, 1)]
    deadline = time.monotonic() + 300  # two runs starting on a loaded machine
    while not all((r / "metrics.csv").is_file() and len(_iterations(r)) >= 2 for r in runs):
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    import os

    os.killpg(proc.pid, signum) if to_group else proc.send_signal(signum)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum and stdout.count("stopped ") == 2 and "FAILED" not in stdout
    for run in runs:
        assert read_checkpoint(run / "checkpoints" / "latest.pt")["iteration"] == len(_iterations(run))
    done = max(len(_iterations(r)) for r in runs)
    assert main([*args[:-2], "--stop-after", str(64 * (done + 1))]) == 0  # the same sweep, a nearer stop
    for run in runs:
        assert _iterations(run) == list(range(1, done + 2))


def test_a_run_whose_command_is_refused_is_refused_and_looked_at_again_as_old_failed_entries_are(
        tmp_path: Path, capsys, monkeypatch) -> None:
    """discrl train exits 2 when it refuses its command (the folder and the arguments as they stand); that is
    no failure of the run: the next sweep looks again. A sweep.json from before the refused state has
    such runs as failed with 'exit 2: ...'; they are looked at again too, where other failures stay."""
    import discrl.sweeps.sweep as sweep

    refuse = [sys.executable, "-c", "import sys; print('discrl: error: refused for a test', file=sys.stderr); "
                                    "sys.exit(2)"]
    monkeypatch.setattr(sweep, "command", lambda job, overrides, threads: refuse)
    out = tmp_path / "sweep"
    assert main(_sweep_args(out)) == 1
    text = capsys.readouterr().out
    assert text.count("REFUSED  disc_Pendulum-v1_s") == 2 and "discrl: error: refused for a test" in text, text
    manifest = json.loads((out / "sweep.json").read_text())
    assert {r["state"] for r in manifest["runs"].values()} == {"refused"}
    manifest["runs"]["disc_Pendulum-v1_s0"].update(state="failed", error="exit 2: discrl: error: refused before")
    manifest["runs"]["disc_Pendulum-v1_s1"].update(state="failed", error="exit 1: discrl: training diverged")
    (out / "sweep.json").write_text(json.dumps(manifest))
    assert main(_sweep_args(out)) == 1
    text = capsys.readouterr().out
    assert "REFUSED  disc_Pendulum-v1_s0" in text and "FAILED   disc_Pendulum-v1_s1 (in an earlier sweep" in text


def test_retry_failed_runs_again_the_runs_that_failed_in_an_earlier_sweep(
        tmp_path: Path, capsys, monkeypatch) -> None:  # noqa: ANN001
    import discrl.sweeps.sweep as sweep

    exit_with = {"code": 1}  # each run's process: fails, then (mended) finishes
    monkeypatch.setattr(sweep, "command", lambda job, overrides, threads: [
        sys.executable, "-c", f"import sys; print('discrl: training diverged'); sys.exit({exit_with['code']})"])
    out = tmp_path / "sweep"
    assert main(_sweep_args(out)) == 1
    assert capsys.readouterr().out.count("FAILED   disc_Pendulum-v1_s") == 2
    exit_with["code"] = 0
    assert main(_sweep_args(out)) == 1  # without the flag: left as they failed, nothing started
    text = capsys.readouterr().out
    assert text.count("(in an earlier sweep: exit 1: discrl: training diverged; --retry-failed runs it again)") == 2
    assert "start " not in text
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    assert {(r["state"], r["attempts"]) for r in runs.values()} == {("failed", 1)}
    assert main(_sweep_args(out, "--retry-failed")) == 0
    text = capsys.readouterr().out
    assert text.count("(attempt 2)") == 2 and text.count("finished disc_Pendulum-v1_s") == 2, text
    runs = json.loads((out / "sweep.json").read_text())["runs"]
    assert {(r["state"], r["attempts"]) for r in runs.values()} == {("done", 2)}


SLOW_ENV = '''
import os, time
import gymnasium as gym

class _Slow(gym.Wrapper):
    """Pendulum whose every step takes a second: an iteration of 64 steps lasts a minute, a margin for the
    signals to reach both runs on a loaded machine before it ends."""
    def step(self, action):
        open(os.path.join(os.environ["SLOW_MARKS"], str(os.getpid())), "a").close()
        time.sleep(1.0)
        return self.env.step(action)

if "SlowPendulum-v0" not in gym.registry:
    gym.register("SlowPendulum-v0", entry_point=lambda **kwargs: _Slow(gym.make("Pendulum-v1", **kwargs)))
'''


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_a_second_signal_to_the_sweep_stops_its_runs_at_once_without_their_checkpoint(
        tmp_path: Path, processes) -> None:  # noqa: ANN001
    import os

    (tmp_path / "slow_env.py").write_text(SLOW_ENV)
    marks = tmp_path / "marks"  # a file per process that has stepped its task: the runs are in an iteration
    marks.mkdir()
    out = tmp_path / "sweep"
    args = ["sweep", "--algo", "disc", "--env", "slow_env:SlowPendulum-v0", "--seeds", "0", "1", "--jobs", "2",
            "--timesteps", "6400", "--out", str(out), *[x for item in TINY for x in ("--set", item)],
            "--set", "eval_interval=0"]  # no evaluation of the slow task after the iteration
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]),
           "SLOW_MARKS": str(marks)}
    proc = subprocess.Popen([sys.executable, "-m", "discrl.cli", *args], stdout=subprocess.PIPE, text=True,
                            start_new_session=True, env=env)
    processes.append(proc)
    runs = [out / f"disc_SlowPendulum-v0_s{seed}" for seed in (0, 1)]
    logs = [run.with_name(run.name + ".log") for run in runs]
    deadline = time.monotonic() + 240
    while len([m for m in marks.iterdir() if m.name != str(proc.pid)]) < 2:  # both runs in their first iteration
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    while not all("stopping after this iteration" in log.read_text() for log in logs):  # each run took the first
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.1)
    time.sleep(1.0)  # past the pause within which a run takes a second signal for the same stop
    proc.send_signal(signal.SIGTERM)
    stdout, _ = proc.communicate(timeout=240)
    assert proc.returncode == 128 + signal.SIGTERM, stdout
    assert "sweep: SIGTERM: passed on: the runs stop at once" in stdout and stdout.count("stopped  ") == 2, stdout
    for run, log in zip(runs, logs):  # the first iteration (a minute) not finished: no row, no checkpoint
        assert not (run / "checkpoints" / "latest.pt").exists() and _iterations(run) == [], log.read_text()
        assert "stopped at step" not in log.read_text()
