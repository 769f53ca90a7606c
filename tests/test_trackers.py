"""Tracking to MLflow and Weights & Biases: the settings as parameters, every metrics row at its global step,
every evaluation's return, config.json and the curve as artefacts, one tracker run across a resume, and a
tracker that fails never stopping training."""

from __future__ import annotations

import csv
import json
import os
import socket
import struct
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from discrl import PPO
from discrl.trackers import MLflow, Tracker, WandB
from discrl.trackers.base import flat_params

TINY = ["--set", "n_steps=64", "--set", "epochs=1", "--set", "grad_steps=2", "--set", "minibatch_size=16",
        "--set", "eval_episodes=2", "--set", "eval_max_steps=400", "--set", "checkpoint_interval=1",
        "--set", "eval_async=false"]


def _discrl(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "discrl.cli", *args], capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})}, cwd=cwd)


def _column(path: Path, name: str) -> list[float]:
    with path.open() as f:
        return [float(row[name]) for row in csv.DictReader(f) if row[name] not in ("", "nan")]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def mlflow_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A real ``mlflow server`` on 127.0.0.1 with an SQLite store, stopped at the end of the module."""
    root = tmp_path_factory.mktemp("mlflow_server")
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port),
                             "--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}", "--workers", "1",
                             "--artifacts-destination", str(root / "artifacts")],
                            stdout=subprocess.DEVNULL, stderr=(root / "server.log").open("w"), cwd=root)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=5) as reply:
                    if reply.status == 200:
                        break
            except OSError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"mlflow server did not start: {(root / 'server.log').read_text()[-2000:]}")
            time.sleep(0.5)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_mlflow_server_gets_the_settings_every_row_every_evaluation_and_the_files_across_a_resume(
        mlflow_server: str, tmp_path: Path) -> None:
    from mlflow.tracking import MlflowClient

    run = tmp_path / "run"
    env = {"MLFLOW_TRACKING_URI": mlflow_server, "MLFLOW_EXPERIMENT_NAME": "tracking-test"}
    first = _discrl("train", "--algo", "ppo", "--env", "Pendulum-v1", "--timesteps", "256", "--stop-after", "128",
                    "--out", str(run), "--no-progress", "--track", "mlflow", *TINY, env=env)
    assert first.returncode == 0, first.stderr
    record = json.loads((run / "tracking.json").read_text())["mlflow"]
    client = MlflowClient(mlflow_server)
    assert client.get_run(record["run_id"]).info.status == "KILLED"  # stopped short of its target, to go on

    # no --track: the folder's tracking.json names the tracker
    again = _discrl("train", "--resume", str(run), "--stop-after", "256", "--no-progress", env=env)
    assert again.returncode == 0, again.stderr
    assert json.loads((run / "tracking.json").read_text())["mlflow"]["run_id"] == record["run_id"]
    logged = client.get_run(record["run_id"])
    assert logged.info.status == "FINISHED"
    assert logged.info.run_name == "run"
    config = json.loads((run / "config.json").read_text())
    assert logged.data.params == flat_params(config)
    assert logged.data.params["n_steps"] == "64" and logged.data.params["algo"] == "ppo"

    def history(key: str) -> list[tuple[int, float]]:
        return sorted((m.step, m.value) for m in client.get_metric_history(record["run_id"], key))

    steps = _column(run / "metrics.csv", "global_step")
    assert [s for s, _ in history("global_step")] == steps == [64, 128, 192, 256]
    assert history("eval_return") == list(zip(_column(run / "eval.csv", "global_step"),
                                              _column(run / "eval.csv", "eval_return")))
    kl = history("kl")
    assert [s for s, _ in kl] == steps and [v for _, v in kl] == pytest.approx(_column(run / "metrics.csv", "kl"))
    stored = {a.path for a in client.list_artifacts(record["run_id"])}
    assert {"config.json", "curve.png"} <= stored


def test_mlflow_in_a_local_file_store_from_python(tmp_path: Path, tiny: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    from mlflow.tracking import MlflowClient

    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")  # MLflow 3 keeps its folder store for those who ask
    uri = (tmp_path / "mlruns").as_uri()
    tracker = MLflow(tracking_uri=uri, experiment="local", tags={"task": "pendulum"})
    model = PPO("Pendulum-v1", seed=0, run_dir=tmp_path / "run", **tiny)
    model.learn(128, callback=tracker)
    model.close()
    run = MlflowClient(uri).get_run(tracker.run_id)
    assert run.info.status == "FINISHED" and run.data.tags["task"] == "pendulum"
    assert run.data.params["seed"] == "0" and run.data.params["env_id"] == "Pendulum-v1"
    assert run.data.metrics["global_step"] == 128
    assert (tmp_path / "mlruns").is_dir()


def _wandb_records(path: Path) -> Iterator[object]:
    """The records of a W&B transaction log (``run-ID.wandb``): 32 KiB blocks of checksum, length, type, data."""
    from wandb.proto import wandb_internal_pb2 as pb

    data, at, block, pending = path.read_bytes(), 7, 32768, b""
    assert data[:4] == b":W&B"
    while at + 7 <= len(data):
        if block - at % block < 7:  # a block's tail too short for a record header is padding
            at += block - at % block
            continue
        _, length, kind = struct.unpack("<IHB", data[at:at + 7])
        if length == 0 and kind == 0:
            break
        pending, at = pending + data[at + 7:at + 7 + length], at + 7 + length
        if kind in (1, 4):  # a whole record, or the last piece of one
            record = pb.Record()
            record.ParseFromString(pending)
            pending = b""
            yield record


def _offline_run(root: Path, run_id: str) -> tuple[list[dict[str, str]], set[str], dict[str, str]]:
    """What W&B's offline runs with ``run_id`` under ``root`` logged: history rows, file names, config."""
    rows, files, config = [], set(), {}
    for log in sorted(root.rglob(f"run-{run_id}.wandb")):
        for record in _wandb_records(log):
            kind = record.WhichOneof("record_type")
            if kind == "history":
                rows.append({item.key or "/".join(item.nested_key): item.value_json for item in record.history.item})
            elif kind == "files":
                files |= {Path(f.path).name for f in record.files.files}
            elif kind in ("run", "config"):
                updates = record.run.config.update if kind == "run" else record.config.update
                config.update({u.key: json.loads(u.value_json) for u in updates})
    return rows, files, config


