"""Opening a file runs no code: every way discrl opens a checkpoint refuses a crafted pickle in one line.

A checkpoint travels (a cluster's storage, a paper's artefacts, a model somebody sends), so a file
that holds a pickle whose ``__reduce__`` calls ``os.system`` must not run it: not as a plain file,
not with a valid checksum footer (the footer is a checksum, not a signature), not inside a run
folder, not claiming the newest format. Checkpoints of formats before 4 held pickles of their own
(MuJoCo's MjData, SB3's model), so they open only with ``--trust`` (``trusted=True``), and then
go on bit-identical to a run never interrupted.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from discrl.training.checkpoint import FOOTER, FORMAT_VERSION, UntrustedCheckpoint, read_checkpoint

DATA = Path(__file__).parent / "data"
OLD_RUN = DATA / "run_v3_586b735"  # a DISC run on Hopper-v5 stopped at step 128 of 256 by discrl's commit 586b735
OLD_SETTINGS = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_episodes=1", "eval_max_steps=100",
                "checkpoint_interval=1", "eval_async=false"]
CLOCK = {"wall_time", "steps_per_second", "time_sample", "time_prepare", "time_update", "time_eval",
         "time_eval_wait"}


class Payload:
    """What an attacker pickles: unpickling it runs a shell command."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):  # noqa: ANN204
        return (os.system, (f"touch {self.marker}",))


def _with_footer(payload: bytes) -> bytes:
    return payload + FOOTER + hashlib.sha256(payload).hexdigest().encode() + b"\n"


def _crafted(kind: str, marker: Path) -> bytes:
    """A crafted checkpoint's bytes: ``plain`` (format 1, no footer), ``footer`` (format 3 with a valid checksum),
    ``newest`` (the current format, with a footer and every key a model has)."""
    buffer = io.BytesIO()
    if kind == "plain":
        torch.save({"format_version": 1, "x": Payload(marker)}, buffer)
        return buffer.getvalue()
    version = 3 if kind == "footer" else FORMAT_VERSION
    torch.save({"format_version": version, "algo": "disc", "env_id": "Hopper-v5", "settings": {},
                "num_timesteps": 0, "target_timesteps": 1, "x": Payload(marker)}, buffer)
    return _with_footer(buffer.getvalue())


def _run_folder(where: Path, checkpoint: bytes) -> Path:
    run = where / "disc_Hopper-v5_s0"
    (run / "checkpoints").mkdir(parents=True)
    shutil.copyfile(OLD_RUN / "config.json", run / "config.json")
    shutil.copyfile(OLD_RUN / "metrics.csv", run / "metrics.csv")
    (run / "checkpoints" / "latest.pt").write_bytes(checkpoint)
    return run


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "discrl.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


def _rows(path: Path) -> list[dict[str, str]]:
    import csv

    with path.open() as f:
        return [{k: v for k, v in row.items() if k not in CLOCK} for row in csv.DictReader(f)]


