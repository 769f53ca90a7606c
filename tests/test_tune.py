"""``discrl tune``: trials that complete as run folders, a study continued by the same command, a trial lost to
SIGKILL run again from its checkpoint, the pruner stopping a poor trial, best.toml training, and the refusals."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from discrl.cli import main
from discrl.training.run_folder import RunPaths

optuna = pytest.importorskip("optuna", reason="discrl[tune] is not installed (pip install 'discrl[tune]')")

pytestmark = pytest.mark.xdist_group("tune")  # one worker builds the module's study and reads it

TINY = ["n_steps=64", "grad_steps=4", "minibatch_size=16", "eval_episodes=2", "eval_max_steps=400",
        "checkpoint_interval=2", "eval_async=false"]
SPACE = ["--param", "lr=1e-4:1e-3:log", "--param", "epochs=1:3:int"]
STEPS = 512  # eight iterations of 64 steps, each evaluated


def tune_args(out: Path, trials: int, *extra: str, steps: int = STEPS, sets: list[str] = TINY) -> list[str]:
    args = ["tune", "--algo", "disc", "--env", "Pendulum-v1", "--timesteps", str(steps), "--out", str(out),
            *SPACE, "--trials", str(trials)]
    for item in sets:
        args += ["--set", item]
    return [*args, *extra]


def load(out: Path, storage: str | None = None):  # noqa: ANN201 - an optuna.Study
    from discrl.sweeps.tune_store import with_driver

    return optuna.load_study(study_name="discrl", storage=with_driver(storage or f"sqlite:///{out / 'tune.db'}"))


def states(out: Path, storage: str | None = None) -> list[str]:
    return [t.state.name for t in load(out, storage).get_trials()]


def steps_of(run: Path) -> list[int]:
    with RunPaths(run).metrics.open() as f:
        return [int(r["global_step"]) for r in csv.DictReader(f)]


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A study of two complete trials (read, never changed: a test that changes it works on a copy)."""
    out = tmp_path_factory.mktemp("tune") / "study"
    assert main(tune_args(out, 2, "--jobs", "2")) == 0
    return out


def copy_of(study_dir: Path, tmp_path: Path) -> Path:
    out = tmp_path / "study"
    shutil.copytree(study_dir, out)
    return out


def test_trials_are_run_folders_and_the_results_are_handed_back(study_dir: Path) -> None:
    study = load(study_dir)
    trials = study.get_trials()
    assert [t.state.name for t in trials] == ["COMPLETE", "COMPLETE"]
    for t in trials:
        run = study_dir / f"trial_{t.number:04d}"
        config = json.loads(RunPaths(run).config.read_text())
        assert config["settings"]["lr"] == t.params["lr"] and config["settings"]["epochs"] == t.params["epochs"]
        assert config["settings"]["n_steps"] == 64 and steps_of(run)[-1] == STEPS
        with RunPaths(run).eval.open() as f:
            assert t.value == pytest.approx(max(float(r["eval_return"]) for r in csv.DictReader(f)))
    table = (study_dir / "trials.md").read_text()
    assert table.count("| complete |") == 2 and "| lr | epochs |" in table
    rows = list(csv.DictReader((study_dir / "trials.csv").open()))
    assert {r["state"] for r in rows} == {"complete"} and {r["run"] for r in rows} == {"trial_0000", "trial_0001"}
    manifest = json.loads((study_dir / "tune.json").read_text())["trials"]
    assert {k: v["state"] for k, v in manifest.items()} == {"0": "complete", "1": "complete"}
    for figure in ("history", "slice", "importance"):
        assert (study_dir / "figures" / f"{figure}.png").stat().st_size > 1000
    assert study.user_attrs["space"][0]["name"] == "epochs"  # the space the study keeps, sorted by name


