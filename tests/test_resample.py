"""Packed checkpoints (``discrl pack``): a run goes on bit-identical from a checkpoint without its replay
store's samples, which sampling again rebuilds and checks against their digests."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from discrl.training.checkpoint import FORMAT_VERSION, read_checkpoint, write_checkpoint
from discrl.training.resample import SamplingLog, is_packed
from discrl.training.run_folder import TIMING_COLUMNS, RunPaths

N_STEPS, ITERATIONS, CAPACITY = 256, 9, 4
SETTINGS = ["n_steps=256", "epochs=2", "grad_steps=4", "minibatch_size=32", "eval_episodes=2", "eval_max_steps=2000",
            "checkpoint_interval=1", f"replay_batches={CAPACITY}"]


def _cli(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "discrl.cli", *args], capture_output=True, text=True, timeout=240,
                          env=env)


def _train(algo: str, out: Path, stop_after: int) -> None:  # noqa: D103
    args = ["train", "--algo", algo, "--env", "Hopper-v5", "--seed", "5", "--timesteps", str(N_STEPS * ITERATIONS),
            "--stop-after", str(stop_after), "--threads", "1", "--no-progress", "--out", str(out)]
    done = _cli(*args, *[x for item in SETTINGS for x in ("--set", item)])
    assert done.returncode == 0, done.stderr


def _resume(out: Path, stop_after: int = N_STEPS * ITERATIONS) -> subprocess.CompletedProcess:
    done = _cli("train", "--resume", str(out), "--stop-after", str(stop_after), "--no-progress")
    assert done.returncode == 0, done.stderr
    return done


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


def _assert_same_run(run: Path, reference: Path) -> None:
    for name in ("metrics.csv", "eval.csv"):
        got, want = _rows(run / name), _rows(reference / name)
        assert len(got) == len(want) == ITERATIONS, name
        assert got == want, name


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("uninterrupted") / "disc"
    _train("disc", out, N_STEPS * ITERATIONS)
    return out


def test_a_packed_run_goes_on_bit_identical_elsewhere(uninterrupted: Path, tmp_path: Path) -> None:
    """From the command line, after an exact resume, whose log starts at a loaded entry: sampling again begins
    one batch before the store."""
    run, moved = tmp_path / "run", tmp_path / "elsewhere"
    _train("disc", run, 3 * N_STEPS)
    _resume(run, 5 * N_STEPS)  # the log's first entry now comes from the checkpoint, the later ones from memory
    packed = _cli("pack", str(run), str(moved))
    assert packed.returncode == 0, packed.stderr
    assert f"packed into {moved}" in packed.stdout
    state = read_checkpoint(RunPaths(moved).latest)
    assert is_packed(state) and state["replay"] is None
    assert len(state["replay_digests"]) == CAPACITY
    assert state["replay_extra"] == 1  # batch 1 (the log's first, loaded) is sampled again to reach batch 2
    assert {p.name for p in moved.iterdir()} >= {"config.json", "metrics.csv", "eval.csv", "checkpoints"}
    resumed = _resume(moved)
    assert "not bit-identical" not in resumed.stderr
    _assert_same_run(moved, uninterrupted)


API = dict(n_steps=N_STEPS, epochs=2, grad_steps=4, minibatch_size=32, eval_episodes=2, eval_max_steps=2000,
           eval_async=False, torch_threads=1, replay_batches=CAPACITY)


def _strip(rows: list[dict]) -> list[dict]:
    return [{k: "nan" if v != v else v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _learn(model, iterations: int, rows: list[dict], first: bool = False) -> None:  # noqa: ANN001 - a Trainer
    model.learn(N_STEPS * iterations, callback=lambda m, row: rows.append(row), reset_num_timesteps=first,
                schedule_timesteps=N_STEPS * ITERATIONS)


def _moved(model, tmp_path: Path, edit=None):  # noqa: ANN001, ANN202 - Trainers; edit changes the checkpoint
    """``model`` saved, packed and loaded again, as on another machine."""
    from discrl.training.resample import pack

    model.save(tmp_path / "latest.pt", include_replay=True)
    if edit is None:  # the Python API's own way
        model.save(tmp_path / "packed.pt", include_replay=True, packed=True)
    model.close()
    if edit is not None:
        write_checkpoint(pack(edit(read_checkpoint(tmp_path / "latest.pt"))), tmp_path / "packed.pt")
    return type(model).load(tmp_path / "packed.pt")


@pytest.fixture(scope="module")
def straight() -> dict[str, list[dict]]:
    from discrl import DISC, PPO

    out = {}
    for cls in (DISC, PPO):
        rows: list[dict] = []
        model = cls("Hopper-v5", seed=3, **API)
        _learn(model, ITERATIONS, rows, first=True)
        model.close()
        out[cls.__name__] = _strip(rows)
    return out


@pytest.mark.parametrize("algo", ["DISC", "PPO"])
def test_packed_through_the_python_api_bit_identical(algo: str, straight: dict, tmp_path: Path) -> None:
    import discrl

    rows: list[dict] = []
    model = getattr(discrl, algo)("Hopper-v5", seed=3, **API)
    _learn(model, 6, rows, first=True)
    model = _moved(model, tmp_path)
    _learn(model, ITERATIONS - 6, rows)
    model.close()
    assert _strip(rows) == straight[algo]


def test_a_log_of_numpy_arrays_as_ff23b79_wrote_it_still_packs_and_goes_on_bit_identical(straight: dict,
                                                                                        tmp_path: Path) -> None:
    import numpy as np

    from discrl import DISC

    def as_arrays(state: dict) -> dict:
        for actor in state["sampling_log"]["actors"]:
            for k, v in actor.items():
                actor[k] = [np.asarray(a) for a in v] if isinstance(v, list) else np.asarray(v)
        return state

    rows: list[dict] = []
    model = DISC("Hopper-v5", seed=3, **API)
    _learn(model, 6, rows, first=True)
    model = _moved(model, tmp_path, as_arrays)  # packed from a checkpoint whose log holds arrays
    model.close()
    write_checkpoint(as_arrays(read_checkpoint(tmp_path / "packed.pt")), tmp_path / "packed.pt")  # and loaded so
    model = DISC.load(tmp_path / "packed.pt")
    _learn(model, ITERATIONS - 6, rows)
    model.close()
    assert _strip(rows) == straight["DISC"]


def test_a_packed_checkpoint_is_much_smaller_and_stays_packed_when_saved_before_training(tmp_path: Path) -> None:
    from discrl import DISC

    model = DISC("Hopper-v5", seed=3, **API)
    _learn(model, 5, [], first=True)
    model = _moved(model, tmp_path)
    model.save(tmp_path / "again.pt", include_replay=True)  # not sampled yet: the digests, not an empty store
    model.close()
    again, full = read_checkpoint(tmp_path / "again.pt"), read_checkpoint(tmp_path / "latest.pt")
    assert is_packed(again) and again["replay_digests"] == read_checkpoint(tmp_path / "packed.pt")["replay_digests"]
    store_bytes = sum(t.numel() * t.element_size() for b in full["replay"]["batches"] for t in b.values())
    assert (tmp_path / "packed.pt").stat().st_size < (tmp_path / "latest.pt").stat().st_size - 0.9 * store_bytes


def test_a_checkpoint_without_a_sampling_log_packs_once_the_store_has_turned_over(straight: dict,
                                                                                 tmp_path: Path) -> None:
    """As a checkpoint of a discrl before packing: it resumes exactly, and packs a store's length of iterations on."""
    from discrl import DISC
    from discrl.training.resample import PackError, pack

    rows: list[dict] = []
    model = DISC("Hopper-v5", seed=3, **API)
    _learn(model, 2, rows, first=True)
    model.save(tmp_path / "old.pt", include_replay=True)
    model.close()
    state = read_checkpoint(tmp_path / "old.pt")
    del state["sampling_log"]
    with pytest.raises(PackError, match="covers 0 of its 2 stored batches"):
        pack(state)
    write_checkpoint(state, tmp_path / "old.pt")
    model = DISC.load(tmp_path / "old.pt")
    _learn(model, CAPACITY - 1, rows)
    model.save(tmp_path / "soon.pt", include_replay=True)
    with pytest.raises(PackError, match=f"covers {CAPACITY - 1} of its {CAPACITY} stored batches"):
        pack(read_checkpoint(tmp_path / "soon.pt"))
    _learn(model, 1, rows)
    model = _moved(model, tmp_path)
    _learn(model, ITERATIONS - 2 - CAPACITY, rows)
    model.close()
    assert _strip(rows) == straight["DISC"]


