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
    assert state["format_version"] == FORMAT_VERSION == 4
    mjdata = state["rollout"]["envs"][0]["mjdata"]
    assert set(mjdata) == {"physics", "arrays", "flags"} and "xipos" in mjdata["arrays"]
    body = (run / "checkpoints" / "latest.pt").read_bytes()
    unsafe = torch.serialization.get_unsafe_globals_in_checkpoint(io.BytesIO(body[: body.rindex(FOOTER)]))
    assert set(unsafe) <= {"numpy.ndarray", "numpy.dtype", "numpy._core.multiarray._reconstruct", "builtins.bytes",
                           "numpy._core.multiarray.scalar"} | {n for n in unsafe if n.startswith("numpy.dtypes.")}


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


# ---------------------------------------------------------------- which checkpoint a resume, a load and a sweep use


def _old_format(path: Path, version: int, **state) -> Path:  # noqa: ANN003
    buffer = io.BytesIO()
    torch.save({"format_version": version, **state}, buffer)
    path.write_bytes(buffer.getvalue() if version == 1 else _with_footer(buffer.getvalue()))
    return path


def test_older_formats_are_migrated_step_by_step_to_the_current_one_when_trusted(tmp_path: Path) -> None:
    v1 = read_checkpoint(_old_format(tmp_path / "v1.pt", 1, num_timesteps=5, rollout={"envs": []}), trusted=True)
    assert v1["format_version"] == FORMAT_VERSION
    assert v1["rollout"] is None and "before checkpoint format 2" in v1["rollout_note"]  # no environments' state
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
    with pytest.raises(CheckpointError) as none:
        newest_checkpoint([damaged, tmp_path / "missing.pt"])
    assert str(damaged) in str(none.value) and f"no checkpoint at {tmp_path / 'missing.pt'}" in str(none.value)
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
    assert not isinstance(damaged.value, UntrustedCheckpoint) and "cannot be read as a checkpoint" in str(damaged.value)
    found, state, skipped = first_good_checkpoint([garbage, good])
    assert (found, state["num_timesteps"]) == (good, 10) and len(skipped) == 1 and str(garbage) in skipped[0]
    with pytest.warns(UserWarning, match="using"):
        assert newest_checkpoint([garbage, good])[0] == good