def test_best_toml_trains(study_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    best = load(study_dir).best_trial
    text = (study_dir / "best.toml").read_text()
    assert f"trial {best.number} " in text and 'algo = "disc"' in text
    run = tmp_path / "best"
    assert main(["train", "--config", str(study_dir / "best.toml"), "--out", str(run), "--timesteps", "128",
                 "--no-progress"]) == 0
    settings = json.loads(RunPaths(run).config.read_text())["settings"]
    assert settings["lr"] == best.params["lr"] and settings["epochs"] == best.params["epochs"]
    assert settings["n_steps"] == 64 and settings["eval_async"] is False  # the --set items of every trial


def test_the_same_command_continues_the_study(study_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = copy_of(study_dir, tmp_path)
    before = {n: RunPaths(out / f"trial_000{n}").metrics.read_bytes() for n in (0, 1)}
    values = [t.value for t in load(out).get_trials()]
    assert main(tune_args(out, 3)) == 0
    trials = load(out).get_trials()
    assert [t.state.name for t in trials] == ["COMPLETE"] * 3 and [t.value for t in trials[:2]] == values
    assert {n: RunPaths(out / f"trial_000{n}").metrics.read_bytes() for n in (0, 1)} == before
    assert steps_of(out / "trial_0002")[-1] == STEPS
    capsys.readouterr()
    assert main(tune_args(out, 3)) == 0  # the budget is met: nothing starts
    said = capsys.readouterr().out
    assert "3 of 3 trials finished" in said and "start " not in said and len(load(out).get_trials()) == 3


def test_the_pruner_stops_a_poor_trial_after_its_row_and_checkpoint(study_dir: Path, tmp_path: Path) -> None:
    """Five finished trials that returned 0 (Pendulum's best, never reached) at every step: the median is 0, so a
    real trial is pruned at its first evaluation past the warm-up (a tenth of the schedule), deterministically."""
    out = copy_of(study_dir, tmp_path)
    study = load(out)
    grid = STEPS // 100
    dists = {"lr": optuna.distributions.FloatDistribution(1e-4, 1e-3, log=True),
             "epochs": optuna.distributions.IntDistribution(1, 3)}
    for _ in range(5):
        study.add_trial(optuna.trial.create_trial(
            params={"lr": 3e-4, "epochs": 2}, distributions=dists, value=0.0,
            intermediate_values={s: 0.0 for s in range(0, STEPS + 1, grid)}))
    assert main(tune_args(out, 8, "--pruner", "median")) == 0
    trial = load(out).get_trials()[-1]
    assert trial.state.name == "PRUNED" and trial.number == 7
    run = out / "trial_0007"
    step = max(trial.intermediate_values)
    assert STEPS // 10 < step < STEPS and steps_of(run)[-1] < STEPS  # stopped early, after its row
    latest = RunPaths(run).latest
    from discrl.training.checkpoint import read_checkpoint

    assert latest.is_file() and read_checkpoint(latest)["num_timesteps"] == steps_of(run)[-1]
    assert json.loads((out / "tune.json").read_text())["trials"]["7"]["state"] == "pruned"
    assert "| pruned |" in (out / "trials.md").read_text()


def _wait(until, timeout: float, proc: subprocess.Popen):  # noqa: ANN001, ANN202
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[0]
        found = until()
        if found:
            return found
        time.sleep(0.1)
    raise AssertionError("timed out")


def test_a_sigkill_during_a_trial_loses_no_finished_trial_and_the_trial_goes_on(tmp_path: Path, processes) -> None:
    """The driver frozen, its trial's process killed, then the driver killed (a machine lost): the same command
    fails the trial whose process is gone, runs it again from its checkpoint, and keeps the finished one."""
    out = tmp_path / "study"
    args = tune_args(out, 2, steps=2048, sets=[*TINY, "eval_interval=4"])
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    driver = subprocess.Popen([sys.executable, "-m", "discrl.cli", *args], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, env=env)
    processes.append(driver)

    second = RunPaths(out / "trial_0001")
    _wait(lambda: second.latest.is_file() and 4 <= len(steps_of(second.root)) < 16, 240, driver)
    driver.send_signal(signal.SIGSTOP)
    pid = next(t.user_attrs["pid"] for t in load(out).get_trials() if t.state.name == "RUNNING")
    os.kill(pid, signal.SIGKILL)
    driver.kill()
    driver.communicate()
    first = load(out).get_trials()[0]
    assert first.state.name == "COMPLETE"
    kept = RunPaths(out / "trial_0001").metrics.read_text().splitlines()[1:3]  # rows before the checkpoint
    assert main(args) == 0
    trials = load(out).get_trials()
    assert [t.state.name for t in trials] == ["COMPLETE", "FAIL", "COMPLETE"]
    assert trials[0].value == first.value and trials[2].params == trials[1].params
    assert trials[2].user_attrs["run_dir"] == "trial_0001" and trials[2].user_attrs["retry_of"] == 1
    assert "died" in trials[1].user_attrs["error"]
    steps = steps_of(out / "trial_0001")
    assert steps == list(range(64, 2049, 64))  # every iteration once: resumed, not run twice
    assert RunPaths(out / "trial_0001").metrics.read_text().splitlines()[1:3] == kept  # its wall times: not rerun
    assert "retried as 2" in (out / "trials.md").read_text()


BAD = {
    "not a setting": (["--param", "lrate=1e-4:1e-3"], "lrate: unknown setting"),
    "outside the range": (["--param", "gamma=0.9:1.5"], "outside the setting's range"),
    "a log range through 0": (["--param", "vf_coef=0:1:log"], ":log range must lie above 0"),
    "an empty choice list": (["--param", "estimator=,"], "empty list of choices"),
    "a bad choice": (["--param", "estimator=gae,nope"], "estimator: must be one of"),
    "a float range for a whole number": (["--param", "epochs=1:3"], "LOW:HIGH:int"),
    "a range for a choice": (["--param", "estimator=1:2"], "not a number"),
    "a cross-field conflict": (["--param", "lr=1e-5:1e-3:log"], "lr_min: must not exceed lr"),
    "a param also set": (["--param", "n_steps=64:128:int"], "given twice"),
    "the seed": (["--param", "seed=0:3:int"], "give it as --seeds"),
    "LOW above HIGH": (["--param", "lr=1e-3:1e-4"], "LOW must be less than HIGH"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_input_is_one_line_and_exit_2(case: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    param, said = BAD[case]
    args = ["tune", "--algo", "disc", "--env", "Pendulum-v1", "--timesteps", "512", "--out", str(tmp_path / "o"),
            *param, "--set", "n_steps=64"]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("discrl: error:") and said in err, err
    assert not (tmp_path / "o" / "tune.db").exists()


@pytest.mark.parametrize("url", ["nonsense://", "postgresql://nobody@127.0.0.1:1/none", "sqlite:////no/such/dir/t.db"])
def test_a_storage_that_cannot_be_opened_is_one_line_and_exit_2(url: str, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    assert main(tune_args(tmp_path / "o", 1, "--storage", url)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot be opened" in err, err


def test_a_study_with_another_space_or_task_is_refused(study_dir: Path, tmp_path: Path, capsys) -> None:  # noqa: ANN001
    out = copy_of(study_dir, tmp_path)
    other = [a.replace("epochs=1:3:int", "epochs=1:4:int") for a in tune_args(out, 3)]
    assert main(other) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "searches another space" in err and "epochs in [1, 3] int" in err, err
    assert main(tune_args(out, 3, steps=1024)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "other options" in err and "timesteps 512" in err, err
    assert len(load(out).get_trials()) == 2


def test_without_optuna_it_names_the_extra(tmp_path: Path, capsys, monkeypatch) -> None:  # noqa: ANN001
    monkeypatch.setitem(sys.modules, "optuna", None)  # import optuna raises ImportError
    assert main(tune_args(tmp_path / "o", 1)) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'discrl[tune]'" in err, err


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def postgres():  # noqa: ANN201 - the server's URL
    """A throwaway PostgreSQL server on 127.0.0.1 (a free port), run as an unprivileged user, stopped at the end."""
    import tempfile

    tools = {name: shutil.which(name) or f"/usr/local/bin/{name}" for name in ("initdb", "pg_ctl")}
    if not all(os.access(path, os.X_OK) for path in tools.values()):
        pytest.skip("no PostgreSQL here (initdb and pg_ctl not found)")
    pytest.importorskip("psycopg2", reason="no PostgreSQL driver (pip install psycopg2-binary, in discrl[tune])")
    as_user: list[str] = []
    data = Path(tempfile.mkdtemp(prefix="discrl-pg-"))
    if os.geteuid() == 0:  # PostgreSQL refuses to run as root
        if not shutil.which("runuser"):
            pytest.skip("running as root without runuser to start PostgreSQL as another user")
        as_user = ["runuser", "-u", "nobody", "--"]
        os.chown(data, 65534, 65534)
    port = _free_port()
    try:
        subprocess.run([*as_user, tools["initdb"], "-D", str(data / "db"), "-U", "tune", "--auth=trust"],
                       check=True, capture_output=True, timeout=120)
        subprocess.run([*as_user, tools["pg_ctl"], "-D", str(data / "db"), "-l", str(data / "log"), "-w", "-t", "60",
                        "-o", f"-p {port} -h 127.0.0.1 -k {data}", "start"], check=True, capture_output=True,
                       timeout=120)
        yield f"postgresql://tune@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, tools["pg_ctl"], "-D", str(data / "db"), "-m", "immediate", "stop"],
                       capture_output=True, timeout=60)
        shutil.rmtree(data, ignore_errors=True)


def test_two_drivers_share_one_postgresql_study(postgres: str, tmp_path: Path, processes) -> None:  # noqa: ANN001
    """Two drivers (as on two machines, each its own --out) on one study: the budget is met once, not twice."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    drivers = []
    for name in ("a", "b"):
        args = tune_args(tmp_path / name, 2, "--storage", postgres)
        drivers.append(subprocess.Popen([sys.executable, "-m", "discrl.cli", *args], stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True, env=env))
        processes.append(drivers[-1])
    said = [d.communicate(timeout=300)[0] for d in drivers]
    assert [d.returncode for d in drivers] == [0, 0], said
    trials = load(tmp_path, postgres).get_trials()
    assert [t.state.name for t in trials] == ["COMPLETE", "COMPLETE"], said
    ran = [name for t in trials for name in ("a", "b") if (tmp_path / name / t.user_attrs["run_dir"]).is_dir()]
    assert len(ran) == 2, said  # each trial ran once, in one driver's folder
    for name in ("a", "b"):  # each driver's table is the study's: both trials (the other's perhaps still running)
        table = (tmp_path / name / "trials.md").read_text()
        assert "| trial_0000 |" in table and "| trial_0001 |" in table


@pytest.mark.slow  # a Ray cluster of its own: tens of seconds of CPU to start
def test_ray_tasks_share_the_study(tmp_path: Path) -> None:
    """Two trials as Ray tasks on a loopback cluster of two one-CPU nodes (tests/test_cluster.py's). The driver is
    a process of its own, as there: Ray reads RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER once, when it is imported, and
    this process imported Ray before (here, or in an earlier test's fixture); without the variable Ray turns
    127.0.0.1 into this machine's address, where the loopback cluster does not listen, and retries for minutes."""
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    loopback = {"RAY_USAGE_STATS_ENABLED": "0", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    saved = {k: os.environ.get(k) for k in loopback}
    os.environ.update(loopback)  # the nodes' processes (the trials' too) are started with it
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    cluster = Cluster(initialize_head=True, connect=False,
                      head_node_args={"num_cpus": 0, "include_dashboard": False, "node_ip_address": "127.0.0.1"})
    try:
        for _ in range(2):
            cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        for sig, handler in handlers.items():  # Ray's Node leaves a SIGTERM handler of its own in this process
            signal.signal(sig, handler)
        out = tmp_path / "study"
        args = tune_args(out, 2, "--backend", "ray", "--address", cluster.address, "--jobs", "2")
        env = {**os.environ, **loopback, "OMP_NUM_THREADS": "1"}
        driver = subprocess.run([sys.executable, "-m", "discrl.cli", *args], capture_output=True, text=True,
                                env=env, timeout=240)
    finally:
        cluster.shutdown()
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        for k, v in saved.items():
            os.environ.pop(k, None) if v is None else os.environ.__setitem__(k, v)
    assert driver.returncode == 0, driver.stdout + driver.stderr
    trials = load(out).get_trials()
    assert [t.state.name for t in trials] == ["COMPLETE", "COMPLETE"]
    assert all(steps_of(out / t.user_attrs["run_dir"])[-1] == STEPS for t in trials)
    assert "as Ray tasks on 127.0.0.1:" in driver.stdout