def test_a_store_that_comes_out_different_is_said_and_the_run_goes_on(tmp_path: Path) -> None:
    from discrl import DISC

    def tamper(state: dict) -> dict:  # a stored batch as another machine's kernels would sample it
        state["replay"]["batches"][1]["rewards"][0] += 1.0
        return state

    model = DISC("Hopper-v5", seed=3, **API)
    _learn(model, 5, [], first=True)
    model = _moved(model, tmp_path, tamper)
    with pytest.warns(RuntimeWarning, match=r"1 of its 4 stored batches came out different.*not bit-identical"):
        _learn(model, 1, rows := [])
    model.close()
    assert [r["iteration"] for r in rows] == [6]


def test_pack_refusals_are_one_line(uninterrupted: Path, tmp_path: Path) -> None:
    run, other, broken, bare = tmp_path / "run", tmp_path / "other", tmp_path / "broken", tmp_path / "bare"
    shutil.copytree(uninterrupted, run)
    config = json.loads(RunPaths(run).config.read_text())
    for folder, text in ((other, json.dumps({**config, "env_id": "Walker2d-v5"})), (broken, "[]")):
        folder.mkdir()
        RunPaths(folder).config.write_text(text)
    shutil.copytree(RunPaths(run).checkpoints, RunPaths(bare).checkpoints)  # a checkpoint without its config.json
    for args, said in [
        ((str(run), str(run)), "is the run folder itself"),
        ((str(tmp_path / "nothing"), str(tmp_path / "out")), "no checkpoints/latest.pt to pack"),
        ((str(run), str(other)), "holds another run"),
        ((str(run), str(broken)), "is not a run's config.json"),
        ((str(bare), str(tmp_path / "out")), "has no config.json"),
    ]:
        refused = _cli("pack", *args)
        assert refused.returncode == 2, (args, refused.stderr)
        assert said in refused.stderr and refused.stderr.count("\n") == 1, refused.stderr


