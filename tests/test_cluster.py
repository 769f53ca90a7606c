"""``discrl sweep --backend ray`` on a real Ray cluster of this machine (loopback only): retries after a
lost node, results equal to the local pool's, runs that fail by themselves, and the run folder's lock."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from discrl.cli import main
from discrl.common.locks import FolderLock
from discrl.training.run_folder import RunPaths

pytestmark = pytest.mark.xdist_group("ray")  # under pytest-xdist, one worker holds the module's one cluster

DATA = Path(__file__).parent / "data"
SMALL = ["n_steps=256", "eval_episodes=2", "checkpoint_interval=1"]
CLOCK = {"wall_time", "steps_per_second", "time_sample", "time_prepare", "time_update", "time_eval",
         "time_eval_wait", "time_checkpoint", "time_total", "eval_wall_time"}


def _sweep_args(out: Path, algos: list[str], envs: list[str], seeds: list[str], iterations: int) -> list[str]:
    args = ["sweep", "--algo", *algos, "--env", *envs, "--seeds", *seeds, "--timesteps", str(256 * iterations),
            "--out", str(out)]
    for item in SMALL:
        args += ["--set", item]
    return args


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in r.items() if k not in CLOCK and not k.startswith("time_")} for r in csv.DictReader(f)]


def _iterations(run: Path) -> list[int]:
    return [int(r["iteration"]) for r in _rows(RunPaths(run).metrics)]


def _manifest(out: Path) -> dict:
    try:
        return json.loads((out / "sweep.json").read_text())["runs"]
    except (OSError, ValueError, KeyError):
        return {}


@pytest.fixture(scope="module")
def cluster():
    """A head without CPUs (the driver and the sweep's actor live there) and two one-CPU worker nodes."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    saved = dict(os.environ)
    os.environ.update(RAY_USAGE_STATS_ENABLED="0", RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
                      PYTHONPATH=os.pathsep.join(filter(None, [str(DATA), os.environ.get("PYTHONPATH")])))
    os.environ.pop("RAY_ADDRESS", None)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    cluster = Cluster(initialize_head=True, connect=False,
                      head_node_args={"num_cpus": 0, "include_dashboard": False, "node_ip_address": "127.0.0.1"})
    for _ in range(2):
        cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
    for sig, handler in handlers.items():  # Ray's Node leaves a SIGTERM handler of its own in this process
        signal.signal(sig, handler)
    assert cluster.address.startswith("127.0.0.1:")
    try:
        yield cluster
    finally:
        cluster.shutdown()
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        os.environ.clear()
        os.environ.update(saved)
        del ray


def _wait_for_a_running_run(out: Path, proc: subprocess.Popen, rows: int, timeout: float = 240) -> tuple[str, str]:
    """``(run name, node id)`` of a run that has ``rows`` rows and more to go."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[0]
        for name, record in _manifest(out).items():
            metrics = RunPaths(out / name).metrics
            going = record.get("state") == "running" and record.get("node_id") and metrics.is_file()
            if going and rows <= len(_iterations(out / name)) < rows + 3:
                return name, record["node_id"]
        time.sleep(0.05)
    raise AssertionError("no run got going")


@pytest.mark.slow
def test_a_lost_node_is_retried_from_the_checkpoint_and_the_results_equal_the_local_pool(
    cluster, tmp_path: Path, capsys
) -> None:
    iterations = 10
    grid = (["disc", "ppo"], ["Hopper-v5"], ["0", "1"], iterations)
    local, remote = tmp_path / "local", tmp_path / "ray"
    sweep = subprocess.Popen(
        [sys.executable, "-m", "discrl.cli", *_sweep_args(remote, *grid), "--backend", "ray",
         "--address", cluster.address], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        name, node_id = _wait_for_a_running_run(remote, sweep, rows=2)
        node = next(n for n in cluster.worker_nodes if n.node_id == node_id)
        cluster.remove_node(node, allow_graceful=False)  # its raylet and workers die; the run's process is told
        cluster.add_node(num_cpus=1, node_ip_address="127.0.0.1")
        text, _ = sweep.communicate(timeout=400)
    finally:
        sweep.kill()
    assert sweep.returncode == 0, text
    record = _manifest(remote)[name]
    assert record["state"] == "done" and record["attempts"] >= 2, (record, text)
    assert f"{name} -> {256 * iterations:,} steps (attempt 2" in text
    log = RunPaths(remote / name).sweep_log.read_text()
    assert "resuming " in log, log  # the retry went on from the checkpoint, not from the start
    assert _iterations(remote / name) == list(range(1, iterations + 1))  # every iteration once

    assert main([*_sweep_args(local, *grid), "--jobs", "2"]) == 0
    capsys.readouterr()
    for run in sorted(p for p in local.iterdir() if p.is_dir()):
        for file in ("metrics.csv", "eval.csv"):
            assert _rows(remote / run.name / file) == _rows(run / file), (run.name, file)


def test_a_run_that_fails_by_itself_is_not_retried_and_a_rerun_skips_the_finished(cluster, tmp_path: Path) -> None:
    out = tmp_path / "ray"
    grid = _sweep_args(out, ["disc"], ["Hopper-v5", "faulty_env:FaultyHopper-v0"], ["0"], 2)
    args = [sys.executable, "-m", "discrl.cli", *grid, "--backend", "ray", "--address", cluster.address]
    first = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert first.returncode == 1, first.stdout + first.stderr
    runs = _manifest(out)
    faulty, hopper = runs["disc_FaultyHopper-v0_s0"], runs["disc_Hopper-v5_s0"]
    assert faulty["state"] == "failed" and faulty["attempts"] == 1, faulty
    assert "environment failed" in faulty["error"] and "a test's fault" in faulty["error"]
    assert hopper["state"] == "done" and hopper["last_step"] == 512
    assert "1 of 2 failed: disc_FaultyHopper-v0_s0" in first.stdout

    def written() -> dict[str, bytes]:  # every file of the runs, their logs included, but the sweep's own
        return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
                if p.is_file() and p.name not in ("sweep.json", ".sweep.lock")}

    before = written()
    again = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert again.returncode == 1 and "done     disc_Hopper-v5_s0 (at 512 steps)" in again.stdout, again.stdout
    assert "FAILED   disc_FaultyHopper-v0_s0 (in an earlier sweep" in again.stdout
    assert written() == before  # nothing to run: no process started, no log line, no row
    assert _manifest(out)["disc_FaultyHopper-v0_s0"]["attempts"] == 1


def test_without_ray_the_ray_backend_is_one_line_and_status_2(tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    assert main(_sweep_args(tmp_path / "out", ["disc"], ["Hopper-v5"], ["0"], 1) + ["--backend", "ray"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'pip install "discrl[ray]"' in err


def test_an_address_where_nothing_answers_is_one_line_and_status_2_at_once(tmp_path: Path, capsys) -> None:
    import socket

    from discrl.sweeps.ray_address import check_reachable

    with socket.socket() as probe:  # a port just freed: nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    start = time.monotonic()
    args = _sweep_args(tmp_path / "out", ["disc"], ["Hopper-v5"], ["0"], 1)
    assert main(args + ["--backend", "ray", "--address", f"127.0.0.1:{port}"]) == 2
    assert time.monotonic() - start < 60  # Ray alone retries such an address for many minutes
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"cannot join Ray at 127.0.0.1:{port}: nothing answers there" in err, err
    with socket.socket() as listening:  # something answers: left to Ray; and names Ray resolves itself
        listening.bind(("127.0.0.1", 0))
        listening.listen()
        for address in (f"127.0.0.1:{listening.getsockname()[1]}", f"ray://127.0.0.1:{listening.getsockname()[1]}",
                        "auto"):
            check_reachable(address, timeout=5)


@pytest.mark.parametrize(("bound", "loopback_only"), [("127.0.0.1", True), ("0.0.0.0", False)])
def test_a_cluster_that_listens_on_the_loopback_only_is_told_from_one_that_listens_outward_too(
        bound: str, loopback_only: bool, monkeypatch) -> None:  # noqa: ANN001
    import socket

    from discrl.sweeps import ray_address as cluster

    monkeypatch.setattr(cluster, "_outward_ip", lambda: "127.0.0.2")  # this machine's address as others see it
    with socket.socket() as head:
        head.bind((bound, 0))
        head.listen()
        port = head.getsockname()[1]
        assert cluster.check_reachable(f"127.0.0.1:{port}", timeout=5) is loopback_only
        assert cluster.check_reachable(f"localhost:{port}", timeout=5) is loopback_only
        if loopback_only:  # the outward address itself: nothing there
            with pytest.raises(cluster.SweepError, match="nothing answers there"):
                cluster.check_reachable(f"127.0.0.2:{port}", timeout=5)
        else:  # not a loopback name: Ray keeps it as it is
            assert cluster.check_reachable(f"127.0.0.2:{port}", timeout=5) is False
    monkeypatch.setattr(cluster, "_outward_ip", lambda: None)  # no outward address: Ray stays on the loopback
    with socket.socket() as head:
        head.bind(("127.0.0.1", 0))
        head.listen()
        assert cluster.check_reachable(f"127.0.0.1:{head.getsockname()[1]}", timeout=5) is False


def test_a_run_folder_has_one_writer_and_the_sweep_waits_for_it(tmp_path: Path, capsys, monkeypatch) -> None:  # noqa: ANN001
    import discrl.sweeps.sweep
    out = tmp_path / "sweep"
    assert main([*_sweep_args(out, ["ppo"], ["Hopper-v5"], ["0"], 2), "--stop-after", "256"]) == 0
    run = out / "ppo_Hopper-v5_s0"
    held = FolderLock(RunPaths(run).lock).acquire()  # another discrl train writes the folder
    assert main(["train", "--resume", str(run), "--stop-after", "512", "--no-progress"]) == 75  # EX_TEMPFAIL
    err = capsys.readouterr().err
    assert f"{run} is in use by pid {os.getpid()}" in err and err.count("\n") == 1
    wait_for_lock = discrl.sweeps.sweep._wait_for_lock

    def ends_meanwhile(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        threading.Timer(1.0, held.release).start()  # the other writer ends once the sweep waits, however late
        return wait_for_lock(*args, **kwargs)

    monkeypatch.setattr(discrl.sweeps.sweep, "_wait_for_lock", ends_meanwhile)
    assert main(_sweep_args(out, ["ppo"], ["Hopper-v5"], ["0"], 2)) == 0
    text = capsys.readouterr().out
    assert "waiting  ppo_Hopper-v5_s0" in text and "finished ppo_Hopper-v5_s0" in text
    assert _iterations(run) == [1, 2]


@pytest.mark.slow
def test_sigterm_to_the_driver_stops_every_run_with_a_checkpoint_and_the_same_command_goes_on(
    cluster, tmp_path: Path
) -> None:
    out = tmp_path / "ray"
    args = [sys.executable, "-m", "discrl.cli", *_sweep_args(out, ["ppo"], ["Hopper-v5"], ["0", "1"], 400),
            "--backend", "ray", "--address", cluster.address]
    sweep = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    runs = [out / f"ppo_Hopper-v5_s{seed}" for seed in (0, 1)]
    deadline = time.monotonic() + 240
    while not all(RunPaths(r).metrics.is_file() and len(_iterations(r)) >= 2 for r in runs):
        assert time.monotonic() < deadline and sweep.poll() is None
        time.sleep(0.1)
    sweep.send_signal(signal.SIGTERM)  # a batch system ending the job (Ray workers' children see no SIGINT)
    text, _ = sweep.communicate(timeout=120)
    assert sweep.returncode == 128 + signal.SIGTERM, text
    assert text.count("stopped  ppo_Hopper-v5_s") == 2 and "FAILED" not in text, text
    for run in runs:
        import torch

        assert torch.load(RunPaths(run).latest, weights_only=False)["iteration"] == len(_iterations(run))
        assert _manifest(out)[run.name]["state"] == "stopped"
    done = max(len(_iterations(r)) for r in runs)
    again = subprocess.run([*args, "--stop-after", str(256 * (done + 1))], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout
    for run in runs:
        assert _iterations(run) == list(range(1, done + 2))


def test_the_memory_a_task_asks_for_follows_the_run_s_replay_store(tmp_path: Path) -> None:
    from discrl.sweeps.cluster import BASE_BYTES, memory_request
    from discrl.sweeps.sweep import Job

    def job(algo: str, env_id: str, target: int = 300_000) -> Job:
        return Job(algo, env_id, 0, target, target, tmp_path / algo)

    # DISC: 64 batches of 2,048 steps, float32 observation, action, mean, log-std, reward and flags
    assert memory_request(job("disc", "Humanoid-v5"), []) == BASE_BYTES + 3 * 64 * 2048 * 4 * (348 + 3 * 17 + 3)
    assert memory_request(job("ppo", "Hopper-v5"), []) == BASE_BYTES + 3 * 2048 * 4 * (11 + 3 * 3 + 3)
    # an off-policy peer: the rows its buffer fills by the target, float64 observations twice
    assert memory_request(job("sb3-sac", "Humanoid-v5"), []) == BASE_BYTES + 3 * 300_000 * (16 * 348 + 4 * 17 + 12)
    small = memory_request(job("sb3-td3", "Hopper-v5"), ['hyperparams={"buffer_size": 1000}'])
    assert small == BASE_BYTES + 3 * 1000 * (16 * 11 + 4 * 3 + 12)
    assert memory_request(job("sb3-ppo", "Humanoid-v5"), []) == BASE_BYTES


def test_the_memory_request_covers_three_copies_of_the_store_as_measured(tmp_path: Path) -> None:
    """The request's per-row counts against the bytes a real store holds: a DISC run's batches once full,
    and SB3's replay buffer's arrays for Humanoid-v5's spaces (float64 observations, twice)."""
    import gymnasium as gym

    from discrl import DISC
    from discrl.sweeps.cluster import BASE_BYTES, memory_request
    from discrl.sweeps.sweep import Job

    model = DISC("Hopper-v5", seed=0, n_steps=64, replay_batches=2, eval_interval=0, epochs=1, grad_steps=1,
                 minibatch_size=16)
    model.learn(3 * 64)  # the store full: its 2 newest batches
    held = sum(t.numel() * t.element_size() for b in model.store for t in b.state_dict().values())
    model.close()
    asked = memory_request(Job("disc", "Hopper-v5", 0, 192, 192, tmp_path / "d"), ["n_steps=64", "replay_batches=2"])
    assert 3 * held <= asked - BASE_BYTES <= 1.2 * 3 * held

    buffers = pytest.importorskip("stable_baselines3.common.buffers")
    env = gym.make("Humanoid-v5")
    buffer = buffers.ReplayBuffer(1000, env.observation_space, env.action_space, device="cpu")
    env.close()
    arrays = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
    per_row = sum(getattr(buffer, name).nbytes for name in arrays) / 1000
    peer = Job("sb3-sac", "Humanoid-v5", 0, 500, 500, tmp_path / "s")
    asked = memory_request(peer, ['hyperparams={"buffer_size": 1000}'])
    assert asked - BASE_BYTES == 3 * 500 * per_row  # the rows it fills by its target, not the buffer's size
