"""``OUT/sweep.json``, a sweep's record of its runs: what it keeps, how it is written, what it reads back."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import pytest

from discrl.sweeps import manifest as manifest_module
from discrl.sweeps.manifest import Manifest, refused_by_an_old_sweep


def _on_disk(out: Path) -> dict:
    return json.loads((out / "sweep.json").read_text())


def test_a_planned_run_starts_pending_with_no_attempts_and_its_fields_on_disk(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    assert m.runs == {}
    m.add("disc_Hopper-v5_s0", algo="disc", env_id="Hopper-v5", seed=0, target=1000)
    record = _on_disk(tmp_path)["runs"]["disc_Hopper-v5_s0"]
    assert record == {"state": "pending", "attempts": 0, "node": None, "last_step": 0, "error": None,
                      "algo": "disc", "env_id": "Hopper-v5", "seed": 0, "target": 1000}
    assert m.get("disc_Hopper-v5_s0") == record


def test_the_file_names_its_format_and_backend_and_ends_in_a_newline(tmp_path: Path) -> None:
    Manifest(tmp_path, "ray").add("a", seed=0)
    text = (tmp_path / "sweep.json").read_text()
    assert text.endswith("}\n")
    data = json.loads(text)
    assert data["format"] == 1
    assert data["backend"] == "ray"


def test_runs_are_written_in_name_order_whatever_order_they_were_planned_in(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    for name in ("ppo_s1", "disc_s0", "ppo_s0"):
        m.add(name, seed=0)
    text = (tmp_path / "sweep.json").read_text()
    assert text.index('"disc_s0"') < text.index('"ppo_s0"') < text.index('"ppo_s1"')


def test_planning_a_run_again_keeps_its_record_and_takes_the_new_fields(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    m.add("a", target=100)
    m.update("a", state="done", attempt=True, last_step=100)
    again = Manifest(tmp_path, "local")  # a second sweep of the folder
    again.add("a", target=200)
    record = again.get("a")
    assert (record["state"], record["attempts"], record["last_step"], record["target"]) == ("done", 1, 100, 200)


def test_each_started_attempt_adds_one_over_every_sweep_of_the_folder(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    m.add("a")
    m.update("a", state="running", attempt=True)
    m.update("a", state="running", node="n1")  # the same attempt, now placed: not another one
    assert m.get("a")["attempts"] == 1
    Manifest(tmp_path, "local").update("a", state="running", attempt=True)
    record = _on_disk(tmp_path)["runs"]["a"]
    assert record["attempts"] == 2
    assert "attempt" not in record
    assert record["node"] == "n1"


def test_an_update_of_a_run_never_planned_or_with_no_attempts_recorded_counts_from_zero(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    m.update("new", state="running", attempt=True)
    assert m.get("new")["attempts"] == 1
    m.runs["old"] = {"state": "failed", "attempts": None}  # as an entry of an older file may read
    m.update("old", state="running", attempt=True)
    assert m.get("old")["attempts"] == 1
    m.update("other", state="stopped")
    assert m.get("other")["attempts"] == 0


def test_an_update_says_when_it_was_made(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    m.add("a")
    assert "updated" not in m.get("a")
    m.update("a", state="running")
    updated = m.get("a")["updated"]
    assert len(updated) == len("2026-12-24T16:25:00+0000")
    assert updated[4] == "-" and updated[10] == "T" and updated[-5] in "+-"


def test_get_gives_a_copy_and_nothing_for_an_unknown_run(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    m.add("a")
    m.get("a")["state"] = "done"
    assert m.get("a")["state"] == "pending"
    assert m.get("b") == {}


@pytest.mark.parametrize("text", ["", "{not json", "[1, 2]", '{"runs": [1]}', '{"format": 1}'])
def test_a_missing_or_unreadable_file_reads_as_no_runs(text: str, tmp_path: Path) -> None:
    assert Manifest.read(tmp_path) == {}
    (tmp_path / "sweep.json").write_text(text)
    assert Manifest.read(tmp_path) == {}
    assert Manifest(tmp_path, "local").runs == {}


def test_entries_that_are_not_records_are_left_out_and_the_others_read_back(tmp_path: Path) -> None:
    (tmp_path / "sweep.json").write_text(json.dumps({"runs": {"a": {"state": "done"}, "b": "junk", "c": None}}))
    assert Manifest.read(tmp_path) == {"a": {"state": "done"}}


def test_a_folder_that_cannot_be_read_reads_as_no_runs(tmp_path: Path) -> None:
    (tmp_path / "sweep.json").mkdir()  # reading it raises IsADirectoryError, an OSError
    assert Manifest.read(tmp_path) == {}


def test_the_new_file_reaches_the_disk_before_it_replaces_the_old_one_and_leaves_no_temporary(
        tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync")
        real_fsync(fd)

    def replace(src: str | Path, dst: str | Path) -> None:
        events.append("replace")
        assert Path(src).parent == Path(dst).parent  # a rename within the folder: atomic
        assert json.loads(Path(src).read_text())["runs"]["a"]["state"] == "pending"  # whole before it is renamed
        real_replace(src, dst)

    monkeypatch.setattr(manifest_module.os, "fsync", fsync)
    monkeypatch.setattr(manifest_module.os, "replace", replace)
    Manifest(tmp_path, "local").add("a")
    assert events == ["fsync", "replace"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.json"]


@pytest.mark.parametrize("failure", [OSError(28, "No space left on device"), KeyboardInterrupt()],
                         ids=["full disk", "interrupt"])
def test_a_write_that_fails_halfway_keeps_the_old_file_raises_and_leaves_no_temporary(
        failure: BaseException, tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    m = Manifest(tmp_path, "local")
    m.add("a")
    before = (tmp_path / "sweep.json").read_text()

    def dump_half_then_fail(obj, f, **kwargs) -> None:  # noqa: ANN001, ANN003
        f.write(json.dumps(obj, **kwargs)[:20])
        raise failure

    monkeypatch.setattr(manifest_module.json, "dump", dump_half_then_fail)
    with pytest.raises(type(failure)):
        m.update("a", state="running")
    assert (tmp_path / "sweep.json").read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.json"]


def test_a_temporary_file_that_cannot_be_created_is_reported_as_such(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    m = Manifest(tmp_path, "local")
    m.add("a")

    def refuse(self: Path, *args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "open", refuse)
    with pytest.raises(PermissionError):  # not the FileNotFoundError of removing a file never made
        m.update("a", state="running")
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sweep.json"]
    assert Manifest.read(tmp_path)["a"]["state"] == "pending"


def test_updates_from_many_threads_at_once_are_all_kept(tmp_path: Path) -> None:
    m = Manifest(tmp_path, "local")
    names = [f"run{i}" for i in range(8)]
    for name in names:
        m.add(name)

    def work(name: str) -> None:
        for _ in range(5):
            m.update(name, state="running", attempt=True)

    threads = [threading.Thread(target=work, args=(name,)) for name in names]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert {name: r["attempts"] for name, r in _on_disk(tmp_path)["runs"].items()} == dict.fromkeys(names, 5)


def test_only_a_failure_with_exit_status_2_is_a_refusal_marked_failed_by_an_old_sweep() -> None:
    assert refused_by_an_old_sweep({"state": "failed", "error": "exit 2: discrl: error: refused"})
    assert not refused_by_an_old_sweep({"state": "failed", "error": "exit 1: discrl: training diverged"})
    assert not refused_by_an_old_sweep({"state": "failed", "error": "exit 20: another status"})
    assert not refused_by_an_old_sweep({"state": "failed", "error": "died: exit 2: later in the text"})
    assert not refused_by_an_old_sweep({"state": "refused", "error": "exit 2: discrl: error: refused"})
    assert not refused_by_an_old_sweep({"state": "failed", "error": None})
    assert not refused_by_an_old_sweep({"state": "failed"})