def test_wandb_offline_logs_rows_against_the_global_step_and_a_resume_continues_its_run(
        tmp_path: Path, tiny: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    run_dir = tmp_path / "run"
    model = PPO("Pendulum-v1", seed=0, run_dir=run_dir, **tiny)
    first = WandB(project="tracking-test", dir=str(tmp_path))
    model.learn(128, schedule_timesteps=256, callback=first)
    run_id = json.loads((run_dir / "tracking.json").read_text())["wandb"]["id"]
    second = WandB(project="tracking-test", dir=str(tmp_path))
    model.learn(128, reset_num_timesteps=False, callback=second)  # the same W&B run, from tracking.json
    model.close()
    assert len(list(tmp_path.rglob(f"run-{run_id}.wandb"))) == 2
    rows, files, config = _offline_run(tmp_path, run_id)
    assert [int(r["global_step"]) for r in rows] == _column(run_dir / "metrics.csv", "global_step") == [64, 128, 192,
                                                                                                       256]
    evaluated = [(int(r["global_step"]), float(r["eval_return"])) for r in rows if "eval_return" in r]
    assert evaluated == list(zip(_column(run_dir / "eval.csv", "global_step"),
                                 _column(run_dir / "eval.csv", "eval_return")))
    assert {"config.json", "curve.png"} <= files
    assert config["n_steps"] == "64" and config["algo"] == "ppo"


class _Broken(Tracker):
    """Fails at its second row; counts what it was asked to do."""

    name = "broken"

    def __init__(self) -> None:
        super().__init__()
        self.rows = 0
        self.finished = False

    def start(self, model: object, record: dict | None) -> dict:
        return {"id": "x"}

    def log(self, metrics: dict, step: int) -> None:
        self.rows += 1
        if self.rows == 2:
            raise ConnectionError("tracking server went away")

    def store(self, path: Path) -> None:
        raise AssertionError("a failed tracker is asked nothing more")

    def finish(self, schedule_done: bool) -> None:
        self.finished = True


def test_a_tracker_that_fails_mid_run_warns_once_and_training_and_the_csvs_go_on(tmp_path: Path,
                                                                                 tiny: dict) -> None:
    tracker = _Broken()
    model = PPO("Pendulum-v1", seed=0, run_dir=tmp_path / "run", **tiny)
    with pytest.warns(RuntimeWarning, match="broken tracking stopped .*tracking server went away") as caught:
        model.learn(256, callback=tracker)
    model.close()
    assert len([w for w in caught if "tracking stopped" in str(w.message)]) == 1
    assert tracker.rows == 2 and not tracker.finished
    assert _column(tmp_path / "run" / "metrics.csv", "global_step") == [64, 128, 192, 256]


def test_a_tracker_whose_package_is_missing_is_one_line_naming_the_extra_and_leaves_no_folder(
        tmp_path: Path) -> None:
    out = tmp_path / "run"
    code = ("import sys; sys.modules['mlflow'] = None; sys.modules['mlflow.tracking'] = None; "
            "from discrl.cli import main; sys.exit(main(sys.argv[1:]))")
    done = subprocess.run([sys.executable, "-c", code, "train", "--algo", "ppo", "--env", "Pendulum-v1",
                           "--out", str(out), "--track", "mlflow"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == ["discrl: error: MLflow tracking needs MLflow: "
                                                "pip install 'discrl[mlflow]'"]
    assert not out.exists()


def test_an_unknown_tracker_is_refused_on_the_command_line_and_in_a_config_file(tmp_path: Path) -> None:
    flag = _discrl("train", "--algo", "ppo", "--env", "Pendulum-v1", "--out", str(tmp_path / "a"),
                   "--track", "neptune")
    assert flag.returncode == 2 and "invalid choice: 'neptune'" in flag.stderr
    config = tmp_path / "run.toml"
    config.write_text('algo = "ppo"\nenv = "Pendulum-v1"\ntrack = ["mlflow", "neptune"]\n')
    filed = _discrl("train", "--config", str(config), "--out", str(tmp_path / "b"))
    assert filed.returncode == 2
    assert filed.stderr.strip().splitlines() == [f"discrl: error: --config {config}: track: unknown tracker "
                                                 f"'neptune' (known: mlflow, wandb)"]
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
