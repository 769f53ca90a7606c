"""An off-policy SB3 peer's run packs small (its replay buffer as the actions that filled it), and a resume from the
packed copy rebuilds the buffer bit for bit and goes on as the unpacked run does; what cannot pack says why."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from discrl.cli import main  # noqa: E402
from discrl.peers.packing import pack_checkpoint  # noqa: E402
from discrl.peers.sb3_replay import is_packed_buffer  # noqa: E402
from discrl.training.checkpoint import read_checkpoint, write_checkpoint  # noqa: E402
from discrl.training.resample import PackError  # noqa: E402
from discrl.training.run_folder import RunPaths  # noqa: E402

pytestmark = pytest.mark.xdist_group("peer_packing")  # one worker: the trained runs below are made once

ROW = 256
OFF = {"learning_starts": 100, "buffer_size": 5000, "batch_size": 32, "policy_kwargs": {"net_arch": [32, 32]}}
LEARNING = ("actor_loss", "critic_loss", "train_return", "eval_return")  # what wall-clock time does not change


def _train(algo: str, out: Path, rows: int, stop_rows: int, hyperparams: dict | None = None) -> list[str]:
    return ["train", "--algo", algo, "--env", "Hopper-v5", "--timesteps", str(ROW * rows), "--stop-after",
            str(ROW * stop_rows), "--out", str(out), "--no-progress", "--set", f"n_steps={ROW}",
            "--set", "eval_episodes=2", "--set", "checkpoint_interval=1",
            "--set", f"hyperparams={json.dumps(hyperparams or OFF)}"]


def _learning(run: Path) -> list[tuple[str, ...]]:
    with RunPaths(run).metrics.open() as f:
        return [tuple(row[k] for k in LEARNING) for row in csv.DictReader(f)]


def _resume(run: Path, stop_rows: int) -> None:
    with pytest.warns(RuntimeWarning, match="fresh episodes"):
        assert main(["train", "--resume", str(run), "--stop-after", str(ROW * stop_rows), "--no-progress"]) == 0


@pytest.fixture(scope="module", params=["sb3-sac", pytest.param("sb3-td3", marks=pytest.mark.slow)])
def stopped_twice(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    """A peer's run stopped at two rows and resumed to three: its buffer holds two stretches of episodes."""
    algo, run = request.param, tmp_path_factory.mktemp(request.param) / "run"
    assert main(_train(algo, run, rows=4, stop_rows=2)) == 0
    _resume(run, 3)
    return algo, run


