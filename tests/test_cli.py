"""The ``discrl`` command line: errors, run folders, eval, resume, plot and table."""

from __future__ import annotations

import csv
import json
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from discrl.cli import main
from discrl.training.checkpoint import read_checkpoint

TINY_SET = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_episodes=2",
            "eval_max_steps=400", "checkpoint_interval=1"]


def _train_args(out: Path, algo: str = "disc", steps: int = 192) -> list[str]:
    args = ["train", "--algo", algo, "--env", "Pendulum-v1", "--seed", "0", "--timesteps", str(steps),
            "--out", str(out), "--no-progress"]
    for item in TINY_SET:
        args += ["--set", item]
    return args


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def _tiny_disc_settings(*extra: str):  # noqa: ANN202 - DISCSettings, imported lazily like the CLI does
    """TINY_SET (and ``extra`` key=value items) as DISCSettings, for runs made through the API."""
    from discrl import DISCSettings
    from discrl.common.config import parse_overrides

    return DISCSettings(**parse_overrides([*TINY_SET, *extra], DISCSettings))


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--env", "NoSuchEnv-v0"], "unknown environment id"),
        (["--env", "CartPole-v1"], "not continuous"),
        (["--env", "Pendulum-v1", "--set", "clip_eps=2"], "clip_eps: must be in"),
        (["--env", "Pendulum-v1", "--set", "wat=1"], "wat: unknown setting"),
        (["--env", "Pendulum-v1", "--set", "noequals"], "expected key=value"),
        (["--env", "Pendulum-v1", "--set", "env_kwargs=max_episode_steps=50"], "env_kwargs: expected a JSON object"),
        (["--env", "Pendulum-v1", "--set", 'env_kwargs={"nope": 1}'], "cannot build 'Pendulum-v1' with env_kwargs"),
        (["--env", "Pendulum-v1", "--seed", "-1"], "must be 0 or more"),
        (["--env", "Pendulum-v1", "--timesteps", "1.2345k"], "not a whole number of steps"),
        (["--env", "Pendulum-v1", "--set", "eval_max_steps=5"], "eval_max_steps: must be at least eval_episodes"),
    ],
)
def test_bad_input_is_one_line_exit_2_and_no_folder(extra, message, tmp_path: Path) -> None:
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "discrl.cli", "train", "--algo", "disc", "--timesteps", "64", "--out", str(out), *extra],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(("text", "steps"), [("1M", 1_000_000), ("1e6", 1_000_000), ("300k", 300_000),
                                             ("2048", 2048), ("1.005k", 1005)])
def test_step_counts_read_suffixes_and_exponents(text: str, steps: int) -> None:
    from discrl.cli.common import positive_steps

    assert positive_steps(text) == steps


def test_a_warning_is_one_line_without_a_terminal_s_colours() -> None:
    from discrl.cli.main import one_line_warning

    coloured = "\x1b[33mWARN: Box low's precision lowered by casting to float32,\ncurrent low.dtype=float64\x1b[0m"
    assert one_line_warning(coloured, UserWarning) == (
        "discrl: warning: WARN: Box low's precision lowered by casting to float32, current low.dtype=float64\n")


