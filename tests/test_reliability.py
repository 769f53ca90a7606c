"""Reliability: a run killed at any moment resumes bit-identical to one never interrupted; damaged
checkpoints are caught; environment faults end a run with the error written down.

The kill points are drawn at random on every run of the suite; the seed is printed (and named in
a failure's message), and ``DISCRL_FAULT_SEED=N`` replays a draw.
"""

from __future__ import annotations

import csv
import os
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import example, given, settings
from hypothesis import strategies as st

from discrl.training import checkpoint as checkpoint_module
from discrl.training import data_only
from discrl.training.checkpoint import CheckpointError, read_checkpoint, write_checkpoint
from discrl.training.run_folder import TIMING_COLUMNS

RUNNER = Path(__file__).parent / "data" / "fault_runner.py"
N_STEPS, ITERATIONS = 256, 6
SETTINGS = ["n_steps=256", "epochs=2", "grad_steps=4", "minibatch_size=32", "eval_episodes=2", "eval_max_steps=2000",
            "checkpoint_interval=2"]
SEED = int(os.environ.get("DISCRL_FAULT_SEED", random.SystemRandom().randrange(10**6)))
print(f"\ntests/test_reliability.py: fault seed {SEED} (DISCRL_FAULT_SEED={SEED} replays it)")


def _train_args(out: Path) -> list[str]:
    args = ["train", "--algo", "disc", "--env", "Hopper-v5", "--seed", "5", "--timesteps", str(N_STEPS * ITERATIONS),
            "--threads", "1", "--no-progress", "--out", str(out)]
    return args + [x for item in SETTINGS for x in ("--set", item)]


def _run(args: list[str], timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reference") / "run"
    done = _run([sys.executable, "-m", "discrl.cli", *_train_args(out)])
    assert done.returncode == 0, done.stderr
    return out


def _assert_same_run(run: Path, reference: Path, what: str) -> None:
    for name in ("metrics.csv", "eval.csv"):
        got, want = _rows(run / name), _rows(reference / name)
        assert [r["iteration"] for r in got] == [str(i) for i in range(1, ITERATIONS + 1)], f"{what}: {name} rows"
        for g, w in zip(got, want):
            diff = {k: (w[k], g.get(k)) for k in w if g.get(k) != w[k]}
            assert not diff, f"{what} (fault seed {SEED}), {name}, iteration {w['iteration']}: {diff}"


# (phase, first and last count at which it may strike): after the first checkpoint (iteration 2), before the end
KILL_POINTS = {
    "sample": (2 * N_STEPS + 1, ITERATIONS * N_STEPS),  # an environment step of iterations 3-6
    "prepare": (3, ITERATIONS),
    "update": (2 * 8 + 1, ITERATIONS * 8),  # 2 epochs x 4 steps per iteration
    "eval": (3, ITERATIONS),
    "checkpoint": (2, 3),  # iteration 4's or 6's latest.pt, half written
}


@pytest.mark.parametrize("phase", [*KILL_POINTS, "sample-twice", "sample-before-the-first-checkpoint"])
def test_a_run_killed_anywhere_resumes_bit_identical(phase: str, uninterrupted: Path, tmp_path: Path) -> None:
    """Also a kill before the first checkpoint: --resume then starts the run over from its config.json."""
    rng = random.Random(f"{SEED}-{phase}")
    out = tmp_path / "run"
    if phase == "sample-twice":
        kills = [("sample", rng.randint(2 * N_STEPS + 1, 4 * N_STEPS)), ("sample", rng.randint(1, 2 * N_STEPS))]
    elif phase == "sample-before-the-first-checkpoint":  # in iteration 2, with iteration 1's row on its way
        kills = [("sample", rng.randint(N_STEPS + 1, 2 * N_STEPS))]
    else:
        kills = [(phase, rng.randint(*KILL_POINTS[phase]))]
    for i, (where, count) in enumerate(kills):
        args = _train_args(out) if i == 0 else ["train", "--resume", str(out), "--no-progress"]
        killed = _run([sys.executable, str(RUNNER), where, str(count), "--", *args])
        assert killed.returncode == -9, f"{where} at call {count} (seed {SEED}): {killed.returncode} {killed.stderr}"
    resumed = _run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(out), "--no-progress"])
    assert resumed.returncode == 0, resumed.stderr
    assert "not bit-identical" not in resumed.stderr
    started_over = "starting it over from its config.json" in resumed.stderr
    assert started_over == (phase == "sample-before-the-first-checkpoint")
    _assert_same_run(out, uninterrupted, f"killed at {kills}")