def test_a_packed_off_policy_peer_holds_its_actions_not_its_buffer(stopped_twice: tuple[str, Path], tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    algo, run = stopped_twice
    capsys.readouterr()
    assert main(["pack", str(run), str(tmp_path / "packed")]) == 0
    assert f"steps the environments again with the {3 * ROW:,} logged actions" in capsys.readouterr().out
    whole, packed = read_checkpoint(RunPaths(run).latest), read_checkpoint(RunPaths(tmp_path / "packed").latest)
    replay = packed["replay_buffer"]
    assert is_packed_buffer(replay) and replay["pos"] == 3 * ROW
    assert replay["log"]["segments"] == [[0, 0], [2 * ROW, 2 * ROW]]  # the run's seed, then seed + steps at resume
    logged = np.asarray(replay["log"]["actions"]).astype(replay["log"]["dtype"])
    assert np.array_equal(logged.astype(np.float32), np.asarray(whole["replay_buffer"]["arrays"]["actions"]))
    assert np.asarray(replay["log"]["actions"]).dtype == np.float32  # SB3's actions, its action noise's too
    size, unpacked = RunPaths(tmp_path / "packed").latest.stat().st_size, RunPaths(run).latest.stat().st_size
    assert unpacked - size > 0.8 * sum(np.asarray(a).nbytes for a in whole["replay_buffer"]["arrays"].values())


def test_a_resume_from_the_packed_copy_rebuilds_the_buffer_and_goes_on_as_the_unpacked_run(
        stopped_twice: tuple[str, Path], tmp_path: Path) -> None:
    from discrl.peers.trainer import PeerTrainer

    algo, run = stopped_twice
    assert main(["pack", str(run), str(tmp_path / "packed")]) == 0
    whole = read_checkpoint(RunPaths(run).latest)["replay_buffer"]
    rebuilt = PeerTrainer.load(tmp_path / "packed")
    assert rebuilt.model.replay_buffer.pos == 0  # not rebuilt to evaluate or predict: at the next learn
    assert is_packed_buffer(rebuilt.state_dict(include_replay=True)["replay_buffer"])  # saved again, still packed
    assert rebuilt.rebuild_replay()  # what learn does first (the resumes below go through it)
    buffer = rebuilt.model.replay_buffer
    assert buffer.pos == 3 * ROW
    for name, rows in whole["arrays"].items():  # the packed rows back, bit for bit
        assert np.array_equal(getattr(buffer, name)[: len(rows)], np.asarray(rows)), name
    rebuilt.close()

    unpacked = tmp_path / "unpacked"
    shutil.copytree(run, unpacked)
    for copy in (unpacked, tmp_path / "packed"):
        _resume(copy, 4)
    assert len(_learning(unpacked)) == 4 and _learning(tmp_path / "packed") == _learning(unpacked)
    assert read_checkpoint(RunPaths(tmp_path / "packed").latest)["replay_buffer"]["log"]["segments"] == \
        [[0, 0], [2 * ROW, 2 * ROW], [3 * ROW, 3 * ROW]]


def test_a_rebuilt_buffer_that_differs_from_the_packed_one_is_said_and_the_run_goes_on(
        stopped_twice: tuple[str, Path], tmp_path: Path) -> None:
    from discrl.peers.trainer import PeerTrainer

    _, run = stopped_twice
    state = pack_checkpoint(read_checkpoint(RunPaths(run).latest))
    state["replay_buffer"]["digest"] = "0" * 64  # as another CPU's simulator would leave it
    write_checkpoint(state, tmp_path / "latest.pt")
    model = PeerTrainer.load(tmp_path / "latest.pt")
    with pytest.warns(RuntimeWarning, match="differs from the one packed"):
        assert not model.rebuild_replay()  # what learn does first: said, and the run goes on with these rows
    assert model.model.replay_buffer.pos == 3 * ROW
    model.close()


def test_a_buffer_just_full_packs_and_one_that_wrapped_round_does_not_and_says_why(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from discrl.peers.trainer import PeerTrainer

    full = tmp_path / "full"  # as a 1M-step run with the zoo's buffer of 1M: every row filled, none overwritten
    assert main(_train("sb3-sac", full, rows=1, stop_rows=1, hyperparams={**OFF, "buffer_size": ROW})) == 0
    capsys.readouterr()
    assert main(["pack", str(full), str(tmp_path / "full_packed")]) == 0
    assert f"with the {ROW:,} logged actions" in capsys.readouterr().out
    whole = read_checkpoint(RunPaths(full).latest)["replay_buffer"]
    model = PeerTrainer.load(tmp_path / "full_packed")
    assert model.rebuild_replay()  # what learn does first; to the packed digest
    buffer = model.model.replay_buffer
    assert buffer.full and buffer.pos == 0
    assert all(np.array_equal(getattr(buffer, k), np.asarray(v)) for k, v in whole["arrays"].items())
    model.close()

    run = tmp_path / "run"
    assert main(_train("sb3-sac", run, rows=1, stop_rows=1, hyperparams={**OFF, "buffer_size": 200})) == 0
    capsys.readouterr()
    assert main(["pack", str(run), str(tmp_path / "packed")]) == 2
    assert "its buffer wrapped round" in capsys.readouterr().err
    assert not (tmp_path / "packed").exists()


def test_a_checkpoint_from_before_the_action_log_loads_and_refuses_to_pack(
        stopped_twice: tuple[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import discrl.training.checkpoint as checkpoint
    from discrl.peers.trainer import PeerTrainer

    _, run = stopped_twice
    state = read_checkpoint(RunPaths(run).latest)
    del state["replay_buffer"]["log"]  # as discrl wrote a peer's buffer before it logged the actions: format 4
    with monkeypatch.context() as m:
        m.setattr(checkpoint, "FORMAT_VERSION", 4)
        write_checkpoint({k: v for k, v in state.items() if k != "format_version"}, tmp_path / "latest.pt")
    assert read_checkpoint(tmp_path / "latest.pt")["format_version"] == checkpoint.FORMAT_VERSION == 5  # migrated
    with pytest.raises(PackError, match="written by a discrl without one"):
        pack_checkpoint(state)
    model = PeerTrainer.load(tmp_path / "latest.pt")
    assert model.model.replay_buffer.pos == 3 * ROW
    with pytest.raises(PackError, match="put back from a checkpoint without one"):
        model.save(tmp_path / "again.pt", packed=True)
    model.close()


def test_float64_actions_stay_float64_in_the_pack_unless_float32_holds_them_exactly() -> None:
    from discrl.peers.sb3_replay import pack_buffer

    def replay(actions: np.ndarray) -> dict:
        log = {"actions": actions, "segments": [[0, 0]], "complete": True}
        return {"pos": len(actions), "full": False, "buffer_size": 10, "arrays": {"actions": actions}, "log": log}

    exact = np.array([[[0.5, -0.25]], [[1.0, 0.125]]])
    noisy = exact + 1e-12  # an action noise of float64 (SB3's before its float32 default): the env got these
    for actions, stored in ((exact, np.float32), (noisy, np.float64)):
        packed = pack_buffer(replay(actions))["log"]
        assert packed["dtype"] == "<f8" and np.asarray(packed["actions"]).dtype == stored
        assert np.array_equal(np.asarray(packed["actions"]).astype(packed["dtype"]), actions)


def test_which_runs_pack_and_how() -> None:
    for algo in ("sb3-ppo", "sb3-trpo", "acktr", "trust-pcl"):  # small as they are: copied whole
        state = {"algo": algo, "replay": {"obs": np.zeros(3)}}
        assert pack_checkpoint(state) is state
    with pytest.raises(PackError, match="holds no replay buffer"):
        pack_checkpoint({"algo": "sb3-sac", "replay_buffer": None})
    with pytest.raises(PackError, match="holds no replay"):
        pack_checkpoint({"algo": "sql", "model": {"replay": None}})


def test_the_campaign_packs_a_peer_s_run(stopped_twice: tuple[str, Path], tmp_path: Path) -> None:
    import importlib
    import sys

    experiments = str(Path(__file__).resolve().parents[1] / "experiments")
    sys.path.insert(0, experiments)
    try:
        collect = importlib.import_module("collect")
    finally:
        sys.path.remove(experiments)
    _, run = stopped_twice
    line = collect.pack_into(run, tmp_path / "resume" / run.name)
    assert line is not None and line.startswith("packed") and f"step {3 * ROW}" in line, line
    assert is_packed_buffer(read_checkpoint(RunPaths(tmp_path / "resume" / run.name).latest)["replay_buffer"])
    assert collect.pack_into(run, tmp_path / "resume" / run.name).startswith("kept")



SQL_SMALL = ["--set", "n_steps=64", "--set", "eval_episodes=1", "--set", "batch_size=16", "--set", "learning_starts=32",
             "--set", "hidden_size=16", "--set", "checkpoint_interval=1"]


def test_sql_packs_its_replay_as_its_actions_and_a_resume_from_the_pack_goes_on_bit_identical(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from discrl.peers.sql import SQL, pack_replay

    run = tmp_path / "sql"
    assert main(["train", "--algo", "sql", "--env", "Hopper-v5", "--timesteps", "256", "--stop-after", "128",
                 "--out", str(run), "--no-progress", *SQL_SMALL]) == 0
    capsys.readouterr()
    assert main(["pack", str(run), str(tmp_path / "packed")]) == 0
    assert "with the 128 stored actions to rebuild its replay" in capsys.readouterr().out
    whole = read_checkpoint(RunPaths(run).latest)["model"]["replay"]
    packed = read_checkpoint(RunPaths(tmp_path / "packed").latest)["model"]["replay"]
    assert set(packed) == {"pos", "full", "segments", "complete", "actions", "digest"}
    assert packed["segments"] == [[0, 0]]
    model = SQL.load(tmp_path / "packed")
    assert len(model.replay) == 0 and "digest" in model.state_dict(include_replay=True)["model"]["replay"]
    assert model.rebuild_replay()  # what learn does first; to the packed digest
    assert all(np.array_equal(a, np.asarray(whole[k])) for k, a in model.replay.arrays().items())
    again = pack_replay(model.replay.state_dict())  # the rebuilt replay packs again, to the same
    assert again["digest"] == packed["digest"] and again["segments"] == packed["segments"]
    model.close()

    for copy in (run, tmp_path / "packed"):
        assert main(["train", "--resume", str(copy), "--stop-after", "256", "--no-progress"]) == 0
    columns = ("q_loss", "q_mean", "train_return", "eval_return")
    rows = []
    for copy in (run, tmp_path / "packed"):
        with RunPaths(copy).metrics.open() as f:
            rows.append([tuple(r[k] for k in columns) for r in csv.DictReader(f)])
    assert len(rows[0]) == 4 and rows[0] == rows[1]  # the exact resume: the same losses and returns


def test_a_sql_replay_that_was_overwritten_or_from_before_the_segments_does_not_pack() -> None:
    from discrl.peers.sql import TransitionReplay, pack_replay

    replay = TransitionReplay(4, 2, 1)
    replay.start_segment(0)
    for _ in range(4):
        replay.add(np.zeros(2), np.zeros(1), 0.0, np.zeros(2), False)
    assert pack_replay(replay.state_dict())["digest"]  # just full: every row still the first written
    replay.add(np.zeros(2), np.zeros(1), 0.0, np.zeros(2), False)
    with pytest.raises(PackError, match="rows were overwritten"):
        pack_replay(replay.state_dict())
    old = {k: v for k, v in TransitionReplay(4, 2, 1).state_dict().items() if k not in ("segments", "complete")}
    with pytest.raises(PackError, match="without its segments"):
        pack_replay(old)