def test_non_flat_observations_are_refused(capsys) -> None:
    pytest.importorskip("gymnasium.envs.box2d")
    assert main(["train", "--algo", "ppo", "--env", "CarRacing-v3", "--timesteps", "64"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not continuous" not in err[0] and "flat Box" in err[0]


def test_train_eval_resume_plot_table(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert main(_train_args(out)) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "disc" and config["env_id"] == "Pendulum-v1"
    assert config["settings"]["n_steps"] == 64 and config["settings"]["clip_eps"] == 0.4
    for key in ("discrl", "torch", "gymnasium", "mujoco", "git_commit"):
        assert key in config["versions"]
    from importlib.metadata import version

    assert config["versions"]["numpy"] == version("numpy")  # the evaluator's forward pass runs in NumPy
    assert set(config["versions"]) >= {"box2d", "stable_baselines3", "sb3_contrib"}  # None where not installed
    import torch

    assert config["versions"]["cpu_capability"] == torch.backends.cpu.get_cpu_capability()  # AVX2, AVX512: other bits
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert len(rows) == 3
    assert any(p.name.startswith("events.out.tfevents") for p in (out / "tb").iterdir())
    assert (out / "checkpoints" / "final.pt").is_file() and (out / "checkpoints" / "latest.pt").is_file()

    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    assert "mean return" in capsys.readouterr().out

    # a second run into the same folder is refused; --resume continues to the original target
    capsys.readouterr()
    assert main(_train_args(out)) == 2
    assert "exists and is not empty (use --resume" in capsys.readouterr().err
    assert main(["train", "--resume", str(out), "--no-progress"]) == 2  # already at its target
    err = capsys.readouterr().err
    assert "already reached 192 steps" in err and "--stop-after" not in err  # its schedule is done too
    assert main(["train", "--resume", str(tmp_path / "nothing")]) == 2
    assert "has no checkpoints/latest.pt" in capsys.readouterr().err
    ended = tmp_path / "ended"  # a run that ended (final.pt) and lost its latest.pt is not started over
    shutil.copytree(out, ended)
    for name in ("latest.pt", "previous.pt"):
        (ended / "checkpoints" / name).unlink(missing_ok=True)
    assert main(["train", "--resume", str(ended), "--no-progress"]) == 2
    assert "has no checkpoints/latest.pt" in capsys.readouterr().err
    assert (ended / "metrics.csv").read_text() == (out / "metrics.csv").read_text()

    out2 = tmp_path / "run2"
    assert main(_train_args(out2, steps=320)) == 0
    rows = list(csv.DictReader((out2 / "metrics.csv").open()))
    assert len(rows) == 5
    assert main(["plot", str(out), str(out2), "-o", str(tmp_path / "curve.png")]) == 0
    assert (tmp_path / "curve.png").stat().st_size > 1000
    capsys.readouterr()
    assert main(["plot", str(out), "-o", str(tmp_path / "curve.txt")]) == 2  # not a figure format: one line
    assert "a figure file ends in one of" in capsys.readouterr().err and not (tmp_path / "curve.txt").exists()
    from discrl.analysis.plotting import _episodes

    assert _episodes([out, out2]) == "2"  # the y-axis says the runs' own eval_episodes (TINY_SET's 2)
    assert main(["table", str(out), str(out2)]) == 0
    table = capsys.readouterr().out
    # a group per schedule (192 and 320 steps), each of one seed, with the tiny settings in its label
    assert re.search(r"\| Pendulum-v1 \| DISC \([^|]*n_steps=64[^|]*schedule 320\) \| 1 \| 320 \|", table), table
    assert re.search(r"\| Pendulum-v1 \| DISC \([^|]*schedule 192\) \| 1 \| 192 \|", table), table


class Crash(Exception):
    pass


def test_resume_continues_a_crashed_run_without_duplicate_rows(tmp_path: Path) -> None:
    from discrl import DISC

    out = tmp_path / "run"
    settings = _tiny_disc_settings("checkpoint_interval=2", "eval_async=false")
    model = DISC("Pendulum-v1", seed=0, settings=settings, run_dir=out, tensorboard=False)

    def crash(m, row) -> None:
        if row["iteration"] == 3:  # logged, but after the last checkpoint (iteration 2)
            raise Crash

    with pytest.raises(Crash):
        model.learn(320, callback=crash)
    model.close()
    assert [int(r["iteration"]) for r in csv.DictReader((out / "metrics.csv").open())] == [1, 2, 3]
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4, 5]  # iteration 3 once: the resumed run's
    assert int(rows[-1]["global_step"]) == 320
    assert [int(r["iteration"]) for r in csv.DictReader((out / "eval.csv").open())] == [1, 2, 3, 4, 5]


def test_stop_after_keeps_the_schedule_of_the_full_budget(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main([*_train_args(out, steps=640), "--stop-after", "128"]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["global_step"]) for r in rows] == [64, 128]
    assert float(rows[1]["lr"]) == pytest.approx(3e-4 * (1 - 1 / 10))  # K = 640 // 64 = 10 iterations


def test_resume_with_stop_after_goes_on_along_the_schedule(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert main([*_train_args(out, steps=640), "--stop-after", "128"]) == 0
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--no-progress"]) == 2
    assert "--stop-after up to 640" in capsys.readouterr().err
    assert main(["train", "--resume", str(out), "--stop-after", "1000", "--no-progress"]) == 2
    assert "past the run's schedule of 640 steps" in capsys.readouterr().err
    assert main(["train", "--resume", str(out), "--stop-after", "256", "--no-progress"]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["global_step"]) for r in rows] == [64, 128, 192, 256]
    assert [float(r["lr"]) for r in rows] == pytest.approx([3e-4 * (1 - k / 10) for k in range(4)])


def test_a_run_folder_from_an_older_version_gets_today_s_columns(tmp_path: Path) -> None:
    from discrl.training.run_folder import METRIC_COLUMNS, RunLogger

    old = [c for c in METRIC_COLUMNS if not c.endswith("_update")]
    with (tmp_path / "metrics.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(old)
        writer.writerow([str(i) if c in ("iteration", "global_step") else "0.5" for i, c in enumerate(old)])
    RunLogger(tmp_path, {}, tensorboard=False).close()
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert list(rows[0]) == list(METRIC_COLUMNS) and len(rows) == 1
    assert rows[0]["rho_dev_dim_age0_update"] == "" and rows[0]["lr"] == "0.5"


def test_a_diverged_run_stops_with_one_line_and_keeps_its_last_good_checkpoint(tmp_path: Path, capsys) -> None:
    import torch

    from discrl import DISC, TrainingDiverged

    out = tmp_path / "run"
    settings = _tiny_disc_settings("eval_async=false")
    model = DISC("Pendulum-v1", seed=0, settings=settings, run_dir=out, tensorboard=False)

    def poison(m, row) -> None:
        if row["iteration"] == 2:  # after iteration 2's checkpoint
            with torch.no_grad():
                m.policy.value_net[0].weight[0, 0] = float("nan")

    with pytest.raises(TrainingDiverged, match="iteration 3: non-finite .*value_loss.*latest.pt is from before"):
        model.learn(320, callback=poison)
    model.close()
    assert [int(r["iteration"]) for r in csv.DictReader((out / "metrics.csv").open())] == [1, 2]
    good = DISC.load(out / "checkpoints" / "latest.pt")
    assert good.iteration == 2 and all(bool(torch.isfinite(p).all()) for p in good.policy.parameters())

    # with background evaluation the good rows before it still reach the CSV; no checkpoint yet is said so
    run2 = tmp_path / "run2"
    background = _tiny_disc_settings("checkpoint_interval=0")
    model = DISC("Pendulum-v1", seed=0, settings=background, run_dir=run2, tensorboard=False)
    update = model._update

    def update_then_poison(p):  # iteration 5, when rows 4 and 5 wait for their evaluations
        out = update(p)
        if model.iteration == 4:
            poison(model, {"iteration": 2})
            out["value_loss"] = float("nan")
        return out

    model._update = update_then_poison
    with pytest.raises(TrainingDiverged, match="iteration 5: .*the run has no checkpoint yet"):
        model.learn(640)
    model.close()
    rows = [int(r["iteration"]) for r in csv.DictReader((run2 / "metrics.csv").open())]
    assert rows == [1, 2, 3, 4]  # every good iteration, also those still waiting for their evaluations

    capsys.readouterr()  # the command line: exit status 1 and one line
    bad = DISC.load(out / "checkpoints" / "latest.pt")
    with torch.no_grad():
        bad.policy.value_net[0].weight[0, 0] = float("nan")
    bad.save(out / "checkpoints" / "latest.pt", include_replay=True)
    assert main(["train", "--resume", str(out), "--no-progress"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and err[1].startswith("discrl: training diverged: iteration 3") and "Traceback" not in err[1]


def test_a_resumed_model_that_is_closed_and_trained_again_keeps_its_rows(tmp_path: Path) -> None:
    from discrl import DISC

    out = tmp_path / "run"
    settings = _tiny_disc_settings()
    DISC("Pendulum-v1", seed=0, settings=settings, run_dir=out, tensorboard=False).learn(128).close()
    model = DISC.load(out / "checkpoints" / "latest.pt", run_dir=out)
    model.learn(128, reset_num_timesteps=False)
    model.close()
    model.learn(128, reset_num_timesteps=False)  # a new logger after close: it appends, it does not cut
    model.close()
    assert [int(r["iteration"]) for r in csv.DictReader((out / "metrics.csv").open())] == [1, 2, 3, 4, 5, 6]


def test_a_row_cut_short_by_a_crash_is_dropped_on_resume(tmp_path: Path) -> None:
    from discrl.training.run_folder import METRIC_COLUMNS, RunLogger

    cells = ["1" if c in ("iteration", "global_step") else "0.5" for c in METRIC_COLUMNS]
    whole = ",".join(cells) + "\n"
    cut = ",".join(["105" if c == "iteration" else "0.5" for c in METRIC_COLUMNS])[:25]  # reads as iteration 10
    (tmp_path / "metrics.csv").write_text(",".join(METRIC_COLUMNS) + "\n" + whole + cut)
    RunLogger(tmp_path, {}, tensorboard=False, resume_at=(100, 204_800)).close()
    assert (tmp_path / "metrics.csv").read_text() == ",".join(METRIC_COLUMNS) + "\n" + whole


def test_the_diagnostics_figure_has_fig_7b_for_disc_runs_only(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from discrl.analysis.plotting import _plot_batch_ages, plot_diagnostics

    disc, ppo = tmp_path / "disc", tmp_path / "ppo"
    assert main(_train_args(disc, steps=256)) == 0 and main(_train_args(ppo, algo="ppo", steps=256)) == 0
    _, ax = plt.subplots()
    _plot_batch_ages(ax, [disc, ppo], window=1)  # full windows of one point: the values themselves
    assert [line.get_label() for line in ax.lines] == ["B_i", "B_i-1", "B_i-2", "B_i-3"]  # DISC's four ages
    assert [len(line.get_xdata()) for line in ax.lines] == [4, 3, 2, 1]  # an age exists from iteration age + 1
    plt.close("all")
    out = plot_diagnostics([disc, ppo], tmp_path / "diag.png")
    assert out.stat().st_size > 10_000


def test_ctrl_c_exits_130_and_removes_a_folder_with_no_rows_yet(tmp_path: Path, monkeypatch) -> None:
    from discrl.training.trainer import Trainer

    def interrupted(self, *args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(Trainer, "learn", interrupted)
    out = tmp_path / "run"
    assert main(_train_args(out)) == 130
    assert not out.exists()  # nothing was logged: no half-made run folder is left behind
    out.mkdir()
    (out / ".keep").write_text("")  # a folder the user made is refused before training, and kept
    assert main(_train_args(out)) == 2 and (out / ".keep").exists()


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and process groups")
@pytest.mark.parametrize("signum,to_group", [(signal.SIGTERM, False), (signal.SIGINT, True), (signal.SIGTERM, True)])
def test_a_signal_stops_after_the_iteration_with_a_checkpoint_to_resume_from(
        signum, to_group, tmp_path: Path, start_with_ctrl_c, processes) -> None:  # noqa: ANN001
    """SIGTERM (a cluster's warning before SIGKILL), a terminal's Ctrl-C, which reaches the evaluator child too and
    which it ignores, or SIGTERM to the whole process group (Slurm's way), which ends the evaluator child: the
    trainer then runs the evaluations in flight itself, with one warning, and they come out as the child's would."""
    import os
    import time

    out = tmp_path / "run"
    args = [*_train_args(out, steps=64 * 100_000), "--set", "checkpoint_interval=100000"]  # none on the way
    proc = subprocess.Popen([sys.executable, "-m", "discrl.cli", *args], stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    processes.append(proc)
    deadline = time.monotonic() + 300  # a loaded machine: the process and its evaluator start slowly
    while len(_rows(out / "metrics.csv") if (out / "metrics.csv").exists() else []) < 3:
        assert time.monotonic() < deadline and proc.poll() is None
        time.sleep(0.05)
    os.killpg(proc.pid, signum) if to_group else proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum
    assert "stopping after this iteration" in stderr and f"--resume {out}" in stderr
    assert "Traceback" not in stderr
    child_ended = signum == signal.SIGTERM and to_group
    warned = [line for line in stderr.splitlines() if "evaluating in the foreground" in line]
    assert len(warned) == (1 if child_ended else 0), stderr  # otherwise the evaluator child kept serving
    rows = _rows(out / "metrics.csv")
    saved = read_checkpoint(out / "checkpoints" / "latest.pt")  # data only
    assert saved["iteration"] == int(rows[-1]["iteration"]) == len(rows) and saved["replay"] is not None
    evaluations = _rows(out / "eval.csv")
    assert len(evaluations) == len(rows)  # every row's evaluation was collected first
    if child_ended:  # those the trainer ran itself are those of a run that was never stopped
        same = tmp_path / "same"
        assert main([*_train_args(same, steps=64 * 100_000), "--set", "checkpoint_interval=100000",
                     "--stop-after", str(64 * len(rows))]) == 0
        assert [(r["global_step"], r["eval_return"]) for r in evaluations] == [
            (r["global_step"], r["eval_return"]) for r in _rows(same / "eval.csv")]
    assert main(["train", "--resume", str(out), "--stop-after", str(64 * (len(rows) + 2)), "--no-progress"]) == 0
    assert [int(r["iteration"]) for r in _rows(out / "metrics.csv")] == list(range(1, len(rows) + 3))


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")
def test_a_signal_after_the_last_iteration_changes_nothing(tmp_path: Path, monkeypatch) -> None:
    import os

    from discrl.training.trainer import Trainer

    learn = Trainer.learn

    def learn_then_signal(self, *args, **kwargs):
        learn(self, *args, **kwargs)
        os.kill(os.getpid(), signal.SIGTERM)  # the target is reached: a finished run, not a stopped one
        return self

    monkeypatch.setattr(Trainer, "learn", learn_then_signal)
    out = tmp_path / "run"
    assert main(_train_args(out, steps=128)) == 0 and len(_rows(out / "metrics.csv")) == 2
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is gone again


def test_a_signal_the_shell_ignores_stays_ignored() -> None:
    from discrl.common.signals import GracefulStop

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # bash starts `cmd &` in a script like this
    try:
        with GracefulStop(model=None):
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, signal.SIG_IGN)
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        signal.signal(signal.SIGINT, previous)


def test_the_table_quotes_table_1_only_for_runs_with_the_paper_s_settings(tmp_path: Path) -> None:
    from discrl import DISCSettings, PPOAMBERSettings
    from discrl.analysis.runs import paper_figure

    def run(name: str, algo: str, env_id: str, settings: dict) -> Path:
        folder = tmp_path / name
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"algo": algo, "env_id": env_id, "settings": settings}))
        return folder

    disc = DISCSettings(seed=3, torch_threads=1).to_dict()
    assert paper_figure(run("a", "disc", "HalfCheetah-v5", disc)) == "7413.89 ± 635.30 (3M)"
    assert paper_figure(run("b", "disc", "HalfCheetah-v5", {**disc, "clip_eps": 0.8})) is None  # an ablation
    assert paper_figure(run("c", "disc", "HalfCheetah-v5", {**disc, "env_kwargs": {"max_episode_steps": 5}})) is None
    assert paper_figure(run("d", "disc", "Pendulum-v1", disc)) is None  # not a task of the paper
    old = {k: v for k, v in disc.items() if k != "env_kwargs"}  # a config.json from before the setting
    assert paper_figure(run("e", "disc", "Humanoid-v5", old)) == "6705.12 ± 313.44 (10M)"
    amber = PPOAMBERSettings(batch_eps=0.2).to_dict()
    assert paper_figure(run("f", "ppo-amber", "HalfCheetah-v5", amber)) == "4073.58 (3M)"
    assert paper_figure(run("g", "disc", "HalfCheetah-v5", {**disc, "matmul_precision": "medium"})) is None
    budget = tmp_path / "h"
    budget.mkdir()  # the paper's settings on a 1M-step schedule: the learning rate anneals three times faster
    for steps, expected in ((1_000_000, None), (3_000_000, "7413.89 ± 635.30 (3M)")):
        config = {"algo": "disc", "env_id": "HalfCheetah-v5", "settings": disc, "schedule_timesteps": steps}
        (budget / "config.json").write_text(json.dumps(config))
        assert paper_figure(budget) == expected


def test_a_second_signal_stops_at_once_unless_it_is_the_same_stop_delivered_twice(monkeypatch) -> None:
    from discrl.common.signals import GracefulStop, Interrupted

    class Model:
        stops = 0

        def request_stop(self) -> None:
            self.stops += 1

    clock = iter([100.0, 100.01, 101.0])  # the first, a copy 10 ms later (sweep + batch system), a real second
    monkeypatch.setattr("discrl.cli.train.time.monotonic", lambda: next(clock))
    model = Model()
    stop = GracefulStop(model)
    stop._handle(signal.SIGTERM, None)
    stop._handle(signal.SIGTERM, None)
    assert model.stops == 1
    with pytest.raises(Interrupted) as info:
        stop._handle(signal.SIGTERM, None)
    assert info.value.signum == signal.SIGTERM


def test_numbers_out_of_range_and_options_a_resume_would_ignore_are_refused_in_one_line(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    for argv in (["train", "--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "0", "--out", str(out)],
                 ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--stop-after", "-64", "--out", str(out)],
                 ["eval", str(out), "--episodes", "-3"], ["plot", str(out), "--window", "0"],
                 ["train", "--resume", str(out), "--set", "lr=1e-3"], ["train", "--resume", str(out), "--seed", "3"],
                 ["train", "--resume", str(out), "--seed", "0"], ["train", "--resume", str(out), "--threads", "0"],
                 ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "2048", "--stop-after", "4096",
                  "--out", str(out)],
                 ["sweep", "--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "2048", "--stop-after", "4096",
                  "--out", str(out)]):
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("discrl: error: "), (argv, err)
        if argv[:2] == ["train", "--resume"]:  # refused for the option, before the folder is looked at
            assert f"(given: {argv[3]})" in err[0], (argv, err)
    assert not out.exists()


def test_an_output_path_that_is_a_file_or_cannot_be_made_is_one_line_exit_2(tmp_path: Path, capsys) -> None:
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    run = tmp_path / "run"
    train = ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--out"]
    for argv, said in (([*train, str(afile)], "is a file"), ([*train, str(afile / "run")], "cannot be made"),
                       (["report", str(run), "--out", str(afile)], "is a file"),
                       (["sweep", "--algo", "ppo", "--env", "Pendulum-v1", "--out", str(afile)], "is a file"),
                       (["plot", str(run), "-o", str(afile / "curve.png")], "is a file")):
        if argv[0] in ("report", "plot") and not run.exists():
            assert main(["train", "--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "64", "--out", str(run),
                         "--no-progress", *[a for kv in TINY_SET for a in ("--set", kv)]]) == 0
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("discrl: error: ") and said in err[0], (argv, err)
    assert afile.read_text() == "not a folder"
    assert main(["report", str(run), "--out", str(tmp_path / "new" / "report"), "--at-steps", "1"]) == 2
    assert main(["plot", str(tmp_path / "nowhere"), "-o", str(tmp_path / "new" / "figs" / "c.png")]) == 2
    assert not (tmp_path / "new").exists()  # a refused command leaves no folder it made behind


def test_a_schedule_shorter_than_one_iteration_is_said(tmp_path: Path, capsys) -> None:
    sets = [a for kv in TINY_SET if not kv.startswith("n_steps") for a in ("--set", kv)]
    assert main(["train", "--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "100", "--out", str(tmp_path / "r"),
                 "--no-progress", "--set", "n_steps=128", *sets]) == 0
    assert "--timesteps 100 is less than one iteration (128 steps" in capsys.readouterr().err


def test_a_run_started_over_keeps_its_own_stop_after_and_repeats_its_rows(tmp_path: Path, capsys) -> None:
    """A run that lost everything but its CSVs and config.json before its first checkpoint (here: the
    checkpoints removed by hand) is trained again by --resume to the steps it was asked for, not to its
    schedule, with the same rows."""
    out = tmp_path / "run"
    assert main([*_train_args(out, steps=320), "--stop-after", "128", "--set", "checkpoint_interval=50"]) == 0
    before = _rows(out / "eval.csv")
    shutil.rmtree(out / "checkpoints")
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    assert "starting it over from its config.json, to step 128" in capsys.readouterr().err
    assert _rows(out / "eval.csv") == before
    assert json.loads((out / "config.json").read_text())["target_timesteps"] == 128


def test_env_module_colon_id_finds_the_module_in_the_current_folder(tmp_path: Path, monkeypatch, capsys) -> None:
    """The console script has no current folder on sys.path (``python -m`` has): a user's module beside them
    that registers their task is found all the same, and by the evaluation process it spawns."""
    (tmp_path / "my_tasks_here.py").write_text(
        "import gymnasium as gym\n"
        "gym.register('MyPendulumHere-v0', entry_point='gymnasium.envs.classic_control.pendulum:PendulumEnv', "
        "max_episode_steps=50)\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    sets = ["n_steps=64", "epochs=1", "eval_episodes=2", "eval_max_steps=100", "eval_async=true"]
    assert main(["train", "--algo", "ppo", "--env", "my_tasks_here:MyPendulumHere-v0", "--timesteps", "128",
                 "--out", "run", "--no-progress", *(x for item in sets for x in ("--set", item))]) == 0
    assert "unavailable" not in capsys.readouterr().err  # the evaluation process imported it too
    assert main(["eval", "run", "--episodes", "2"]) == 0
    assert "my_tasks_here:MyPendulumHere-v0 step 128" in capsys.readouterr().out


def test_plot_and_table_take_a_folder_that_holds_run_folders(tmp_path: Path, capsys) -> None:
    from discrl import PPO

    for seed in (0, 1):
        PPO("Pendulum-v1", seed=seed, run_dir=tmp_path / "sweep" / f"ppo_Pendulum-v1_s{seed}", tensorboard=False,
            n_steps=64, epochs=1, eval_episodes=2, eval_max_steps=400, eval_async=False).learn(128).close()
    (tmp_path / "empty").mkdir()
    capsys.readouterr()
    assert main(["table", str(tmp_path / "sweep")]) == 0
    assert "schedule 128) | 2 | 128 |" in capsys.readouterr().out  # both seeds, as one group
    assert main(["plot", str(tmp_path / "sweep"), "-o", str(tmp_path / "curve.png")]) == 0
    assert (tmp_path / "curve.png").stat().st_size > 0
    assert main(["table", str(tmp_path / "empty")]) == 2
    assert "is not a run folder (no eval.csv, no config.json) and holds none" in capsys.readouterr().err
    assert main(["table", str(tmp_path / "nowhere")]) == 2
    assert f"{tmp_path / 'nowhere'}: no such file or folder" in capsys.readouterr().err


def test_the_cli_runs_in_a_folder_deleted_under_it(tmp_path: Path, monkeypatch, capsys) -> None:
    gone = tmp_path / "gone"
    gone.mkdir()
    monkeypatch.chdir(gone)
    gone.rmdir()
    monkeypatch.setattr(sys, "path", list(sys.path))
    assert main(["status", str(tmp_path)]) == 2  # no run folders there: one line, as anywhere else
    assert capsys.readouterr().err.startswith("discrl: error: no run folders")


def test_eval_seed_and_video_film_the_episodes_and_without_moviepy_say_what_to_install(tmp_path: Path, capsys,
                                                                              monkeypatch) -> None:
    out = tmp_path / "run"
    assert main(_train_args(out, "ppo", 128)) == 0
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "1", "--seed", "3", "--video", str(tmp_path / "videos")]) == 0
    said = capsys.readouterr().out
    assert "mean return" in said and f"videos: {tmp_path / 'videos'}" in said
    from discrl import PPO

    model = PPO.load(out)
    assert f"returns: {model.evaluate(1, seed=3)[1][0]:.2f}\n" in said  # --seed: the episode from reset(seed=3)
    model.close()
    assert [v.name for v in (tmp_path / "videos").iterdir()] == ["ppo_Pendulum-v1_s0_step128-episode-0.mp4"]
    assert main(["eval", str(out), "--episodes", "1", "--seed", "3", "--video", str(tmp_path / "videos")]) == 2
    assert "holds videos of ppo_Pendulum-v1_s0_step128 already" in capsys.readouterr().err  # nothing overwritten
    monkeypatch.setitem(sys.modules, "moviepy", None)  # as if not installed: its import raises ImportError
    assert main(["eval", str(out), "--video", str(tmp_path / "more")]) == 2
    assert capsys.readouterr().err.strip() == 'discrl: error: a video needs MoviePy: pip install "discrl[video]"'
    assert not (tmp_path / "more").exists()


def test_a_reader_that_leaves_the_pipe_early_ends_the_command_quietly(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"algo": "disc", "env_id": "Pendulum-v1", "schedule_timesteps": 200,
                                                 "settings": {"seed": 0, "n_steps": 100}}))
    (run / "eval.csv").write_text("global_step,iteration,eval_return\n100,1,-900.0\n200,2,-800.0\n")
    (run / "metrics.csv").write_text("iteration,global_step,wall_time\n1,100,1.0\n2,200,2.0\n")
    for command in ("table", "status"):
        reader = subprocess.Popen([sys.executable, "-m", "discrl.cli", command, str(run)], stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE)
        reader.stdout.close()  # `| head` that has read all it wants before the table is written
        err = reader.stderr.read().decode()
        assert reader.wait(timeout=120) == 128 + signal.SIGPIPE, err
        assert err == ""  # no traceback, no "Exception ignored" at exit


def test_a_refused_train_leaves_an_existing_folder_as_it_was_lock_file_included(tmp_path: Path, capsys) -> None:
    """An empty folder given as --out stays empty after a refusal (no ``.lock``); a lock file that was there
    before (a run stopped before writing) stays."""
    empty = tmp_path / "empty"
    empty.mkdir()
    for argv in (["train", "--algo", "disc", "--env", "NoSuchEnv-v9", "--out", str(empty)],
                 ["train", "--algo", "disc", "--env", "Pendulum-v1", "--set", "clip_eps=7", "--out", str(empty)]):
        assert main(argv) == 2
        assert list(empty.iterdir()) == [], argv
    held = tmp_path / "held"
    held.mkdir()
    (held / ".lock").write_text("pid 1 on elsewhere\n")
    assert main(["train", "--algo", "disc", "--env", "NoSuchEnv-v9", "--out", str(held)]) == 2
    assert [p.name for p in held.iterdir()] == [".lock"]
    assert len(capsys.readouterr().err.strip().splitlines()) == 3


def test_every_setting_is_documented_where_it_is_declared_and_docs_settings_md_is_what_the_command_prints(
        capsys) -> None:
    from dataclasses import fields

    from discrl.algorithms import settings_class
    from discrl.common.config import describe_settings

    page = (Path(__file__).resolve().parents[1] / "docs" / "settings.md").read_text()
    for algo in ("disc", "ppo", "ppo-amber", "sb3-sac", "acktr", "trust-pcl", "sql"):
        rows = describe_settings(settings_class(algo))
        assert [r["setting"] for r in rows] == [f.name for f in fields(settings_class(algo))]
        undocumented = [r["setting"] for r in rows if len(r["meaning"]) < 10]
        assert not undocumented, f"{algo}: settings without a word where they are declared: {undocumented}"
        assert main(["settings", "--algo", algo]) == 0
        printed = capsys.readouterr().out
        assert printed.strip() in page, f"docs/settings.md's table of {algo} is not what discrl settings prints"
    disc = {r["setting"]: r for r in describe_settings(settings_class("disc"))}
    assert (disc["clip_eps"]["default"], disc["clip_eps"]["values"]) == ("0.4", "(0.0, 1.0)")
    assert disc["estimator"]["values"] == "gae, gae_v" and "eq. (7)" in disc["estimator"]["symbol"]


def test_trust_without_resume_is_refused_in_one_line_and_makes_no_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    assert main([*_train_args(out), "--trust"]) == 2
    assert not out.exists()
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--trust opens the checkpoint of --resume RUN" in err


def _metrics_without_clocks(run: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in row.items() if k not in ("wall_time", "steps_per_second") and not k.startswith("time_")}
            for row in _rows(run / "metrics.csv")]


def test_a_config_file_trains_the_run_its_options_would_and_the_command_line_wins(tmp_path: Path, capsys) -> None:
    flags = tmp_path / "flags"
    assert main(["train", "--algo", "disc", "--env", "Pendulum-v1", "--seed", "3", "--timesteps", "256",
                 "--out", str(flags), "--no-progress", *(x for s in TINY_SET for x in ("--set", s))]) == 0
    settings = "\n".join(f"{k} = {v}" for k, v in (s.split("=") for s in TINY_SET))
    config = tmp_path / "run.toml"
    config.write_text(f'algo = "disc"\nenv = "Pendulum-v1"\nseed = 3\ntimesteps = "256"\nout = "{tmp_path / "x"}"\n'
                      f"[settings]\n{settings}\nclip_eps = 0.3\n")
    from_file = tmp_path / "from_file"  # --out and --set clip_eps on the command line win over the file's
    assert main(["train", "--config", str(config), "--out", str(from_file), "--set", "clip_eps=0.4",
                 "--no-progress"]) == 0
    assert not (tmp_path / "x").exists()
    assert json.loads((from_file / "config.json").read_text())["settings"] == json.loads(
        (flags / "config.json").read_text())["settings"]
    assert _metrics_without_clocks(from_file) == _metrics_without_clocks(flags)
    again = tmp_path / "again"  # a run's own config.json makes the same run again
    assert main(["train", "--config", str(flags / "config.json"), "--out", str(again), "--no-progress"]) == 0
    assert _metrics_without_clocks(again) == _metrics_without_clocks(flags)
    capsys.readouterr()


@pytest.mark.parametrize(("text", "says"), [
    ('algo = "disc"\nenv = ', "--config"),  # TOML syntax
    ('algo = "disc"\nenv = "Pendulum-v1"\nlearning_rate = 3e-4\n', "unknown key 'learning_rate'"),
    ('algo = "dics"\nenv = "Pendulum-v1"\n', "algo: unknown algorithm 'dics'"),
    ('algo = "disc"\nenv = "Pendulum-v1"\ntimesteps = "many"\n', "timesteps:"),
    ('algo = "disc"\nenv = "Pendulum-v1"\n[settings]\nclip_eps = 7\n', "clip_eps: must be in"),
    ('algo = "disc"\nenv = "Pendulum-v1"\nsettings = 3\n', "settings must be a table"),
])
def test_a_bad_config_file_is_refused_in_one_line_and_leaves_no_folder(text: str, says: str, tmp_path: Path,
                                                                        capsys) -> None:
    config = tmp_path / "run.toml"
    config.write_text(text)
    out = tmp_path / "run"
    assert main(["train", "--config", str(config), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and says in err, err
    assert not out.exists()


def test_a_sweep_takes_its_grid_from_a_config_file(tmp_path: Path, capsys, monkeypatch) -> None:
    import discrl.sweeps.sweep as sweep

    planned: list[tuple] = []
    real_plan = sweep.plan

    def recorded(algos, envs, seeds, out, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        planned.append((list(algos), list(envs), list(seeds), Path(out)))
        return []  # nothing to run: the grid is what is checked

    monkeypatch.setattr(sweep, "plan", recorded)
    config = tmp_path / "grid.toml"
    config.write_text(f'algo = ["disc", "ppo"]\nenv = "Pendulum-v1"\nseeds = [0, 1]\nout = "{tmp_path / "grid"}"\n'
                      '[settings]\nn_steps = 64\n')
    assert main(["sweep", "--config", str(config), "--seeds", "2"]) == 0
    assert planned == [(["disc", "ppo"], ["Pendulum-v1"], [2], tmp_path / "grid")]  # --seeds wins over the file's
    assert real_plan is not recorded
    assert main(["sweep", "--algo", "disc"]) == 2
    assert "sweep needs --env, --out" in capsys.readouterr().err