def test_a_graceful_stop_resumes_bit_identical(uninterrupted: Path, tmp_path: Path) -> None:
    count = random.Random(f"{SEED}-term").randint(N_STEPS + 1, (ITERATIONS - 1) * N_STEPS)
    out = tmp_path / "run"
    stopped = _run([sys.executable, str(RUNNER), "term", str(count), "--", *_train_args(out)])
    assert stopped.returncode == 143, stopped.stderr
    resumed = _run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(out), "--no-progress"])
    assert resumed.returncode == 0, resumed.stderr
    _assert_same_run(out, uninterrupted, f"SIGTERM at step {count}")


def test_save_load_and_learn_on_continue_bit_identical_through_the_python_api(tmp_path: Path) -> None:
    from discrl import DISC

    settings = dict(n_steps=256, epochs=2, grad_steps=4, minibatch_size=32, eval_episodes=2, eval_max_steps=2000,
                    eval_async=False, torch_threads=1)

    def strip(rows: list[dict]) -> list[dict]:
        return [{k: "nan" if v != v else v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]

    straight: list[dict] = []
    model = DISC("Hopper-v5", seed=4, **settings)
    model.learn(N_STEPS * 5, callback=lambda m, row: straight.append(row))
    model.close()
    pieces: list[dict] = []
    model = DISC("Hopper-v5", seed=4, **settings)
    model.learn(N_STEPS * 5, callback=lambda m, row: (pieces.append(row), row["iteration"] < 2)[1])
    model.save(tmp_path / "model.pt", include_replay=True)
    model.close()
    model = DISC.load(tmp_path / "model.pt")
    model.learn(N_STEPS * 2, reset_num_timesteps=False, callback=lambda m, row: pieces.append(row))
    model.close()  # and a later learn() on the same object goes on from where close() left the episodes
    model.learn(N_STEPS, reset_num_timesteps=False, callback=lambda m, row: pieces.append(row))
    model.close()
    assert [r["iteration"] for r in pieces] == [1, 2, 3, 4, 5]
    assert strip(pieces) == strip(straight)


# ---------------------------------------------------------------- damaged checkpoints
@pytest.fixture(scope="module")
def checkpoint_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    from discrl import PPO

    path = tmp_path_factory.mktemp("ckpt") / "latest.pt"
    model = PPO("Pendulum-v1", seed=0, n_steps=64, epochs=1, grad_steps=2, minibatch_size=16, eval_interval=0)
    model.learn(64)
    model.save(path, include_replay=True)
    model.close()
    return path.read_bytes()


def test_a_checkpoint_cut_short_anywhere_is_caught(checkpoint_bytes: bytes, tmp_path: Path) -> None:
    rng = random.Random(f"{SEED}-truncate")
    size = len(checkpoint_bytes)
    lengths = {0, 1, size - 1, size - 30, size - 70, size // 2, *(rng.randrange(size) for _ in range(25))}
    path = tmp_path / "cut.pt"
    for length in sorted(lengths):
        path.write_bytes(checkpoint_bytes[:length])
        with pytest.raises(CheckpointError):
            read_checkpoint(path)
            pytest.fail(f"cut at {length} of {size} bytes not caught (fault seed {SEED})")



def test_a_csv_cut_at_any_byte_gives_every_reader_the_whole_rows_before_the_cut(tmp_path: Path) -> None:
    """A run's CSV read while its writer is mid-row, or after a crash there: each reader (plots, tables,
    status, sweep, collect) takes exactly the rows whose line ended before the cut, never a number cut short."""
    from discrl.analysis.runs import read_eval
    from discrl.sweeps.sweep import steps_done
    from discrl.training.run_folder import RunPaths, last_step, read_rows

    lines = ["global_step,iteration,eval_return,episode_returns"] + [
        f"{2048 * i},{i},{-1.5 + 1000.25 * i},{' '.join(f'{r:.3f}' for r in (3.0 * i, 4.0 * i))}" for i in range(1, 5)]
    text = "\n".join(lines) + "\n"
    run = tmp_path / "run"
    run.mkdir()
    paths = RunPaths(run)
    for cut in range(len(text) + 1):
        for path in (paths.eval, paths.metrics):
            path.write_text(text[:cut])
        whole = sum(1 for k in range(1, len(lines)) if len("\n".join(lines[:k + 1])) + 1 <= cut)
        want = [2048 * i for i in range(1, whole + 1)]
        rows = read_rows(paths.eval, ("global_step", "eval_return"))
        assert [int(r["global_step"]) for r in rows] == want, cut
        assert read_eval(run)[0].tolist() == want and read_eval(run)[1].tolist() == [-1.5 + 1000.25 * i for i in
                                                                                    range(1, whole + 1)], cut
        assert last_step(paths.metrics) == steps_done(run) == (want[-1] if want else 0), cut
    assert read_rows(tmp_path / "missing.csv") == [] and last_step(tmp_path / "missing.csv") == 0
    paths.eval.write_text(lines[0] + "\n4096,2,,\n6144,3,nan,\n8192,4,12.5,x\n")
    assert [r["global_step"] for r in read_rows(paths.eval, ("eval_return",))] == ["8192"]  # empty and NaN left out
    paths.eval.write_text("\ufeff" + text)  # saved again by a spreadsheet
    assert last_step(paths.eval) == 8192


@pytest.mark.parametrize("content", ["", "iteration,global_st", "iteration,global_step,wall"])
def test_a_resume_over_an_empty_csv_or_a_header_cut_short_writes_the_header(content: str, tmp_path: Path) -> None:
    from discrl.training.run_folder import METRIC_COLUMNS, RunLogger, read_rows

    (tmp_path / "metrics.csv").write_text(content)
    logger = RunLogger(tmp_path, {"algo": "disc"}, tensorboard=False, resume_at=(0, 0))
    logger.log({"iteration": 1, "global_step": 2048, "wall_time": 1.5})
    logger.close()
    assert (tmp_path / "metrics.csv").read_text().startswith(",".join(METRIC_COLUMNS) + "\n")
    assert [r["global_step"] for r in read_rows(tmp_path / "metrics.csv", ("global_step",))] == ["2048"]


def test_a_checkpoint_with_a_flipped_byte_is_caught(checkpoint_bytes: bytes, tmp_path: Path) -> None:
    rng = random.Random(f"{SEED}-flip")
    size = len(checkpoint_bytes)
    positions = {0, size // 2, size - 1, size - 40, *(rng.randrange(size) for _ in range(40))}
    path = tmp_path / "flipped.pt"
    for position in sorted(positions):
        damaged = bytearray(checkpoint_bytes)
        damaged[position] ^= 1 << rng.randrange(8)
        path.write_bytes(bytes(damaged))
        with pytest.raises(CheckpointError):
            read_checkpoint(path)
            pytest.fail(f"flipped byte {position} of {size} not caught (fault seed {SEED})")


def test_a_damaged_checkpoint_is_named_with_what_is_wrong(checkpoint_bytes: bytes, tmp_path: Path) -> None:
    path = tmp_path / "latest.pt"
    damaged = bytearray(checkpoint_bytes)
    damaged[len(damaged) // 2] ^= 1
    path.write_bytes(bytes(damaged))
    with pytest.raises(CheckpointError) as caught:
        read_checkpoint(path)
    assert str(caught.value) == f"{path} is corrupt: its checksum does not match its contents"


def test_a_checksum_line_cut_short_is_named_so_after_a_checkpoint_or_alone(checkpoint_bytes: bytes,
                                                                          tmp_path: Path) -> None:
    from discrl.training.checkpoint import FOOTER

    path = tmp_path / "latest.pt"
    for content in (checkpoint_bytes[:-30], FOOTER + b"0123456789"):
        path.write_bytes(content)
        with pytest.raises(CheckpointError) as caught:
            read_checkpoint(path)
        assert str(caught.value) == f"{path} is corrupt: its checksum line is cut short"
    path.write_bytes(FOOTER + b"0" * 64 + b"\n")  # a whole checksum line, of no bytes: not theirs
    with pytest.raises(CheckpointError, match="its checksum does not match its contents"):
        read_checkpoint(path)


def test_the_checksum_covers_every_byte_asked_for_whatever_the_chunks_it_is_read_in(monkeypatch) -> None:  # noqa: ANN001
    """The checksum reads a chunk at a time; every length, a whole number of chunks or one byte more or less,
    and a file that ends before the length asked (one cut while it is read) give the digest of its bytes."""
    import hashlib
    import io

    import discrl.training.checkpoint as checkpoint

    data = bytes(range(256)) * 4
    for chunk in (1, 7, 64, 1 << 22):
        monkeypatch.setattr(checkpoint, "CHUNK", chunk)
        for length in {0, 1, 2, chunk - 1, chunk, chunk + 1, 2 * chunk + 1, 1023, 1024}:
            if 0 <= length <= len(data):
                assert checkpoint._sha256(io.BytesIO(data), length) == hashlib.sha256(data[:length]).hexdigest()
        assert checkpoint._sha256(io.BytesIO(data), len(data) + 5) == hashlib.sha256(data).hexdigest()


@settings(max_examples=60, deadline=None)
@given(data=st.binary(max_size=300), cut=st.integers(0, 300),
       ops=st.lists(st.tuples(st.sampled_from([0, 1, 2]), st.integers(-40, 340), st.integers(-1, 64)), max_size=12))
@example(data=bytes(range(200)), cut=100, ops=[(0, 95, 10), (0, 100, 10), (0, 150, 10), (0, 30, 64), (1, 10, -1)])
def test_the_window_that_torch_load_reads_through_is_the_bytes_before_the_checksum(
        data: bytes, cut: int, ops: list[tuple[int, int, int]]) -> None:
    """Seeks and reads through ``_Window`` (behind a small read buffer) are those of the payload's own bytes."""
    import io

    from discrl.training.checkpoint import _Window

    length = cut % (len(data) + 1)  # anywhere in the data, its end included
    window, payload = io.BufferedReader(_Window(io.BytesIO(data), length), 16), io.BytesIO(data[:length])
    for whence, offset, size in ops:
        if (0, payload.tell(), length)[whence] + offset < 0:  # a position before the start is refused
            with pytest.raises(ValueError):
                window.seek(offset, whence)
            continue
        assert window.seek(offset, whence) == payload.seek(offset, whence)
        assert window.read(size) == payload.read(size)
        assert window.tell() == payload.tell()


def test_the_window_refuses_a_seek_before_its_start_or_of_an_unknown_kind_in_words() -> None:
    import io

    from discrl.training.checkpoint import _Window

    window = _Window(io.BytesIO(b"0123456789"), 8)
    with pytest.raises(ValueError, match=r"^negative seek position -3$"):
        window.seek(-3)
    with pytest.raises(ValueError, match=r"^invalid whence \(3\)$"):
        window.seek(0, 3)
    assert window.tell() == 0


def test_a_disk_that_fails_while_reading_is_not_taken_for_a_damaged_checkpoint(
        checkpoint_bytes: bytes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import discrl.training.checkpoint as checkpoint

    path = tmp_path / "latest.pt"
    path.write_bytes(checkpoint_bytes)
    class FailingDisk:  # the file under torch.load's reads: it fails after the checksum was read whole
        def __init__(self, f) -> None:  # noqa: ANN001
            self.f, self.reads = f, 0

        def seek(self, *args: int) -> int:
            return self.f.seek(*args)

        def readinto(self, buffer) -> int:  # noqa: ANN001
            self.reads += 1
            if self.reads > 1:
                raise OSError(5, "Input/output error")
            return self.f.readinto(buffer)

    window_init = checkpoint._Window.__init__
    monkeypatch.setattr(checkpoint._Window, "__init__",
                        lambda self, f, length: window_init(self, FailingDisk(f), length))
    with pytest.raises(OSError, match="Input/output error") as raised:
        read_checkpoint(path)
    assert not isinstance(raised.value, CheckpointError)  # a resume does not skip a good latest.pt for it
    monkeypatch.undo()
    assert read_checkpoint(path)["num_timesteps"] == 64


def test_a_good_checkpoint_that_torch_cannot_load_is_not_skipped_for_an_older_one(
        checkpoint_bytes: bytes, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import discrl.training.checkpoint as checkpoint
    from discrl.training.checkpoint import first_good_checkpoint

    latest, previous = tmp_path / "latest.pt", tmp_path / "previous.pt"
    latest.write_bytes(checkpoint_bytes)
    previous.write_bytes(checkpoint_bytes)

    def out_of_memory(*args: object, **kwargs: object) -> None:
        raise RuntimeError("DefaultCPUAllocator: can't allocate memory")

    monkeypatch.setattr(checkpoint.torch, "load", out_of_memory)
    with pytest.raises(RuntimeError, match="can't allocate memory"):  # its checksum matched: not damage
        first_good_checkpoint([latest, previous])
    monkeypatch.undo()
    assert first_good_checkpoint([latest, previous])[0] == latest


def test_a_sweep_whose_checkpoint_read_fails_refuses_that_run_with_the_reason(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """A disk error while reading one run's checkpoint is that run's outcome (refused, the error named), not
    an exception that ends the sweep; the next sweep looks at the run again."""
    import discrl.sweeps.sweep as sweep

    run = tmp_path / "ppo_Hopper-v5_s0"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    (run / "checkpoints" / "latest.pt").write_bytes(b"x")

    def failing_disk(candidates: object, tensors: bool = True, trusted: bool = False) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(sweep, "first_good_checkpoint", failing_disk)
    outcome = sweep.next_command(sweep.Job("ppo", "Hopper-v5", 0, 4096, 4096, run), [], 1)
    assert isinstance(outcome, sweep.Outcome) and outcome.state == "refused"
    assert re.search(r"could not be read .OSError.*Input/output error", outcome.error)


@pytest.mark.skipif(not data_only.skip_data_loads(), reason="a torch that loads under skip_data")
def test_the_sweep_reads_a_checkpoint_s_counters_without_its_tensors_bytes(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """A sweep deciding whether to resume reads counters and settings; a replay buffer of gigabytes stays on
    the disk (the checksum still reads every byte, a chunk at a time, and still catches damage)."""
    import discrl.training.checkpoint as checkpoint

    path = tmp_path / "latest.pt"
    write_checkpoint({"num_timesteps": 4096, "replay": torch.ones(2_000_000)}, path)  # 8 MB of tensor
    # the probe asked anew of this torch (not its answer cached at this file's import): its yes decides the read
    monkeypatch.setattr(checkpoint, "skip_data_loads", data_only.skip_data_loads.__wrapped__)
    read_through_torch = []
    real = checkpoint._Window.readinto
    monkeypatch.setattr(checkpoint._Window, "readinto",
                        lambda self, buffer: read_through_torch.append(real(self, buffer)) or read_through_torch[-1])
    state = read_checkpoint(path, tensors=False)
    assert state["num_timesteps"] == 4096 and state["replay"].shape == (2_000_000,)
    assert sum(read_through_torch) < 2_000_000  # the zip directory and buffered reads, a quarter of the bytes
    read_through_torch.clear()
    assert torch.equal(read_checkpoint(path)["replay"], torch.ones(2_000_000)) and sum(read_through_torch) > 8_000_000
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="checksum"):
        read_checkpoint(path, tensors=False)


@pytest.mark.parametrize("torch_is", ["without skip_data", "2.5, whose skip_data cannot load"])
def test_on_a_torch_without_skip_data_a_read_without_tensors_reads_them_all(torch_is: str, tmp_path: Path,
                                                                            monkeypatch) -> None:  # noqa: ANN001
    """An older torch cannot leave a tensor's bytes unread: ``tensors=False`` then reads them as well."""
    import contextlib

    path = tmp_path / "latest.pt"
    write_checkpoint({"num_timesteps": 4096, "replay": torch.arange(6.0)}, path)
    # asked anew of the torch below (the cached answer is the real torch's)
    monkeypatch.setattr(checkpoint_module, "skip_data_loads", data_only.skip_data_loads.__wrapped__)
    if torch_is == "without skip_data":
        monkeypatch.delattr(torch.serialization, "skip_data", raising=False)
    else:  # torch 2.5 and 2.6: skip_data for saving; torch.load raises inside it

        @contextlib.contextmanager
        def saving_only():  # noqa: ANN202
            real_load = torch.load

            def refusing(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
                raise RuntimeError("`torch.load` called within a torch.serialization.skip_data context manager is "
                                   "not supported yet.")

            torch.load = refusing
            try:
                yield
            finally:
                torch.load = real_load

        monkeypatch.setattr(torch.serialization, "skip_data", saving_only)
    assert not checkpoint_module.skip_data_loads()
    state = read_checkpoint(path, tensors=False)
    assert state["num_timesteps"] == 4096 and torch.equal(state["replay"], torch.arange(6.0))


@pytest.mark.parametrize("refused", [False, True])
def test_on_macos_a_checkpoint_reaches_the_disk_with_f_fullfsync(refused: bool, tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """macOS's fsync leaves data in the drive's cache: F_FULLFSYNC there, fsync where a file system refuses it."""
    import types

    import discrl.training.checkpoint as checkpoint

    calls: list[str] = []

    def fake_fcntl(fd: int, command: int) -> int:
        os.fstat(fd)  # a descriptor open at the time
        calls.append("F_FULLFSYNC" if command == 51 else f"fcntl {command}")
        if refused:
            raise OSError("not supported")
        return 0

    monkeypatch.setattr(checkpoint, "fcntl", types.SimpleNamespace(F_FULLFSYNC=51, fcntl=fake_fcntl))
    monkeypatch.setattr(checkpoint.os, "fsync", lambda fd: calls.append("fsync"))
    write_checkpoint({"x": 1}, tmp_path / "latest.pt")
    assert calls[0] == "F_FULLFSYNC" and set(calls) <= {"F_FULLFSYNC", "fsync"} and ("fsync" in calls) == refused
    assert read_checkpoint(tmp_path / "latest.pt")["x"] == 1


def test_a_write_over_a_previous_that_is_the_same_file_leaves_no_temporary_link(tmp_path: Path) -> None:
    latest, previous = tmp_path / "latest.pt", tmp_path / "previous.pt"
    write_checkpoint({"num_timesteps": 1}, latest)
    os.link(latest, previous)  # as a crash between write_checkpoint's two renames leaves them
    write_checkpoint({"num_timesteps": 2}, latest, previous)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt", "previous.pt"]
    assert read_checkpoint(previous)["num_timesteps"] == 1 and read_checkpoint(latest)["num_timesteps"] == 2


def test_on_windows_a_rename_refused_while_a_reader_has_the_file_open_is_tried_again(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Tried again 0.25 s apart, 20 times in all (about five seconds), then the refusal goes up; elsewhere a
    refusal is not waited out."""
    import types

    import discrl.training.checkpoint as checkpoint

    refusals, waits = [], []

    def busy(times: int):  # noqa: ANN202
        def replace(src: Path, dst: Path) -> None:
            if len(refusals) < times:
                refusals.append(dst)
                raise PermissionError(13, "The process cannot access the file because it is being used")
            os.replace(src, dst)
        return replace

    monkeypatch.setattr(checkpoint, "time", types.SimpleNamespace(sleep=waits.append))
    for name, times in (("nt", 2), ("nt", 19), ("nt", 20), ("posix", 1)):
        tries = 20 if name == "nt" else 1
        refusals.clear()
        waits.clear()
        monkeypatch.setattr(checkpoint, "os", types.SimpleNamespace(name=name, replace=busy(times)))
        (tmp_path / "a").write_text(f"{name} {times}")
        if times < tries:
            checkpoint._replace(tmp_path / "a", tmp_path / "b")
            assert (tmp_path / "b").read_text() == f"{name} {times}" and not (tmp_path / "a").exists()
        else:
            with pytest.raises(PermissionError):
                checkpoint._replace(tmp_path / "a", tmp_path / "b")
            assert (tmp_path / "a").exists()
        assert len(refusals) == times and waits == [0.25] * min(times, tries - 1), (name, times)


def test_each_write_keeps_the_checkpoint_it_replaces_as_previous(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """In a folder made for it (its parents too); what is renamed into place was written as NAME.tmp, the
    files that a resume after a kill clears (``*.tmp``)."""
    import discrl.training.checkpoint as checkpoint

    folder = tmp_path / "run" / "checkpoints"
    latest, previous = folder / "latest.pt", folder / "previous.pt"
    renamed, real_replace = [], checkpoint._replace
    monkeypatch.setattr(checkpoint, "_replace",
                        lambda src, dst: (renamed.append((src.name, dst.name)), real_replace(src, dst))[1])
    for steps in (1, 2, 3):
        write_checkpoint({"num_timesteps": steps}, latest, previous)
    assert sorted(p.name for p in folder.iterdir()) == ["latest.pt", "previous.pt"]
    assert read_checkpoint(latest)["num_timesteps"] == 3 and read_checkpoint(previous)["num_timesteps"] == 2
    assert renamed == [("latest.pt.tmp", "latest.pt"), *[("previous.pt.tmp", "previous.pt"),
                                                         ("latest.pt.tmp", "latest.pt")] * 2]


def test_where_the_file_system_has_no_hard_links_previous_is_a_copy_on_the_disk(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import discrl.training.checkpoint as checkpoint

    latest, previous = tmp_path / "latest.pt", tmp_path / "previous.pt"
    write_checkpoint({"num_timesteps": 1, "notes": "x" * 1000}, latest)  # a size of its own

    def no_links(src: Path, dst: Path) -> None:
        raise OSError(1, "Operation not permitted")

    synced, real_sync = [], checkpoint._sync
    monkeypatch.setattr(checkpoint.os, "link", no_links)
    monkeypatch.setattr(checkpoint, "_sync", lambda fd: (synced.append(os.fstat(fd).st_size), real_sync(fd)))
    write_checkpoint({"num_timesteps": 2}, latest, previous)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt", "previous.pt"]
    assert read_checkpoint(previous)["num_timesteps"] == 1 and read_checkpoint(latest)["num_timesteps"] == 2
    assert previous.stat().st_ino != latest.stat().st_ino and previous.stat().st_nlink == 1
    assert previous.stat().st_size in synced  # the copy too reached the disk before it took the name


def test_a_write_that_fails_raises_its_own_error_and_leaves_the_old_checkpoints_alone(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A full disk before the new file exists, or a rename that fails after previous.pt's link was made:
    the error is the write's, latest.pt and previous.pt are the old ones, and no temporary file is left."""
    import discrl.training.checkpoint as checkpoint

    latest, previous = tmp_path / "latest.pt", tmp_path / "previous.pt"
    write_checkpoint({"num_timesteps": 1}, latest)
    write_checkpoint({"num_timesteps": 2}, latest, previous)

    def full_disk(path: Path, state: dict) -> None:
        raise OSError(28, "No space left on device")

    real_replace = checkpoint._replace

    def failing_rename_to_previous(src: Path, dst: Path) -> None:
        if dst == previous:
            raise OSError(5, "Input/output error")
        real_replace(src, dst)

    for patch, says in ((("_write_file", full_disk), "No space left"),
                        (("_replace", failing_rename_to_previous), "Input/output error")):
        with monkeypatch.context() as patched:
            patched.setattr(checkpoint, *patch)
            with pytest.raises(OSError, match=says):
                write_checkpoint({"num_timesteps": 3}, latest, previous)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt", "previous.pt"], says
        assert read_checkpoint(latest)["num_timesteps"] == 2 and read_checkpoint(previous)["num_timesteps"] == 1


def test_a_folder_that_cannot_be_synced_does_not_fail_the_write(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    """Not every file system syncs a folder (fsync of its descriptor fails there): the file itself is synced."""
    import stat

    import discrl.training.checkpoint as checkpoint

    real_fsync, refused = os.fsync, []

    def fsync(fd: int) -> None:
        if stat.S_ISDIR(os.fstat(fd).st_mode):
            refused.append(fd)
            raise OSError(22, "Invalid argument")
        real_fsync(fd)

    monkeypatch.setattr(checkpoint.os, "fsync", fsync)
    write_checkpoint({"num_timesteps": 1}, tmp_path / "latest.pt")
    assert refused and read_checkpoint(tmp_path / "latest.pt")["num_timesteps"] == 1


def test_resume_falls_back_to_the_previous_checkpoint_and_refuses_when_none_reads(
    uninterrupted: Path, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    shutil.copytree(uninterrupted, out)
    latest, previous = out / "checkpoints" / "latest.pt", out / "checkpoints" / "previous.pt"
    assert read_checkpoint(previous)["iteration"] == 4 and read_checkpoint(latest)["iteration"] == 6
    data = bytearray(latest.read_bytes())
    data[len(data) // 3] ^= 0xFF
    latest.write_bytes(bytes(data))
    done = _run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(out), "--no-progress",
                 "--stop-after", str(N_STEPS * ITERATIONS)])
    assert done.returncode == 0, done.stderr
    warnings = [line for line in done.stderr.splitlines() if "checksum" in line]
    assert len(warnings) == 1 and "resuming from" in warnings[0] and "previous.pt" in warnings[0]
    assert (out / "checkpoints" / "latest.pt.damaged").is_file()  # so the next save cannot keep it as previous.pt
    _assert_same_run(out, uninterrupted, "resumed from previous.pt")
    for path in (latest, previous):
        path.write_bytes(path.read_bytes()[:1000])
    refused = _run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(out), "--no-progress"])
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
    assert "latest.pt" in refused.stderr and "previous.pt" in refused.stderr


def test_a_newer_format_or_another_task_is_refused_in_one_line(
    uninterrupted: Path, tmp_path: Path, monkeypatch
) -> None:
    import json

    import discrl.training.checkpoint

    out = tmp_path / "run"
    shutil.copytree(uninterrupted, out)
    state = read_checkpoint(out / "checkpoints" / "latest.pt")
    with monkeypatch.context() as patch:  # as a later discrl would write it
        patch.setattr(discrl.training.checkpoint, "FORMAT_VERSION", 99)
        for name in ("latest.pt", "previous.pt"):
            write_checkpoint(state, out / "checkpoints" / name)
    with pytest.raises(CheckpointError, match="format 99; this discrl reads up to"):
        read_checkpoint(out / "checkpoints" / "latest.pt")
    refused = _run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(out), "--no-progress"])
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1 and "format 99" in refused.stderr
    other = tmp_path / "other"
    shutil.copytree(uninterrupted, other)
    config = json.loads((other / "config.json").read_text())
    (other / "config.json").write_text(json.dumps({**config, "env_id": "Walker2d-v5"}))
    refused = _run([sys.executable, "-m", "discrl.cli", "train", "--resume", str(other), "--no-progress"])
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
    assert "Hopper-v5" in refused.stderr and "Walker2d-v5" in refused.stderr


def test_a_format_1_checkpoint_from_commit_a590bfd_loads_and_says_it_cannot_resume_exactly(tmp_path: Path) -> None:
    from discrl import Trainer

    source = Path(__file__).parent / "data" / "checkpoint_v1_a590bfd.pt"
    model = Trainer.load(source, trusted=True)  # its parts are pickles (tests/test_opening_files.py)
    assert model.settings.algo == "disc" and model.iteration == 2 and len(model.store) == 2
    with pytest.warns(RuntimeWarning, match="not bit-identical"):
        model.learn(model.settings.n_steps, reset_num_timesteps=False)
    assert model.iteration == 3
    model.close()


# ---------------------------------------------------------------- faults inside a run
def _register_faulty(kind: str, at: int) -> str:
    import gymnasium as gym

    class Faulty(gym.Wrapper):
        def __init__(self, env: gym.Env) -> None:
            super().__init__(env)
            self.steps = 0

        def step(self, action):  # noqa: ANN001, ANN201
            self.steps += 1
            obs, reward, terminated, truncated, info = self.env.step(action)
            if self.steps == at and kind == "raise":
                raise RuntimeError("the simulator lost its licence")
            if self.steps == at and kind == "nan":
                obs = np.array(obs)
                obs[2] = np.nan
            return obs, reward, terminated, truncated, info

    env_id = f"discrl-test/Faulty{kind.title()}{at}-v0"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=lambda **kw: Faulty(gym.make("Pendulum-v1", **kw)), max_episode_steps=200)
    return env_id


@pytest.mark.parametrize("kind,says", [("raise", "RuntimeError: the simulator lost its licence"),
                                       ("nan", "non-finite observation nan at step 44 of the batch, environment 0, "
                                               "dimension 2")])
def test_an_environment_fault_ends_the_run_with_the_error_written_and_the_checkpoint_intact(
    kind: str, says: str, tmp_path: Path, capsys
) -> None:
    from discrl import Trainer
    from discrl.cli import main

    env_id = _register_faulty(kind, at=64 * 2 + 44)  # iteration 3, step 43 (from 0); its observation is step 44's
    out = tmp_path / "run"
    args = ["train", "--algo", "ppo", "--env", env_id, "--timesteps", "320", "--out", str(out), "--no-progress"]
    tiny = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_interval=0", "checkpoint_interval=1"]
    capsys.readouterr()
    assert main([*args, *(x for item in tiny for x in ("--set", item))]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "iteration 3" in err[0] and says in err[0], err
    assert "iteration 3" in (out / "error.txt").read_text() and "Traceback" in (out / "error.txt").read_text()
    assert [r["iteration"] for r in _rows(out / "metrics.csv")] == ["1", "2"]
    good = Trainer.load(out / "checkpoints" / "latest.pt")
    assert good.iteration == 2
    good.close()


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Ant-v5", "Humanoid-v5",
                                    "HumanoidStandup-v5"])
def test_an_environment_state_continues_bit_identical_on_every_paper_mujoco_task(env_id: str) -> None:
    """env_state in one environment, restore_env_state in a fresh one: the same observations, rewards and
    episode ends after it, across resets (the RNG) and time limits (the wrappers' counters)."""
    import gymnasium as gym

    from discrl.training.env_state import env_state, restore_env_state

    def run(env: gym.Env, actions: np.ndarray) -> list:
        out = []
        for a in actions:
            obs, reward, terminated, truncated, _ = env.step(a)
            out.append((obs.tobytes(), reward, terminated, truncated))
            if terminated or truncated:
                env.reset()
        return out

    env = gym.make(env_id, max_episode_steps=60)  # a short limit, so truncations come after the snapshot too
    env.reset(seed=1)
    actions = np.random.default_rng(0).uniform(-0.4, 0.4, (250, env.action_space.shape[0])).astype(np.float32)
    run(env, actions[:130])
    state = env_state(env)
    expected = run(env, actions[130:])
    fresh = gym.make(env_id, max_episode_steps=60)
    fresh.reset(seed=99)
    restore_env_state(fresh, state)
    assert run(fresh, actions[130:]) == expected
    assert sum(t or u for _, _, t, u in expected) >= 1  # the stretch crossed an episode's end
    env.close()
    fresh.close()


def test_loading_a_run_folder_whose_latest_checkpoint_is_damaged_says_so_and_uses_the_other(tmp_path: Path) -> None:
    from discrl import PPO, Trainer

    run = tmp_path / "run"
    model = PPO("Pendulum-v1", seed=0, n_steps=64, epochs=1, grad_steps=2, minibatch_size=16, eval_interval=0,
                eval_async=False, run_dir=run)
    model.learn(128)
    model.close()
    latest, final = run / "checkpoints" / "latest.pt", run / "checkpoints" / "final.pt"
    assert latest.is_file() and final.is_file()
    import warnings

    from discrl.training.checkpoint import newest_checkpoint
    from discrl.training.run_folder import RunPaths

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a file that is not there (no previous.pt yet) is no news
        assert newest_checkpoint(RunPaths(run).resumable)[0] == latest
    data = bytearray(latest.read_bytes())
    data[len(data) // 2] ^= 0xFF
    latest.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match=r"latest\.pt.*; using .*final\.pt"):
        loaded = Trainer.load(run)
    assert loaded.num_timesteps == 128
    loaded.close()
    shown = _run([sys.executable, "-m", "discrl.cli", "eval", str(run), "--episodes", "1"])
    assert shown.returncode == 0, shown.stderr
    assert sum("latest.pt" in line and "final.pt" in line for line in shown.stderr.splitlines()) == 1
