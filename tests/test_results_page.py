"""The results page and the report's pooling: runs stopped short of their schedule are rows of their own and
outside the aggregate; a maximum at the first evaluations is flagged; one seed has no interval; the verdict
rule; the machine names; and the committed docs/results.md is what ``discrl report --page`` writes."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from discrl.analysis.costs import machine_of
from discrl.analysis.report import summarize_group, write_report
from discrl.analysis.runs import find_runs
from discrl.analysis.statistics import early_maximum, max_average_return_interval
from discrl.analysis.verdicts import verdict
from discrl.cli import main
from test_report import _run

ROOT = Path(__file__).resolve().parents[1]
BUDGET = [50_000 * k for k in range(1, 21)]  # Hopper-v5's 1M steps, evaluated every 50,000


def _hopper(root: Path, algo: str, seed: int, level: float, steps: list[int] = BUDGET) -> Path:
    return _run(root, f"{algo}_{seed}_{steps[-1]}", algo, "Hopper-v5", seed, [(s, level) for s in steps], 1_000_000)


def test_a_run_stopped_short_is_a_row_of_its_own_and_outside_the_aggregate(tmp_path: Path) -> None:
    runs = tmp_path / "runs"
    for seed in (0, 1):
        _hopper(runs, "disc", seed, 3000.0 + seed)
        _hopper(runs, "ppo", seed, 2000.0 + seed)
    _hopper(runs, "disc", 2, 100.0, BUDGET[:4])  # stopped at 200,000: a PPO run beats it
    page = tmp_path / "page" / "results.md"
    assert main(["report", str(runs), "--out", str(tmp_path / "out"), "--page", str(page)]) == 0
    aggregate = (tmp_path / "out" / "aggregate.md").read_text()
    assert "P(DISC > PPO) over Hopper-v5: 1.000" in aggregate  # 0.833 with the short seed pooled
    assert "| DISC | 1 | 2 |" in aggregate  # one task, two runs
    assert "| Hopper-v5 | DISC: 2 (1,000,000 steps), PPO: 2 (1,000,000 steps) | DISC: 1 (200,000 steps) | — |" \
        in aggregate
    assert "At common steps:" not in aggregate  # the short run cuts nothing
    table = (tmp_path / "out" / "table1.md").read_text()
    assert "| Hopper-v5 | DISC | 2 | 1,000,000 | 3000.5 ± 0.7 |" in table
    assert "| Hopper-v5 | DISC (stopped at 200,000 of 1M) | 1 | 200,000 | 100.0 |" in table
    text = page.read_text()
    assert "| DISC | 2 | 1,000,000 | 3000.5 ± 0.7 |" in text and "![Hopper-v5](../out/Hopper-v5.png)" in text
    assert "**Verdict: not reproduced.**" in text  # the paper: level; ours: DISC above by 1,000 > 227.5


def test_a_maximum_at_the_first_evaluations_or_the_first_share_of_the_schedule_is_flagged(tmp_path: Path) -> None:
    falling = _run(tmp_path, "falling", "ppo", "Hopper-v5", 0, [(s, 2000.0 - s / 1000) for s in BUDGET], 1_000_000)
    row = summarize_group("Hopper-v5", "PPO", [falling])
    assert row["max_at_start"] and row["evaluation"] == 1 and row["at_step"] == 50_000
    rising = _run(tmp_path, "rising", "ppo", "Hopper-v5", 1, [(s, s / 1000) for s in BUDGET], 1_000_000)
    assert not summarize_group("Hopper-v5", "PPO", [rising])["max_at_start"]
    assert early_maximum(9, 90_000, 10_000_000) and not early_maximum(10, 600_000, 10_000_000)
    assert early_maximum(30, 480_000, 10_000_000)  # the 31st evaluation, but within 5% of the schedule
    write_report([falling], tmp_path / "out", page=tmp_path / "results.md", figures=False)
    assert "| 50,000 (evaluation 1: at the start) |" in (tmp_path / "out" / "table1.md").read_text()
    assert "- **PPO: its max average return, 1950.0, is at evaluation 1 (50,000 steps)**" in \
        (tmp_path / "results.md").read_text()


def test_one_seed_has_no_interval_and_two_seeds_a_bootstrap_one(tmp_path: Path) -> None:
    assert max_average_return_interval(np.array([[1.0, 2.0, 3.0]])) is None
    low, high = max_average_return_interval(np.array([[1.0, 2.0, 3.0], [2.0, 5.0, 4.0]]))
    assert (low, high) == pytest.approx((3.0, 5.0))  # resamples: seed 0 twice (3), both (3.5), seed 1 twice (5)
    one = _hopper(tmp_path, "disc", 0, 3000.0)
    row = summarize_group("Hopper-v5", "DISC", [one])
    assert math.isnan(row["low"]) and math.isnan(row["high"])
    write_report([one], tmp_path / "out", figures=False)
    assert "| 3000.0 | one seed, no interval |" in (tmp_path / "out" / "table1.md").read_text()


def _row(value: float, seeds: int = 2) -> dict:
    return {"max_average_return": value, "seeds": seeds, "std": 10.0, "low": value - 5, "high": value + 5,
            "max_at_start": False, "evaluation": 50, "at_step": 1.0}


def test_the_verdict_follows_from_the_relation_and_the_paper_s_figure() -> None:
    # HalfCheetah: the paper's DISC 7413.89 ± 635.30 above PPO 2342.75; two stds below: 6143.29
    assert verdict("HalfCheetah-v5", {"DISC": _row(6200.0), "PPO": _row(3000.0)}).verdict == "reproduced"
    assert verdict("HalfCheetah-v5", {"DISC": _row(6100.0), "PPO": _row(3000.0)}).verdict == "direction only"
    assert verdict("HalfCheetah-v5", {"DISC": _row(6200.0), "PPO": _row(5600.0)}).verdict == "not reproduced"
    assert verdict("HalfCheetah-v5", {"DISC": _row(6200.0)}).verdict == "not measured"
    # Hopper: level (3570.40 ± 227.53 against 3571.22): ours level too within the paper's std
    found = verdict("Hopper-v5", {"DISC": _row(3600.0, seeds=1), "PPO": _row(3400.0)})
    assert found.verdict == "reproduced" and "one seed, no interval" in found.because and "+200.0" in found.because


def test_a_machine_is_named_by_what_it_is_from_the_run_s_record_first(tmp_path: Path) -> None:
    run = _hopper(tmp_path, "disc", 0, 1.0)
    config = json.loads((run / "config.json").read_text())
    config["versions"] = {"platform": "Linux-x", "cpu_capability": "AVX2"}
    (run / "config.json").write_text(json.dumps(config))
    machines = {"Linux-x": {"vendor": "AMD EPYC", "cores": 2, "kernels": "AVX512"}}
    assert machine_of(run, machines) == "2-core AMD EPYC VM, AVX2 torch kernels"  # the record's kernels win
    assert machine_of(run, {}) == "platform Linux-x, AVX2 torch kernels"
    config["versions"] = {"platform": "Linux-y", "cpu_vendor": "GenuineIntel"}
    (run / "config.json").write_text(json.dumps(config))
    assert machine_of(run, {}) == "Intel VM, torch kernels not recorded"


def test_the_committed_results_page_is_what_the_report_writes_from_the_committed_runs(tmp_path: Path) -> None:
    """docs/results.md, regenerated into a folder laid out as docs/ (figures aside: not redrawn, but each one the
    page links is committed)."""
    report = tmp_path / "results" / "report"
    write_report(find_runs([ROOT / "docs" / "results"]), report, page=tmp_path / "results.md",
                 notes=ROOT / "docs" / "results" / "notes", figures=False)
    committed = (ROOT / "docs" / "results.md").read_text()
    assert (tmp_path / "results.md").read_text() == committed, "run: discrl report docs/results --out " \
        "docs/results/report --page docs/results.md"
    for name in ("table1.md", "aggregate.md", "table1_paper_layout.md", "table2_paper_layout.md"):
        assert (report / name).read_text() == (ROOT / "docs" / "results" / "report" / name).read_text(), name
    linked = [line.split("](")[1].rstrip(")") for line in committed.splitlines() if line.startswith("![")]
    assert linked and all((ROOT / "docs" / link).is_file() for link in linked), linked