@pytest.mark.parametrize("kind", ["plain", "footer", "newest"])
def test_a_crafted_pickle_runs_nothing_and_each_command_refuses_it_in_one_line(kind: str, tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    file = tmp_path / "model.pt"
    file.write_bytes(_crafted(kind, marker))
    run = _run_folder(tmp_path / "sweep", _crafted(kind, marker))
    commands = {
        "eval FILE": ["eval", str(file)],
        "eval RUN": ["eval", str(run)],
        "train --resume": ["train", "--resume", str(run), "--no-progress"],
        "pack": ["pack", str(run), str(tmp_path / "packed")],
    }
    for name, args in commands.items():
        done = _cli(*args, cwd=tmp_path)
        lines = done.stderr.strip().splitlines()
        assert done.returncode == 2, (name, done.stderr)
        assert len(lines) == 1 and "Traceback" not in done.stderr, (name, done.stderr)
        assert "--trust" in lines[0] and ("model.pt" in lines[0] or "latest.pt" in lines[0]), (name, lines)
        assert not marker.exists(), f"{name} ran the payload"
    # the sweep's schedule check opens the run's checkpoint before it starts a process: the run is refused
    sweep = _cli("sweep", "--algo", "disc", "--env", "Hopper-v5", "--timesteps", "256", "--out",
                 str(tmp_path / "sweep"), *(x for s in OLD_SETTINGS for x in ("--set", s)), cwd=tmp_path)
    refusal = [line for line in sweep.stdout.splitlines() if line.startswith("REFUSED")]
    assert sweep.returncode != 0 and len(refusal) == 1 and "--trust" in refusal[0], sweep.stdout
    assert "Traceback" not in sweep.stderr and not marker.exists()
    assert not (tmp_path / "packed").exists()


@pytest.mark.parametrize("kind", ["plain", "footer", "newest"])
def test_the_python_api_refuses_a_crafted_pickle_without_running_it(kind: str, tmp_path: Path) -> None:
    from discrl import DISC, Trainer
    from discrl.peers import PeerTrainer
    from discrl.training.checkpoint import CheckpointError

    marker = tmp_path / "ran"
    file = tmp_path / "model.pt"
    file.write_bytes(_crafted(kind, marker))
    run = _run_folder(tmp_path, _crafted(kind, marker))
    for load in (Trainer.load, DISC.load, PeerTrainer.load):
        for path in (file, run):
            with pytest.raises(CheckpointError, match="--trust"):
                load(path)
    with pytest.raises(UntrustedCheckpoint):
        read_checkpoint(file, tensors=False)
    assert not marker.exists()


def test_a_checkpoint_of_the_current_format_opens_without_trust_and_holds_only_data(tmp_path: Path) -> None:
    """What a run writes now loads with ``torch.load(weights_only=True)``: tensors, arrays, numbers, text."""
    run = tmp_path / "run"
    done = _cli("train", "--algo", "disc", "--env", "Hopper-v5", "--seed", "4", "--timesteps", "128", "--threads", "1",
                "--no-progress", "--out", str(run), *(x for s in OLD_SETTINGS for x in ("--set", s)), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    state = read_checkpoint(run / "checkpoints" / "latest.pt")
    assert state["format_version"] == FORMAT_VERSION == 5
    mjdata = state["rollout"]["envs"][0]["mjdata"]
    assert set(mjdata) == {"physics", "arrays", "flags"} and "xipos" in mjdata["arrays"]
    if hasattr(torch.serialization, "get_unsafe_globals_in_checkpoint"):  # torch 2.6+
        body = (run / "checkpoints" / "latest.pt").read_bytes()
        unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(io.BytesIO(body[: body.rindex(FOOTER)]))
        arrays = {f"numpy.{core}.multiarray.{name}" for core in ("core", "_core")
                  for name in ("_reconstruct", "scalar")}
        assert set(unsafe) <= {"numpy.ndarray", "numpy.dtype", "builtins.bytes", *arrays} | {
            n for n in unsafe if n.startswith("numpy.dtypes.")}


def test_an_older_format_needs_trust_then_resumes_bit_identical_and_packs_into_the_current_one(
    tmp_path: Path,
) -> None:
    uninterrupted = tmp_path / "uninterrupted"
    done = _cli("train", "--algo", "disc", "--env", "Hopper-v5", "--seed", "4", "--timesteps", "256", "--threads",
                "1", "--no-progress", "--out", str(uninterrupted), *(x for s in OLD_SETTINGS for x in ("--set", s)),
                cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    old = tmp_path / "old"
    shutil.copytree(OLD_RUN, old)
    refused = _cli("train", "--resume", str(old), "--no-progress", cwd=tmp_path)
    assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1
    assert "format 3" in refused.stderr and "--trust" in refused.stderr
    packed = tmp_path / "packed"
    assert _cli("pack", str(old), str(packed), cwd=tmp_path).returncode == 2  # without --trust: refused too
    assert not packed.exists()
    done = _cli("pack", "--trust", str(old), str(packed), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert read_checkpoint(packed / "checkpoints" / "latest.pt")["format_version"] == FORMAT_VERSION
    for folder, flags in ((old, ["--trust"]), (packed, [])):  # the old file trusted; its packed copy as it is
        done = _cli("train", "--resume", str(folder), "--stop-after", "256", "--no-progress", *flags, cwd=tmp_path)
        assert done.returncode == 0, done.stderr
        for name in ("metrics.csv", "eval.csv"):
            assert _rows(folder / name) == _rows(uninterrupted / name), (folder.name, name)
    assert json.loads((old / "config.json").read_text())["algo"] == "disc"


def test_a_format_1_file_loads_when_trusted_only(tmp_path: Path) -> None:
    from discrl import Trainer

    source = DATA / "checkpoint_v1_a590bfd.pt"
    with pytest.raises(UntrustedCheckpoint, match="format 1"):
        Trainer.load(source)
    model = Trainer.load(source, trusted=True)
    assert model.settings.algo == "disc" and model.iteration == 2
    model.close()


def test_reads_in_threads_at_once_all_see_numpy_allowed(tmp_path: Path) -> None:
    """A sweep reads its runs' checkpoints in threads: torch's allow-list is the process's, so one read
    leaving its ``safe_globals`` must not take NumPy off another's list in the middle of its read."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np

    from discrl.training.checkpoint import write_checkpoint

    path = tmp_path / "latest.pt"
    write_checkpoint({"arrays": [np.arange(1000.0) + i for i in range(200)]}, path)
    with ThreadPoolExecutor(8) as pool:
        states = list(pool.map(lambda _: read_checkpoint(path, trusted=False), range(64)))
    assert all(float(s["arrays"][199][0]) == 199.0 for s in states)


@pytest.mark.parametrize("core", ["gone", "a stub"])
def test_arrays_load_on_a_numpy_without_numpy_core_under_its_new_name(core: str, tmp_path: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """NumPy before 2 has ``numpy.core`` (2 renamed it ``numpy._core``; 1.26 has a ``numpy._core`` whose
    ``multiarray`` is no attribute until imported): the allowed functions are those NumPy's pickles name."""
    import types
    import warnings

    import numpy as np

    from discrl.training.checkpoint import write_checkpoint

    path = tmp_path / "latest.pt"
    write_checkpoint({"returns": np.arange(5.0), "best": np.float32(2.5)}, path)
    if core == "gone":
        monkeypatch.delattr(np, "_core")
    else:
        monkeypatch.setattr(np, "_core", types.ModuleType("numpy._core"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # NumPy 2's numpy.core says it was renamed
        state = read_checkpoint(path)
    assert state["returns"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0] and state["best"] == np.float32(2.5)


def test_a_checkpoint_written_under_the_other_numpy_opens_without_trust() -> None:
    """NumPy 2 renamed ``numpy.core`` ``numpy._core``, and its array pickles name the new module: a file written
    under NumPy 1.26 (tests/data/checkpoint_numpy1.pt) opens under NumPy 2 as data, and the other way round
    (tests/data/checkpoint_v1_a590bfd.pt, written under NumPy 2, reaches its format check under NumPy 1.26:
    ``make test-oldest``)."""
    import numpy as np

    state = read_checkpoint(DATA / "checkpoint_numpy1.pt")
    assert state["returns"].tolist() == [0.0, 1.0, 2.0] and state["best"] == np.float32(2.5)
    assert state["rng"]["bit_generator"] == "PCG64"
    with pytest.raises(UntrustedCheckpoint, match="has checkpoint format 1, whose parts are Python pickles"):
        read_checkpoint(DATA / "checkpoint_v1_a590bfd.pt")


# ---------------------------------------------------------------- which checkpoint a resume, a load and a sweep use


def _old_format(path: Path, version: int, **state) -> Path:  # noqa: ANN003
    buffer = io.BytesIO()
    torch.save({"format_version": version, **state}, buffer)
    path.write_bytes(buffer.getvalue() if version == 1 else _with_footer(buffer.getvalue()))
    return path


def test_older_formats_are_migrated_step_by_step_to_the_current_one_when_trusted(tmp_path: Path) -> None:
    v1 = read_checkpoint(_old_format(tmp_path / "v1.pt", 1, num_timesteps=5, rollout={"envs": []}), trusted=True)
    assert v1["format_version"] == FORMAT_VERSION
    assert v1["rollout"] is None  # no environments' state, and the reason a resume gives for fresh episodes:
    assert v1["rollout_note"] == ("it was written by a discrl before checkpoint format 2, without the environments' "
                                  "state")
    assert v1["sampling_log"] is None and v1["num_timesteps"] == 5
    v2 = read_checkpoint(_old_format(tmp_path / "v2.pt", 2, rollout=None, sampling_log={"kept": [1, 2]}),
                         trusted=True)
    assert v2["format_version"] == FORMAT_VERSION
    assert v2["sampling_log"] == {"kept": [1, 2]} and "rollout_note" not in v2  # the log ff23b79 wrote is kept
    v3 = read_checkpoint(_old_format(tmp_path / "v3.pt", 3, rollout={"envs": [], "other": 1}), trusted=True)
    assert v3["rollout"] == {"envs": [], "other": 1}
    v2_without_log = read_checkpoint(_old_format(tmp_path / "v2b.pt", 2, rollout=None), trusted=True)
    assert "sampling_log" in v2_without_log and v2_without_log["sampling_log"] is None


def test_first_good_checkpoint_passes_over_missing_and_damaged_files_and_says_why(tmp_path: Path) -> None:
    from discrl.training.checkpoint import CheckpointError, first_good_checkpoint, write_checkpoint

    damaged, good, older = tmp_path / "latest.pt", tmp_path / "previous.pt", tmp_path / "older.pt"
    write_checkpoint({"num_timesteps": 20}, damaged)
    damaged.write_bytes(damaged.read_bytes()[:-70])  # cut short
    write_checkpoint({"num_timesteps": 10}, good)
    write_checkpoint({"num_timesteps": 5}, older)
    path, state, skipped = first_good_checkpoint([tmp_path / "missing.pt", damaged, good, older])
    assert (path, state["num_timesteps"]) == (good, 10)
    assert len(skipped) == 1 and str(damaged) in skipped[0]  # the missing one is no news
    with pytest.raises(CheckpointError) as refused:
        first_good_checkpoint([damaged, tmp_path / "missing.pt"])
    message = str(refused.value)
    assert message.startswith(f"no readable checkpoint among {damaged}, {tmp_path / 'missing.pt'}: {damaged} ")
    with pytest.raises(CheckpointError) as none_there:
        first_good_checkpoint([tmp_path / "missing.pt"])
    assert str(none_there.value) == f"no readable checkpoint among {tmp_path / 'missing.pt'}"
    older.write_bytes(b"not a checkpoint")
    reasons = []
    for path in (damaged, older):
        with pytest.raises(CheckpointError) as why:
            read_checkpoint(path)
        reasons.append(str(why.value))
    with pytest.raises(CheckpointError) as both:
        first_good_checkpoint([damaged, older])
    assert str(both.value) == f"no readable checkpoint among {damaged}, {older}: {reasons[0]}; {reasons[1]}"


def test_first_good_checkpoint_reads_the_tensors_unless_told_not_to(tmp_path: Path) -> None:
    from discrl.training.checkpoint import first_good_checkpoint, write_checkpoint

    path = tmp_path / "latest.pt"
    write_checkpoint({"num_timesteps": 10, "weights": torch.arange(1.0, 65.0)}, path)
    assert torch.equal(first_good_checkpoint([path])[1]["weights"], torch.arange(1.0, 65.0))
    assert first_good_checkpoint([path], tensors=False)[1]["weights"].shape == (64,)  # its values left unread


def test_first_good_and_newest_checkpoint_stop_at_a_file_that_needs_trust_instead_of_passing_over_it(
        tmp_path: Path) -> None:
    from discrl.training.checkpoint import first_good_checkpoint, newest_checkpoint, write_checkpoint

    untrusted = _old_format(tmp_path / "latest.pt", 3, num_timesteps=20, rollout=None)
    good = tmp_path / "previous.pt"
    write_checkpoint({"num_timesteps": 10}, good)
    with pytest.raises(UntrustedCheckpoint):
        first_good_checkpoint([untrusted, good])
    with pytest.raises(UntrustedCheckpoint):
        newest_checkpoint([good, untrusted])
    assert first_good_checkpoint([untrusted, good], trusted=True)[0] == untrusted
    assert newest_checkpoint([good, untrusted], trusted=True)[0] == untrusted


def test_newest_checkpoint_takes_the_longest_trained_in_any_order_and_warns_of_each_damaged_file(
        tmp_path: Path) -> None:
    import warnings

    from discrl.training.checkpoint import CheckpointError, newest_checkpoint, write_checkpoint

    a, b, c, damaged = (tmp_path / n for n in ("a.pt", "b.pt", "c.pt", "damaged.pt"))
    for path, steps in ((a, 10), (b, 30), (c, 20)):
        write_checkpoint({"num_timesteps": steps}, path)
    write_checkpoint({"num_timesteps": 40}, damaged)
    damaged.write_bytes(damaged.read_bytes()[:200])  # cut short
    for order in ([a, b, c], [c, b, a], [b, a, c]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a missing file is no news
            path, state = newest_checkpoint([*order, tmp_path / "missing.pt"])
        assert (path, state["num_timesteps"]) == (b, 30)
    write_checkpoint({"num_timesteps": 30}, c)  # a tie: the first of them
    assert newest_checkpoint([a, b, c])[0] == b
    with pytest.warns(UserWarning) as said:
        assert newest_checkpoint([damaged, a, tmp_path / "missing.pt"])[0] == a
    assert len(said) == 1 and str(damaged) in str(said[0].message) and str(said[0].message).endswith(f"; using {a}")
    assert not said[0].filename.endswith("checkpoint.py")  # said where the caller asked, not inside checkpoint.py
    with pytest.raises(CheckpointError) as why:
        read_checkpoint(damaged)
    with pytest.raises(CheckpointError) as none:
        newest_checkpoint([damaged, tmp_path / "missing.pt"])
    assert str(none.value) == f"{why.value}; no checkpoint at {tmp_path / 'missing.pt'}"
    with pytest.raises(CheckpointError, match="^no checkpoint given$"):
        newest_checkpoint([])


def test_a_file_of_random_bytes_is_damaged_not_untrusted_and_the_previous_checkpoint_is_used(tmp_path: Path) -> None:
    """A file without a checksum that is no pickle at all asks for no object: it is damaged (the fallback to
    previous.pt goes on), not refused for trust."""
    from discrl.training.checkpoint import CheckpointError, first_good_checkpoint, newest_checkpoint, write_checkpoint

    garbage, good = tmp_path / "latest.pt", tmp_path / "previous.pt"
    garbage.write_bytes(os.urandom(4096))
    write_checkpoint({"format": FORMAT_VERSION, "num_timesteps": 10}, good)
    with pytest.raises(CheckpointError) as damaged:
        read_checkpoint(garbage)
    assert not isinstance(damaged.value, UntrustedCheckpoint)
    assert re.fullmatch(rf"{re.escape(str(garbage))} cannot be read as a checkpoint \(\w+Error: .*\)",
                        str(damaged.value), re.DOTALL)  # what torch.load raised on it, and why
    found, state, skipped = first_good_checkpoint([garbage, good])
    assert (found, state["num_timesteps"]) == (good, 10) and len(skipped) == 1 and str(garbage) in skipped[0]
    with pytest.warns(UserWarning, match="using"):
        assert newest_checkpoint([garbage, good])[0] == good


# ---------------------------------------------------------------- what a file may hold, and what its refusals say


def _tagged_for_a_gpu(state: dict) -> bytes:
    """``torch.save`` of ``state`` as a machine with a GPU writes it: every tensor's storage tagged ``cuda:0``."""
    registry = list(torch.serialization._package_registry)
    torch.serialization._package_registry.insert(0, (0, lambda storage: "cuda:0", lambda storage, location: None))
    try:
        buffer = io.BytesIO()
        torch.save(state, buffer)
    finally:
        torch.serialization._package_registry[:] = registry
    assert b"cuda:0" in buffer.getvalue()
    return _with_footer(buffer.getvalue())


def test_a_checkpoint_written_on_a_gpu_opens_on_the_cpu(tmp_path: Path) -> None:
    path = tmp_path / "latest.pt"
    path.write_bytes(_tagged_for_a_gpu({"format_version": FORMAT_VERSION, "weights": torch.arange(3.0)}))
    weights = read_checkpoint(path)["weights"]
    assert weights.device == torch.device("cpu") and torch.equal(weights, torch.arange(3.0))


def test_a_file_with_python_objects_is_refused_in_words_and_loads_whole_when_trusted(tmp_path: Path) -> None:
    """A file of another program, or of formats 1-3 whose parts are pickles: refused naming the file and what
    it holds; trusted, read again with pickle, its objects and its tensors (onto the CPU) both there."""
    from fractions import Fraction

    path = tmp_path / "model.pt"
    path.write_bytes(_tagged_for_a_gpu({"format_version": FORMAT_VERSION, "ratio": Fraction(1, 3),
                                        "weights": torch.arange(3.0)}))
    with pytest.raises(UntrustedCheckpoint) as refused:
        read_checkpoint(path)
    assert str(refused.value).startswith(f"{path} holds Python objects beyond data (tensors, arrays, numbers, "
                                         f"text), which can run code when opened")
    state = read_checkpoint(path, trusted=True)
    assert state["ratio"] == Fraction(1, 3)
    assert state["weights"].device == torch.device("cpu") and torch.equal(state["weights"], torch.arange(3.0))
    old = _old_format(tmp_path / "v3.pt", 3, rollout=None)
    with pytest.raises(UntrustedCheckpoint) as refused:
        read_checkpoint(old)
    assert str(refused.value).startswith(f"{old} has checkpoint format 3, whose parts are Python pickles")


def test_a_crafted_pickle_is_refused_even_where_the_environment_tells_torch_to_load_pickles(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD=1`` turns off torch's ``weights_only`` wherever a call does not ask
    for it by name; discrl asks for it by name."""
    monkeypatch.setenv("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    marker = tmp_path / "ran"
    file = tmp_path / "model.pt"
    file.write_bytes(_crafted("newest", marker))
    with pytest.raises(UntrustedCheckpoint):
        read_checkpoint(file)
    assert not marker.exists()


@pytest.mark.parametrize("message,refusal", [
    ("Weights only load failed. WeightsUnpickler error: Unsupported global: GLOBAL fractions.Fraction", True),
    ("Re-running `torch.load` with `weights_only` set to `False` will likely succeed. GLOBAL fractions.Fraction",
     True),
    ("could not find GLOBAL fractions.Fraction", False)])
def test_only_torch_s_weights_only_refusal_in_either_wording_is_a_question_of_trust(
        message: str, refusal: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """torch words its refusal of an object differently across versions; any other unpickling error is the
    file's, and no trust reads it with pickle's full powers."""
    import pickle

    import discrl.training.checkpoint as checkpoint

    path = tmp_path / "latest.pt"
    checkpoint.write_checkpoint({"num_timesteps": 7}, path)

    def load(stream: object, map_location: str, weights_only: bool) -> dict:
        if weights_only:
            raise pickle.UnpicklingError(message)
        return {"format_version": FORMAT_VERSION, "num_timesteps": 7}

    monkeypatch.setattr(checkpoint.torch, "load", load)
    if refusal:
        with pytest.raises(UntrustedCheckpoint):
            read_checkpoint(path)
        assert read_checkpoint(path, trusted=True)["num_timesteps"] == 7
    else:
        for trusted in (False, True):
            with pytest.raises(pickle.UnpicklingError, match="could not find"):  # its checksum matched: as it is
                read_checkpoint(path, trusted=trusted)


def test_a_format_3_file_s_simulators_are_migrated_to_arrays_when_trusted(tmp_path: Path) -> None:
    """Format 3 kept each MuJoCo simulator as a pickled ``MjData``; format 4 as its state in arrays."""
    import pickle

    import mujoco
    import numpy as np

    from discrl.training.env_state import mjdata_state

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><freejoint/><geom size='0.1'/></body>"
                                           "</worldbody></mujoco>")
    data = mujoco.MjData(model)
    for _ in range(5):
        mujoco.mj_step(model, data)
    converted = {"physics": np.zeros(3)}  # an environment already in arrays is left as it is
    rollout = {"envs": [{"mjdata": pickle.dumps(data), "seed": 1}, {"mjdata": converted, "seed": 2}], "steps": 9}
    state = read_checkpoint(_old_format(tmp_path / "v3.pt", 3, rollout=rollout), trusted=True)
    assert state["format_version"] == FORMAT_VERSION and state["rollout"]["steps"] == 9
    first, second = state["rollout"]["envs"]
    want = mjdata_state(model, data)
    assert first["seed"] == 1 and set(first["mjdata"]) == {"physics", "arrays", "flags"}
    assert np.array_equal(first["mjdata"]["physics"], want["physics"])
    assert np.array_equal(first["mjdata"]["arrays"]["qpos"], data.qpos)
    assert second["seed"] == 2 and np.array_equal(second["mjdata"]["physics"], converted["physics"])


def _torch_file(state: object, footer: bool) -> bytes:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return _with_footer(buffer.getvalue()) if footer else buffer.getvalue()


@pytest.mark.parametrize("footer", [False, True])
def test_a_torch_file_that_is_no_discrl_checkpoint_or_of_a_format_it_cannot_read_is_refused_in_words(
        footer: bool, tmp_path: Path) -> None:
    from discrl.training.checkpoint import CheckpointError

    path = tmp_path / "latest.pt"
    for state in ([1, 2], {"num_timesteps": 5}, {"format_version": "4"}):
        path.write_bytes(_torch_file(state, footer))
        with pytest.raises(CheckpointError) as refused:
            read_checkpoint(path, trusted=True)
        assert str(refused.value) == f"{path} is not a discrl checkpoint (no format version)"
    path.write_bytes(_torch_file({"format_version": 0}, footer))
    with pytest.raises(CheckpointError) as refused:
        read_checkpoint(path, trusted=True)
    assert str(refused.value) == f"{path} has no valid checkpoint format (0)"
    path.write_bytes(_torch_file({"format_version": FORMAT_VERSION + 1}, footer))
    with pytest.raises(CheckpointError) as refused:
        read_checkpoint(path, trusted=True)
    assert str(refused.value) == (f"{path} has checkpoint format {FORMAT_VERSION + 1}; this discrl reads up to "
                                  f"{FORMAT_VERSION}: upgrade discrl")


def test_a_file_of_format_2_on_without_its_checksum_is_corrupt_even_when_trusted(tmp_path: Path) -> None:
    """Format 1 had no checksum; from format 2 on a file without one was cut short (or edited)."""
    from discrl.training.checkpoint import CheckpointError

    path = tmp_path / "latest.pt"
    for version in range(2, FORMAT_VERSION + 1):
        path.write_bytes(_torch_file({"format_version": version, "rollout": None}, footer=False))
        with pytest.raises(CheckpointError) as refused:
            read_checkpoint(path, trusted=True)
        assert str(refused.value) == f"{path} is corrupt: format {version} without its checksum (cut short?)"
    path.write_bytes(_torch_file({"format_version": 1, "rollout": None}, footer=False))
    assert read_checkpoint(path, trusted=True)["format_version"] == FORMAT_VERSION