def test_a_task_whose_simulator_cannot_be_saved_is_refused_with_why() -> None:
    from discrl import PPO
    from discrl.training.resample import PackError, pack

    model = PPO("Pendulum-v1", seed=0, n_steps=64, epochs=1, grad_steps=2, minibatch_size=16, eval_interval=0)
    model.learn(128)
    state = model.state_dict(include_replay=True)
    model.close()
    with pytest.raises(PackError, match="cannot be put back.*only runs on tasks whose simulator can be saved"):
        pack(state)


def test_a_resampling_cut_short_leaves_the_checkpoint_packed_to_try_again(straight: dict, tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    import discrl.training.persistence
    from discrl import DISC

    rows: list[dict] = []
    model = DISC("Hopper-v5", seed=3, **API)
    _learn(model, 6, rows, first=True)
    model = _moved(model, tmp_path)
    real = discrl.training.persistence.resample

    def interrupted(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202 - Ctrl-C half-way through sampling again
        real(*args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(discrl.training.persistence, "resample", interrupted)
    with pytest.raises(KeyboardInterrupt):
        _learn(model, 1, rows)
    model.save(tmp_path / "after.pt", include_replay=True)
    assert is_packed(read_checkpoint(tmp_path / "after.pt"))  # not a checkpoint with an empty store
    monkeypatch.setattr(discrl.training.persistence, "resample", real)
    _learn(model, ITERATIONS - 6, rows)
    model.close()
    assert _strip(rows) == straight["DISC"]


class _Actor:
    weights, biases, log_std = [], [], None


@settings(deadline=None)  # a loaded machine's pauses are no failure
@given(st.lists(st.booleans(), min_size=1, max_size=12), st.integers(1, 6))
def test_the_log_keeps_a_start_at_or_before_the_oldest_stored_batch(loaded: list[bool], capacity: int) -> None:
    """Entries loaded from a file have no start but the first; recorded ones have theirs. After each batch the log
    holds the newest batches in order, from the newest one with a start at or before the oldest stored batch."""
    log = SamplingLog()
    log.load_state_dict({"start": {"at": 0}, "actors": [{"i": i} for i in range(len(loaded))]})
    stored = min(len(loaded), capacity)
    for i in range(3 * capacity):
        newest = len(loaded) + i  # batch k was sampled from {"at": k}; loaded batch k's actor is {"i": k}
        log.record(_Actor(), {"at": newest})  # type: ignore[arg-type]
        stored = min(stored + 1, capacity)
        log.prune(stored)
        first = newest - len(log.entries) + 1  # the batch of the log's first entry, if it holds the newest in order
        for k, entry in enumerate(log.entries, first):
            assert (entry.start == {"at": k}) if k >= len(loaded) or k == 0 else (entry.start is None)
            assert k >= len(loaded) or entry.actor == {"i": k}
        oldest_stored = newest - stored + 1
        assert log.entries[0].start is not None and first <= oldest_stored and log.covers(stored)
        assert not any(e.start for e in list(log.entries)[1:oldest_stored - first + 1])  # none older kept than needed
    assert len(log.entries) == stored  # once recorded entries fill the store, nothing older is kept


def test_cut_after_keeps_the_rows_to_the_iteration_and_leaves_a_file_without_iterations(tmp_path: Path) -> None:
    from discrl.training.run_folder import cut_after

    rows, other, partial = tmp_path / "eval.csv", tmp_path / "other.csv", tmp_path / "cut.csv"
    rows.write_text("global_step,iteration,eval_return\n256,1,1.5\n512,2,2.5\n768,3,3.5\n")
    other.write_text("global_step,eval_return\n256,1.5\n")
    partial.write_text("global_step,iteration,eval_return\n256,1,1.5\n51")
    cut_after(rows, 2)
    cut_after(other, 0)
    cut_after(partial, 5)
    cut_after(tmp_path / "missing.csv", 1)
    assert rows.read_text().splitlines() == ["global_step,iteration,eval_return", "256,1,1.5", "512,2,2.5"]
    assert other.read_text() == "global_step,eval_return\n256,1.5\n"
    assert partial.read_text().splitlines() == ["global_step,iteration,eval_return", "256,1,1.5"]
    assert not (tmp_path / "missing.csv").exists()


@pytest.mark.parametrize(("state", "packed"), [
    ({"replay": None, "replay_digests": ["ab"]}, True),
    ({"replay_digests": ["ab"]}, True),  # no store at all, its digests instead
    ({"replay": {"capacity": 4, "batches": []}, "replay_digests": ["ab"]}, False),  # a store: sampled already
    ({"replay": None, "replay_digests": []}, False),  # nothing to sample again
    ({"replay": None}, False),  # a final.pt: no store, no digests
], ids=["digests", "no store", "store and digests", "no digests", "final"])
def test_a_checkpoint_is_packed_when_it_has_digests_in_place_of_a_store(state: dict, packed: bool) -> None:
    assert is_packed(state) is packed


@pytest.mark.parametrize("state", [{"replay": None, "replay_digests": ["ab"]}, {"replay_digests": ["ab"], "algo": "x"}])
def test_packing_a_packed_checkpoint_gives_it_back_as_it_is(state: dict) -> None:
    from discrl.training.resample import pack

    assert pack(state) is state


def test_a_peer_s_checkpoint_is_refused_for_its_replay_buffer_and_one_without_a_store_for_its_lack() -> None:
    from discrl.training.resample import PackError, pack

    store = {"capacity": 4, "batches": [{}]}
    with pytest.raises(PackError, match="sb3-sac is a Stable-Baselines3 peer"):
        pack({"algo": "sb3-sac", "replay": store})
    for replay in (None, {"capacity": 4, "batches": []}):
        with pytest.raises(PackError, match="^it holds no replay store"):
            pack({"algo": "disc", "replay": replay})


def test_a_checkpoint_whose_episodes_cannot_be_put_back_or_whose_log_falls_short_is_refused_with_why() -> None:
    from discrl.training.resample import PackError, pack

    store = {"capacity": 4, "batches": [{}, {}, {}]}
    with pytest.raises(PackError, match=r"cannot be put back \(Box2D's world cannot be saved\)"):
        pack({"algo": "disc", "replay": store, "rollout": None, "rollout_note": "Box2D's world cannot be saved"})
    with pytest.raises(PackError, match="covers 1 of its 3 stored batches.*train on for 2 more iterations"):
        pack({"algo": "disc", "replay": store, "rollout": {}, "sampling_log": {"start": {}, "actors": [{}]}})


def test_a_logged_actor_is_saved_as_tensors_one_for_its_log_std() -> None:
    import numpy as np
    import torch

    from discrl.math.policy import NumpyActor

    actor = NumpyActor([np.ones((3, 2), np.float32)], [np.zeros(2, np.float32)], np.array([-0.5, 0.5]))
    log = SamplingLog()
    log.record(actor, start={"rollout": {}})
    saved = log.state_dict()["actors"][0]
    assert isinstance(saved["log_std"], torch.Tensor) and saved["log_std"].tolist() == [-0.5, 0.5]
    assert [w.shape for w in saved["weights"]] == [(3, 2)] and [b.tolist() for b in saved["biases"]] == [[0.0, 0.0]]


def test_a_run_loaded_then_packed_samples_again_the_batches_before_its_oldest_stored_one(straight: dict,
                                                                                         tmp_path: Path) -> None:
    """A loaded log has the start of its first entry only: once the store turns over, the log keeps an entry
    before the oldest stored batch (``replay_extra``), which sampling again runs and leaves out of the store."""
    from discrl import DISC

    rows: list[dict] = []
    model = DISC("Hopper-v5", seed=3, **API)
    _learn(model, CAPACITY, rows, first=True)
    model.save(tmp_path / "full.pt", include_replay=True)
    model.close()
    model = DISC.load(tmp_path / "full.pt")
    _learn(model, 1, rows)
    model = _moved(model, tmp_path)
    assert read_checkpoint(tmp_path / "packed.pt")["replay_extra"] == 1
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        _learn(model, ITERATIONS - CAPACITY - 1, rows)
    model.close()
    assert [str(w.message) for w in said if "came out different" in str(w.message)] == []  # each batch matched
    assert _strip(rows) == straight["DISC"]


def test_a_packed_file_whose_digests_do_not_match_its_log_has_every_batch_said_to_differ(tmp_path: Path) -> None:
    from discrl import DISC

    model = DISC("Hopper-v5", seed=3, **API)
    _learn(model, 2, [], first=True)
    model.save(tmp_path / "packed.pt", include_replay=True, packed=True)
    model.close()
    state = read_checkpoint(tmp_path / "packed.pt")
    write_checkpoint({**state, "replay_digests": state["replay_digests"][1:]}, tmp_path / "packed.pt")
    model = DISC.load(tmp_path / "packed.pt")
    with pytest.warns(RuntimeWarning, match=r"from a packed checkpoint: 2 of its 2 stored batches came out different"):
        _learn(model, 1, [])
    model.close()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A DISC run folder of 3 iterations whose latest.pt is iteration 2's: row 3 was logged after it."""
    from discrl import DISC

    run = tmp_path_factory.mktemp("small") / "run"
    model = DISC("Hopper-v5", seed=3, run_dir=run, tensorboard=False, **{**API, "checkpoint_interval": 2})

    def keep_iteration_2(m, row) -> None:  # noqa: ANN001
        if row["iteration"] == 3:
            shutil.copy(run / "checkpoints" / "latest.pt", run.parent / "at_2.pt")

    model.learn(N_STEPS * 3, callback=keep_iteration_2)
    model.close()
    shutil.copy(run.parent / "at_2.pt", run / "checkpoints" / "latest.pt")
    return run


def test_pack_run_folder_copies_the_csvs_to_the_checkpoint_and_writes_latest_pt_packed_alone(small_run: Path,
                                                                                             tmp_path: Path) -> None:
    from discrl.training.resample import pack_run_folder

    out = tmp_path / "out"
    (out / "checkpoints").mkdir(parents=True)
    for stale in ("final.pt", "previous.pt"):  # an older copy's: they would be taken for this one's
        (out / "checkpoints" / stale).write_bytes(b"old")
    state, size = pack_run_folder(small_run, out)
    assert state["iteration"] == 2 and is_packed(state)
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["latest.pt"]
    assert size == (out / "checkpoints" / "latest.pt").stat().st_size
    assert is_packed(read_checkpoint(out / "checkpoints" / "latest.pt"))
    assert (out / "config.json").read_text() == (small_run / "config.json").read_text()
    for name in ("metrics.csv", "eval.csv"):
        assert [r["iteration"] for r in _rows(small_run / name)] == ["1", "2", "3"]
        assert _rows(out / name) == _rows(small_run / name)[:2]  # the rows after the checkpoint left behind
    again, _ = pack_run_folder(small_run, out)  # its own copy: packed over it
    assert again["iteration"] == 2


def test_pack_run_folder_refuses_the_run_itself_a_folder_without_config_and_another_run_s_copy(
    small_run: Path, tmp_path: Path
) -> None:
    from discrl.training.resample import PackError, pack_run_folder

    with pytest.raises(PackError, match="is the run folder itself"):
        pack_run_folder(small_run, small_run)
    (tmp_path / "bare").mkdir()
    with pytest.raises(PackError, match="has no config.json: it is not a run folder"):
        pack_run_folder(tmp_path / "bare", tmp_path / "out")
    config = json.loads((small_run / "config.json").read_text())
    for name, other in (("seed", {**config, "settings": {**config["settings"], "seed": 4}}),
                        ("task", {**config, "env_id": "Walker2d-v5"}), ("algorithm", {**config, "algo": "ppo"})):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps(other))
        with pytest.raises(PackError, match=r"holds another run \("):
            pack_run_folder(small_run, tmp_path / name)
    (tmp_path / "garbled").mkdir()
    (tmp_path / "garbled" / "config.json").write_text("[1, 2")
    with pytest.raises(PackError, match=r"is not a run's config.json \(JSONDecodeError"):
        pack_run_folder(small_run, tmp_path / "garbled")
    (tmp_path / "list").mkdir()
    (tmp_path / "list" / "config.json").write_text("[1, 2]")
    with pytest.raises(PackError, match=r"is not a run's config.json \(AttributeError"):
        pack_run_folder(small_run, tmp_path / "list")
    assert not (tmp_path / "bare" / "checkpoints").exists()


def test_pack_run_folder_makes_the_folders_it_needs_and_converts_an_older_format_only_when_trusted(
    tmp_path: Path
) -> None:
    from discrl.training.checkpoint import UntrustedCheckpoint
    from discrl.training.resample import pack_run_folder

    old = Path(__file__).parent / "data" / "run_v3_586b735"  # format 3: holds pickles
    out = tmp_path / "a" / "b" / "out"
    with pytest.raises(UntrustedCheckpoint, match="format 3"):
        pack_run_folder(old, out)
    assert not out.exists()
    state, _ = pack_run_folder(old, out, trusted=True)
    assert read_checkpoint(out / "checkpoints" / "latest.pt")["format_version"] == FORMAT_VERSION and is_packed(state)
