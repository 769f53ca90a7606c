"""discrl report on hand-made run folders whose answers are worked out by hand."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

from discrl.analysis import runs as runs_module
from discrl.analysis.report import full_window_average, group_by_settings, summarize_group, write_report
from discrl.cli import main


def _run(root: Path, name: str, algo: str, env: str, seed: int, points: list[tuple[int, float]],
         schedule: int | None = None) -> Path:
    run = root / name
    run.mkdir(parents=True)
    settings = {"seed": seed, "n_steps": 2048, "num_envs": 1, "lr": 3e-4}
    (run / "config.json").write_text(json.dumps({"algo": algo, "env_id": env, "settings": settings,
                                                 "schedule_timesteps": schedule or points[-1][0]}))
    with (run / "eval.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["global_step", "iteration", "eval_return", "episode_returns"])
        for i, (step, value) in enumerate(points, 1):
            writer.writerow([step, i, value, f"{value:.3f}"])
    with (run / "metrics.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["iteration", "global_step", "wall_time", "lr"])
        for i, (step, _) in enumerate(points, 1):
            writer.writerow([i, step, float(i), 3e-4])
    return run


@pytest.fixture
def drawn(monkeypatch) -> dict[str, list[dict]]:  # noqa: ANN001
    """What each figure saved during the test drew, by file name: per panel its title, x label and legend,
    and the x values of its first line."""
    from matplotlib.figure import Figure

    seen: dict[str, list[dict]] = {}
    save = Figure.savefig

    def saving(fig, fname, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        seen[Path(fname).name] = [
            {"title": ax.get_title(), "xlabel": ax.get_xlabel(),
             "legend": [t.get_text() for t in ax.get_legend().get_texts()] if ax.get_legend() else [],
             "x": list(ax.get_lines()[0].get_xdata()) if ax.get_lines() else []} for ax in fig.axes]
        return save(fig, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", saving)
    return seen


def _is_png(path: Path) -> bool:
    return path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_full_window_average_has_no_partial_windows() -> None:
    assert full_window_average([1.0] * 9).size == 0
    assert full_window_average(list(range(12))).tolist() == [4.5, 5.5, 6.5]


def test_max_average_return_on_a_shared_grid_with_missing_points_and_the_sample_std(tmp_path: Path) -> None:
    a = _run(tmp_path, "a", "disc", "Pendulum-v1", 0, [(100 * k, k) for k in range(1, 21)])
    b = _run(tmp_path, "b", "disc", "Pendulum-v1", 1, [(100 * k, k + 10.0) for k in range(2, 21, 2)])  # half the points
    row = summarize_group("Pendulum-v1", "DISC", [a, b])
    # the grid is a's steps from 200 (b's first) to 2000; b interpolates exactly (linear); the mean is k + 5
    assert row["max_average_return"] == pytest.approx(25.0) and row["at_step"] == 2000
    assert row["std"] == pytest.approx(math.sqrt(50.0))  # 20 and 30: sample std, not the population's 5
    assert row["final"] == pytest.approx((15.5 + 21.0) / 2)  # a's last 10: k = 11..20; b's 10: k + 10, k = 2..20 even
    assert row["seeds"] == 2 and row["steps"] == 2000


def test_seeds_that_stopped_at_different_steps_name_the_longest_beside_the_common_grid(tmp_path: Path) -> None:
    short = _run(tmp_path, "short", "disc", "Pendulum-v1", 0, [(100 * k, k) for k in range(1, 11)], schedule=3000)
    long = _run(tmp_path, "long", "disc", "Pendulum-v1", 1, [(100 * k, k) for k in range(1, 31)])
    row = summarize_group("Pendulum-v1", "DISC", [short, long])
    assert row["steps"] == 1000 and row["longest_seed_steps"] == 3000
    assert row["max_average_return"] == pytest.approx(10.0)  # on the common grid: nothing past 1000 steps
    assert main(["table", str(short), str(long)]) == 0  # discrl table pools a sweep's seeds as they stand
    write_report([short, long], tmp_path / "report")  # the report pools the seed at its schedule's end only
    table = (tmp_path / "report" / "table1.md").read_text()
    assert "| Pendulum-v1 | DISC (schedule 3,000) | 1 | 3,000 |" in table and "(longest seed" not in table
    assert "| Pendulum-v1 | DISC (schedule 3,000) (stopped at 1,000 of 3,000) | 1 | 1,000 |" in table
    write_report([long], tmp_path / "alone")
    assert "| 1 | 3,000 |" in (tmp_path / "alone" / "table1.md").read_text()


def test_one_seed_has_no_spread_and_a_maximum_at_the_first_evaluations_is_flagged(tmp_path: Path) -> None:
    run = _run(tmp_path, "falling", "ppo", "Pendulum-v1", 0, [(100 * k, 100.0 - k) for k in range(1, 21)])
    row = summarize_group("Pendulum-v1", "PPO", [run])
    assert math.isnan(row["std"]) and row["ma10_at_first_evaluations"]
    assert row["max_ma10"] == pytest.approx(100.0 - 5.5)  # evaluations 1..10, not a partial first window
    write_report([run], tmp_path / "report")
    table = (tmp_path / "report" / "table1.md").read_text()
    assert "±" not in table and "(at the first evaluations)" in table


def test_the_step_that_first_reached_the_paper_s_ppo_figure(tmp_path: Path) -> None:
    # Hopper's PPO figure is 3571.22; r_k = 400 k, so the 10-point average ending at k is 400 (k - 4.5): k = 14
    run = _run(tmp_path, "hopper", "disc", "Hopper-v5", 0, [(100 * k, 400.0 * k) for k in range(1, 21)])
    assert summarize_group("Hopper-v5", "DISC", [run])["reached_paper_ppo_at"] == 1400


def test_the_step_at_which_disc_first_reached_ppo_s_best_beside_the_table(tmp_path: Path, capsys) -> None:
    # PPO: r_k = 10 k, best 200 at k = 20. DISC: r_k = 30 k, its 10-point average ending at k is 30 (k - 4.5):
    # 195 at k = 11, 225 at k = 12, so it first reaches 200 at step 1200, 60% of its 2,000 steps
    ppo = _run(tmp_path, "ppo", "ppo", "Pendulum-v1", 0, [(100 * k, 10.0 * k) for k in range(1, 21)])
    disc = _run(tmp_path, "disc", "disc", "Pendulum-v1", 0, [(100 * k, 30.0 * k) for k in range(1, 21)])
    slow = _run(tmp_path, "slow", "disc", "Pendulum-v1", 1, [(100 * k, 1.0 * k) for k in range(1, 21)],
                schedule=10_000)  # another schedule: "DISC (schedule ...)" has no PPO of its own to be put beside
    assert main(["table", str(ppo), str(disc), str(slow)]) == 0
    out = capsys.readouterr().out
    assert "| Pendulum-v1 | DISC (schedule 2,000) | PPO (schedule 2,000) | 200.0 | 2,000 | 2,000 | 1,200 | 60% |" in out
    assert "| DISC (schedule 10,000) | PPO" not in out
    # a DISC run still short of PPO's steps that has not reached it yet is "not yet", not "never"
    ppo_long = _run(tmp_path, "ppo_long", "ppo", "Hopper-v5", 0, [(100 * k, 10.0 * k) for k in range(1, 41)], 4000)
    disc_short = _run(tmp_path, "disc_short", "disc", "Hopper-v5", 0, [(100 * k, 1.0) for k in range(1, 21)], 4000)
    assert main(["table", str(ppo_long), str(disc_short)]) == 0
    assert "| 400.0 | 4,000 | 2,000 | not yet | — |" in capsys.readouterr().out


def test_groups_split_by_settings_and_a_repeated_seed_counts_once(tmp_path: Path) -> None:
    runs = [_run(tmp_path, f"r{i}", "disc", "Pendulum-v1", seed, [(100 * k, k) for k in range(1, 12)])
            for i, seed in enumerate([0, 1, 1])]
    config = json.loads((runs[2] / "config.json").read_text())
    config["settings"]["clip_eps"] = 0.8
    (runs[2] / "config.json").write_text(json.dumps(config))
    _run(tmp_path, "r3", "disc", "Pendulum-v1", 0, [(100 * k, k) for k in range(1, 12)])  # seed 0 again
    groups = group_by_settings(sorted(tmp_path.iterdir()))
    assert {k: len(v) for k, v in groups.items()} == {("Pendulum-v1", "DISC (schedule 1,100)"): 2,
                                                      ("Pendulum-v1", "DISC (clip_eps=0.8; schedule 1,100)"): 1}


def test_the_command_writes_every_file_with_the_aggregate_statistics(tmp_path: Path, capsys, drawn) -> None:
    for seed in range(3):
        for algo, level in (("disc", 3000.0), ("ppo", 1000.0)):
            points = [(50_000 * k, level + seed) for k in range(1, 21)]  # to the 1M budget
            _run(tmp_path / "runs", f"{algo}_{seed}", algo, "Hopper-v5", seed, points, schedule=1_000_000)
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    for name in ("table1.md", "table1.csv", "table1_paper_layout.md", "table2_paper_layout.md", "aggregate.md"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert sorted(drawn) == ["Hopper-v5.png", "Hopper-v5_diagnostics.png", "curves.png", "profile.png"]
    assert all(_is_png(tmp_path / "out" / name) for name in drawn)
    for name in ("curves.png", "Hopper-v5.png"):  # Fig. 5: a curve per algorithm, over its three seeds
        (panel,) = drawn[name]
        assert (panel["title"], panel["legend"]) == ("Hopper-v5", ["DISC (3 seeds)", "PPO (3 seeds)"])
        assert panel["x"] == [500_000 + 50_000 * k for k in range(11)]  # from the 10th evaluation on
    titles = [panel["title"] for panel in drawn["Hopper-v5_diagnostics.png"]]
    assert titles[0] == "Fig. 1 left: joint IS ratio's deviation" and titles[3] == "Fig. 3: batches used"
    assert titles[7] == "Fig. 7b: DISC's eq. (5) statistic of B_i..B_i-3"
    assert drawn["profile.png"][0]["legend"] == ["DISC (3 runs, 1 tasks)", "PPO (3 runs, 1 tasks)"]
    aggregate = (tmp_path / "out" / "aggregate.md").read_text()
    assert "P(DISC > PPO) over Hopper-v5: 1.000, 95% interval [1.000, 1.000]" in aggregate
    assert "| DISC | 1 | 3 | 0.840 |" in aggregate  # IQM of (3000, 3001, 3002) / 3571.22
    assert "| Hopper-v5 | 1M | 6 | 1,000,000 | 1,000,000 |" in aggregate  # where the finals are
    assert main(["report", str(tmp_path / "nothing-here")]) == 2


def test_the_paper_layout_fills_a_cell_only_for_the_paper_s_settings_at_its_budget(tmp_path: Path) -> None:
    from discrl.analysis.report import TABLE1_COLUMNS, paper_layout
    from discrl.analysis.runs import PAPER_TABLE1

    steps = [(2048 * k, 3000.0) for k in range(1, 490)]  # Hopper's 1M steps
    full = _run(tmp_path, "full", "disc", "Hopper-v5", 0, steps, schedule=1_000_000)
    short = _run(tmp_path, "short", "ppo", "Hopper-v5", 0, steps[:100])  # 205k of a 205k schedule: not the budget
    rows = [summarize_group("Hopper-v5", label, [run]) for label, run in (("DISC", full), ("PPO", short))]
    table = paper_layout(rows, TABLE1_COLUMNS, PAPER_TABLE1)
    assert "| Hopper-v5 | 3000.0 (1) / 3570.40 ± 227.53 | no run / 3571.22 | no run / 3498.32 |" in table


def test_schedules_batch_eps_and_empty_runs_do_not_mix_and_a_negative_reference_is_left_out(tmp_path: Path) -> None:
    from discrl.analysis.report import aggregate_markdown
    from discrl.analysis.runs import find_runs

    steps = [(2048 * k, 100.0) for k in range(1, 30)]
    a = _run(tmp_path, "a", "ppo", "Hopper-v5", 0, steps, schedule=1_000_000)
    b = _run(tmp_path, "b", "ppo", "Hopper-v5", 1, steps, schedule=2_000_000)
    c = _run(tmp_path, "c", "disc", "Hopper-v5", 0, steps, schedule=1_000_000)
    config = json.loads((c / "config.json").read_text())
    config["settings"]["batch_eps"] = 0.3
    (c / "config.json").write_text(json.dumps(config))
    empty = _run(tmp_path, "empty", "disc", "Hopper-v5", 2, steps)
    (empty / "eval.csv").write_text("global_step,iteration,eval_return,episode_returns\n")
    assert empty not in find_runs([tmp_path])  # no evaluation yet: nothing to report
    hidden = _run(tmp_path / ".cache", "x", "ppo", "Hopper-v5", 3, steps)  # e.g. a tool's copy in a hidden folder
    assert a in find_runs([tmp_path]) and hidden not in find_runs([tmp_path]) and find_runs([hidden]) == [hidden]
    groups = group_by_settings([a, b, c])
    assert set(groups) == {("Hopper-v5", "PPO"), ("Hopper-v5", "PPO (schedule 2M)"),
                           ("Hopper-v5", "DISC (batch_eps=0.3)")}
    hard = [_run(tmp_path / "h", f"{algo}{s}", algo, "BipedalWalkerHardcore-v3", s,
                 [(2048 * k, level + s) for k in range(1, 12)], schedule=3_000_000)
            for algo, level in (("disc", 10.0), ("ppo", -60.0)) for s in (0, 1)]
    text, scores = aggregate_markdown(group_by_settings(hard))
    assert not scores and "left out of the IQM" in text  # -62.11 would turn the order of the scores round
    assert "P(DISC > PPO) over BipedalWalkerHardcore-v3: 1.000" in text  # on the raw returns


def test_the_aggregate_says_where_the_runs_of_each_task_and_schedule_stopped() -> None:
    from discrl.analysis.report import _steps_markdown

    lines = _steps_markdown({("Hopper-v5", "1M", 999_424): [(1_001_472, 2048), (1_001_472, 2048)],
                             ("Hopper-v5", "0.3M", 300_000): [(301_056, 2048)],  # a peer's schedule, reached
                             ("Ant-v5", "3M", 3_000_000): [(3_000_320, 2048), (55_296, 2048)],
                             ("Humanoid-v5", "10M", 10_000_000): [(9_994_240, 10_240)],  # every 5th iteration
                             ("Pendulum-v1", "1M", 1_000_000): [(100, 50), (200, 50)]})
    assert "| Hopper-v5 | 1M | 2 | 1,001,472 | 1,000,000 |" in lines  # at the budget: no mark
    assert "| Hopper-v5 | 0.3M | 1 | 301,056 | 1,000,000 |" in lines  # at its own schedule: no mark
    assert "| Ant-v5 | 3M (not every run reached it) | 2 | 55,296 to 3,000,320 | 3,000,000 |" in lines
    assert "| Humanoid-v5 | 10M | 1 | 9,994,240 | 10,000,000 |" in lines  # within its grid's spacing, as Table 1
    assert "| Pendulum-v1 | 1M (not every run reached it) | 2 | 100 to 200 | — |" in lines  # not a paper task
    cut = _steps_markdown({("Ant-v5", "3M", 3_000_000): [(1_000_000, 2048)]}, cut=True)
    assert "| Ant-v5 | 3M (the runs cut before it) | 1 | 1,000,000 | 3,000,000 |" in cut


def test_runs_stopped_at_different_steps_also_compare_at_the_common_steps_and_at_any_steps(
        tmp_path: Path, capsys) -> None:
    # PPO stopped at 2,000 steps, flat at 1000; DISC went on to 4,000 and only jumped from 500 to 5000 after 2,000
    ppo = _run(tmp_path / "runs", "ppo", "ppo", "Hopper-v5", 0, [(100 * k, 1000.0) for k in range(1, 21)], 1_000_000)
    disc = _run(tmp_path / "runs", "disc", "disc", "Hopper-v5", 0,
                [(100 * k, 500.0 if k <= 20 else 5000.0) for k in range(1, 41)], 1_000_000)
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "out")]) == 0
    aggregate = (tmp_path / "out" / "aggregate.md").read_text()  # both short of the 1M budget: no aggregate
    assert "No IQM" in aggregate and "P(DISC > PPO)" not in aggregate and "At common steps:" not in aggregate
    assert "| Hopper-v5 | — | DISC: 1 (4,000 steps), PPO: 1 (2,000 steps) | — |" in aggregate

    capsys.readouterr()
    assert main(["table", str(ppo), str(disc), "--at-steps", "common"]) == 0
    out = capsys.readouterr().out
    assert "| Hopper-v5 | DISC | 1 | 2,000 | 500.0 |" in out and "| Hopper-v5 | PPO | 1 | 2,000 | 1000.0 |" in out
    assert out.startswith("Every run cut first at the fewest steps of its task and schedule (--at-steps common): "
                          "Hopper-v5 (1M schedule): 2,000.")
    assert "| 2,000 | 2,000 | not by 2,000 | — |" in out  # not "never": DISC passed PPO's best after the cut
    assert main(["table", str(ppo), str(disc), "--at-steps", "1.5k"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Every run cut first at 1,500 steps (--at-steps).")
    assert "| Hopper-v5 | DISC | 1 | 1,500 | 500.0 |" in out and out.count(" 0.2 min |") == 2  # wall time at row 15
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "cut"), "--at-steps", "common"]) == 0
    assert main(["report", str(tmp_path / "runs"), "--out", str(tmp_path / "cut15"), "--at-steps", "1.5k"]) == 0
    assert (tmp_path / "cut15" / "aggregate.md").read_text().startswith("Every run cut first at 1,500 steps")
    assert "At common steps:" not in (tmp_path / "cut" / "aggregate.md").read_text()  # nothing to cut
    for bad in ("50", "soon", "0"):
        assert main(["table", str(ppo), str(disc), "--at-steps", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 or "usage" in err[0], err
    assert main(["table", str(ppo), "--at-steps", "50"]) == 2
    assert "no evaluation at or before 50 steps" in capsys.readouterr().err


def test_a_row_of_runs_stopped_short_does_not_set_the_common_steps_of_the_rows_that_reached_the_budget(
        tmp_path: Path) -> None:
    # DISC seeds 0 and 1 and PPO seed 0 reached their 4,000-step schedule; DISC seed 2 stopped at 1,000
    rising = [(100 * k, 10.0 * k) for k in range(1, 41)]
    for seed in (0, 1):
        _run(tmp_path / "runs", f"disc_s{seed}", "disc", "Hopper-v5", seed, rising, 4000)
    _run(tmp_path / "runs", "ppo_s0", "ppo", "Hopper-v5", 0, rising, 4000)
    _run(tmp_path / "runs", "disc_s2", "disc", "Hopper-v5", 2, rising[:10], 4000)
    write_report(sorted((tmp_path / "runs").iterdir()), tmp_path / "out", at_steps="common", figures=False)
    table = (tmp_path / "out" / "table1.md").read_text()
    assert table.splitlines()[0].endswith("(--at-steps common): Hopper-v5 (4,000 schedule): 4,000."), table
    rows = {line.split(" | ")[1]: line for line in table.split("\n\n")[1].splitlines() if line.startswith("| Hop")}
    disc, ppo = rows["DISC (schedule 4,000)"], rows["PPO (schedule 4,000)"]
    assert "| 2 | 4,000 | 400.0 ± 0.0 |" in disc and "| 1 | 4,000 | 400.0 |" in ppo  # not cut at 1,000
    assert "| 1 | 1,000 | 100.0 |" in rows["DISC (schedule 4,000) (stopped at 1,000 of 4,000)"]  # whole, on its own


def test_the_common_steps_respect_sparser_grids(tmp_path: Path, capsys) -> None:
    from discrl.analysis.report import aggregate_markdown

    # every run at the budget, PPO evaluated every 5th iteration: its last point 8,192 steps before DISC's
    disc = _run(tmp_path, "disc", "disc", "Hopper-v5", 0, [(2048 * k, 3000.0) for k in range(1, 490)], 1_000_000)
    ppo = _run(tmp_path, "ppo", "ppo", "Hopper-v5", 0, [(10240 * k, 1000.0) for k in range(1, 98)], 1_000_000)
    assert "At common steps:" not in aggregate_markdown(group_by_settings([disc, ppo]))[0]
    # a peer's run on its own 300k schedule, stopped at 20k: compared with nothing on the paper's schedule
    peer_short = _run(tmp_path, "sac", "ppo", "Hopper-v5", 1, [(2048 * k, 300.0) for k in range(1, 11)], 300_000)
    peer_done = _run(tmp_path, "trpo", "ppo", "Hopper-v5", 2, [(2048 * k, 900.0) for k in range(1, 148)], 300_000)
    text = aggregate_markdown(group_by_settings([disc, ppo, peer_short, peer_done]))[0]
    assert "(Hopper-v5 (0.3M schedule) at 20,480 steps)" in text and "(1M schedule)" not in text
    # a run on every iteration's grid that stopped short, beside one evaluated every 50th: short by its own grid
    dense = _run(tmp_path, "dense", "disc", "Ant-v5", 0, [(2048 * k, 1.0) for k in range(1, 60)], 3_000_000)
    sparse_ant = _run(tmp_path, "sparse_ant", "ppo", "Ant-v5", 0, [(102_400 * k, 1.0) for k in range(1, 3)], 3_000_000)
    assert "(Ant-v5 (3M schedule) at 120,832 steps)" in aggregate_markdown(group_by_settings([dense, sparse_ant]))[0]
    # 200k and 250k schedules are two settings, not seeds of one (a schedule to two significant digits)
    a = _run(tmp_path, "s200", "disc", "Hopper-v5", 0, [(2048 * k, 1.0) for k in range(1, 11)], 200_000)
    b = _run(tmp_path, "s250", "disc", "Hopper-v5", 1, [(2048 * k, 1.0) for k in range(1, 11)], 250_000)
    assert set(group_by_settings([a, b])) == {("Hopper-v5", "DISC (schedule 0.2M)"),
                                              ("Hopper-v5", "DISC (schedule 0.25M)")}
    # a peer on a grid of 5,000 against 2,048, both stopped before the budget: cut once, it needs no second cut
    peer = _run(tmp_path, "peer", "ppo", "Pendulum-v1", 0, [(5000 * k, 10.0) for k in range(1, 21)], 100_000)
    ours = _run(tmp_path, "ours", "disc", "Pendulum-v1", 0, [(2048 * k, 20.0) for k in range(1, 61)], 100_000)
    capsys.readouterr()
    assert main(["report", str(peer), str(ours), "--out", str(tmp_path / "out"), "--at-steps", "common"]) == 0
    aggregate = (tmp_path / "out" / "aggregate.md").read_text()
    assert "| Pendulum-v1 | 0.1M | 2 | 98,304 to 100,000 | — |" in aggregate and "At common steps:" not in aggregate
    # DISC stopped at 8,192 steps, before PPO's first evaluation (every 5th iteration): no common point
    short = _run(tmp_path, "short", "disc", "Walker2d-v5", 0, [(2048 * k, 5.0) for k in range(1, 5)], 1_000_000)
    sparse = _run(tmp_path, "sparse", "ppo", "Walker2d-v5", 0, [(10240 * k, 7.0) for k in range(1, 30)], 1_000_000)
    text = aggregate_markdown(group_by_settings([short, sparse, disc, ppo]))[0]
    common = text.split("At common steps:")[1]
    assert "left out, with no evaluation by then (a sparser grid): PPO on Walker2d-v5" in common
    assert "| PPO | 1 | 1 |" in common and "| DISC | 2 | 2 |" in common  # Hopper's PPO stays; Walker2d's is left out
    assert main(["table", str(short), str(sparse), "--at-steps", "common"]) == 2
    assert "first evaluation, at 10,240 steps, comes after 8,192" in capsys.readouterr().err


@pytest.mark.parametrize(("text", "steps"), [("1M", 1_000_000), ("300k", 300_000), ("1e6", 1_000_000),
                                             ("1.005k", 1005), (" Common ", "common"), ("2048", 2048)])
def test_at_steps_reads_suffixes_and_rounds(text: str, steps: int | str) -> None:
    from discrl.cli.common import at_steps

    assert at_steps(text) == steps


@pytest.mark.parametrize("text", ["0", "-5", "0.4", "inf", "nan", "k", "soon", "1e400"])
def test_at_steps_refuses_what_is_not_a_number_of_steps(text: str) -> None:
    import argparse

    from discrl.cli.common import at_steps

    with pytest.raises(argparse.ArgumentTypeError):
        at_steps(text)


def test_seeds_of_one_group_that_share_no_steps_are_one_line_not_a_traceback(tmp_path: Path, capsys) -> None:
    """Seed 1 was evaluated every 5th iteration and seed 0 stopped before its first evaluation: their
    curves have no common grid, so table, report and plot each say so in one line and exit with status 2."""
    a = _run(tmp_path / "runs", "s0", "disc", "Pendulum-v1", 0, [(2048, 1.0), (4096, 2.0)], schedule=40960)
    b = _run(tmp_path / "runs", "s1", "disc", "Pendulum-v1", 1, [(10240, 3.0), (20480, 4.0)], schedule=40960)
    for args in (["table", str(a), str(b)], ["report", str(tmp_path / "runs"), "--out", str(tmp_path / "r")],
                 ["plot", str(a), str(b), "-o", str(tmp_path / "c.png")]):
        assert main(args) == 2, args
        err = capsys.readouterr().err
        assert "share no steps" in err and f"{a} from 2,048 to 4,096" in err and err.count("\n") == 1, err
    assert not (tmp_path / "c.png").exists()


def test_a_run_without_evaluations_yet_is_left_out_with_a_warning_and_a_folder_that_is_no_run_refused(
        tmp_path: Path, capsys) -> None:
    a = _run(tmp_path, "a", "disc", "Pendulum-v1", 0, [(100 * k, float(k)) for k in range(1, 12)])
    starting = tmp_path / "starting"  # config.json written, no evaluation yet (as before its first row)
    starting.mkdir()
    (starting / "config.json").write_text((a / "config.json").read_text())
    assert main(["table", str(a), str(starting)]) == 0
    captured = capsys.readouterr()
    assert f"{starting} has no evaluation yet; left out" in captured.err and "| Pendulum-v1 | DISC" in captured.out
    (tmp_path / "empty").mkdir()
    assert main(["table", str(a), str(tmp_path / "empty")]) == 2
    assert "is not a run folder" in capsys.readouterr().err


@pytest.mark.parametrize("against", ["steps", "wall"])
def test_a_seed_past_its_group_s_common_steps_goes_on_as_a_thin_line_of_its_own_average(
        tmp_path: Path, against: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from discrl.analysis.plotting import _curve

    short = _run(tmp_path, "s0", "disc", "Pendulum-v1", 0, [(100 * k, float(k)) for k in range(1, 16)])
    long = _run(tmp_path, "s1", "disc", "Pendulum-v1", 1, [(100 * k, 2.0 * k) for k in range(1, 31)])
    fig, ax = plt.subplots()
    _curve(ax, "DISC", [short, long], "Pendulum-v1", 10, against)
    mean, thin = ax.get_lines()[0], ax.get_lines()[1]
    assert mean.get_xdata()[-1] == (1500 if against == "steps" else 15 / 60)  # the shorter seed's last step
    # the longer seed's own 10-point average, from the last shared step (1,500) to its end (3,000)
    steps = [100 * k for k in range(15, 31)]
    assert list(thin.get_xdata()) == (steps if against == "steps" else [k / 60 for k in range(15, 31)])
    assert list(thin.get_ydata()) == pytest.approx([2.0 * (k - 4.5) for k in range(15, 31)])
    assert thin.get_linewidth() < mean.get_linewidth()
    ax.clear()
    _curve(ax, "DISC", [long], "Pendulum-v1", 10, against)  # one seed: its own line, nothing more
    assert [line.get_xdata()[-1] for line in ax.get_lines()][0] == (3000 if against == "steps" else 0.5)
    assert len([line for line in ax.get_lines() if line.get_linewidth() < 1.0]) == 0
    plt.close(fig)


def test_each_seed_draws_a_curve_per_seed_and_the_command_takes_it(tmp_path: Path, capsys, drawn) -> None:
    from discrl.analysis.plotting import curve_groups

    runs = [_run(tmp_path, f"s{seed}", "disc", "Pendulum-v1", seed, [(100 * k, float(k)) for k in range(1, 13)])
            for seed in (0, 1)]
    ppo = _run(tmp_path, "ppo", "ppo", "Pendulum-v1", 0, [(100 * k, 1.0) for k in range(1, 13)])
    disc, ppos = ("Pendulum-v1", "DISC (schedule 1,200)"), ("Pendulum-v1", "PPO (schedule 1,200)")
    assert curve_groups([*runs, ppo]) == {disc: runs, ppos: [ppo]}
    assert curve_groups([*runs, ppo], each_seed=True) == {
        (disc[0], f"{disc[1]}, seed 0"): runs[:1], (disc[0], f"{disc[1]}, seed 1"): runs[1:],
        (ppos[0], f"{ppos[1]}, seed 0"): [ppo]}
    assert main(["plot", *map(str, runs), "--each-seed", "-o", str(tmp_path / "seeds.png")]) == 0
    assert main(["plot", *map(str, runs), "-o", str(tmp_path / "mean.png")]) == 0
    assert drawn["seeds.png"][0]["legend"] == [f"{disc[1]}, seed 0", f"{disc[1]}, seed 1"]
    assert drawn["mean.png"][0]["legend"] == [f"{disc[1]} (2 seeds)"]
    assert _is_png(tmp_path / "seeds.png")


def test_a_curve_s_legend_counts_its_seeds_unless_its_label_names_its_one_seed(tmp_path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from discrl.analysis.plotting import _curve

    runs = [_run(tmp_path, f"s{seed}", "disc", "Pendulum-v1", seed, [(100 * k, float(k)) for k in range(1, 13)])
            for seed in (0, 1)]
    fig, ax = plt.subplots()
    _curve(ax, "DISC", runs, "Pendulum-v1", 10)
    _curve(ax, "DISC, seed 0", runs[:1], "Pendulum-v1", 10, count_seeds=False)
    _curve(ax, "DISC, seed 1", runs[1:], "Pendulum-v1", 20, count_seeds=False)  # fewer points than the window
    labels = [line.get_label() for line in ax.get_lines() if not line.get_label().startswith("_")]
    assert labels == ["DISC (2 seeds)", "DISC, seed 0", "DISC, seed 1 (unsmoothed: < 20 points)"]
    plt.close(fig)


def test_a_seed_run_twice_counts_once_the_longest_and_the_others_are_named(tmp_path: Path, drawn) -> None:
    from discrl.analysis.runs import group_by_settings

    points = [(2048 * k, float(k)) for k in range(1, 13)]
    short = _run(tmp_path / "a", "disc_s0", "disc", "Pendulum-v1", 0, points[:6], schedule=2048 * 12)
    long = _run(tmp_path / "b", "disc_s0", "disc", "Pendulum-v1", 0, points, schedule=2048 * 12)
    other = _run(tmp_path / "b", "disc_s1", "disc", "Pendulum-v1", 1, points, schedule=2048 * 12)
    with pytest.warns(UserWarning, match="seed 0: 2 runs of it, counted once") as said:
        groups = group_by_settings([short, long, other])
    assert list(groups.values()) == [[long, other]]
    assert len(said) == 1 and f"(the first on a tie), {long} (left out: {short})" in str(said[0].message)
    with warnings.catch_warnings(record=True) as again:
        warnings.simplefilter("always")
        group_by_settings([short, long, other])
    assert again == []  # said once per process, however often a report groups the runs
    for command in (["table"], ["report", "--out", str(tmp_path / "report")], ["plot", "-o", str(tmp_path / "p.png")]):
        proc = subprocess.run([sys.executable, "-m", "discrl.cli", command[0], str(tmp_path / "a"),
                               str(tmp_path / "b"), *command[1:]], capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0 and ("| 2 |" in proc.stdout or command[0] == "plot")  # two seeds
        assert proc.stderr.splitlines() == [f"discrl: warning: {said[0].message}"]  # the command says it, once
    assert main(["plot", str(tmp_path / "a"), str(tmp_path / "b"), "-o", str(tmp_path / "q.png")]) == 0
    (legend,) = drawn["q.png"][0]["legend"]
    assert legend.endswith("(2 seeds)"), legend  # the longer run of seed 0 and seed 1's
    assert drawn["q.png"][0]["x"][-1] == 2048 * 12


def test_a_report_without_a_task_of_the_paper_says_why_it_has_no_iqm(tmp_path: Path) -> None:
    runs = [_run(tmp_path, f"s{seed}", "disc", "Pendulum-v1", seed, [(100 * k, float(k)) for k in range(1, 13)])
            for seed in (0, 1)]
    written = write_report(runs, tmp_path / "out")
    aggregate = (tmp_path / "out" / "aggregate.md").read_text()
    assert "No IQM: none of the runs that reached their schedule is of a task of the paper's Table 1" in aggregate
    assert "| algorithm | tasks |" not in aggregate and tmp_path / "out" / "profile.png" not in written


def test_the_report_draws_disc_s_variants_of_a_task_side_by_side_as_fig_6_does(tmp_path: Path, drawn) -> None:
    points = [(100 * k, 3000.0) for k in range(1, 13)]
    runs = [_run(tmp_path / "runs", f"disc_{seed}", "disc", "Hopper-v5", seed, points, 1_000_000) for seed in (0, 1)]
    runs.append(_run(tmp_path / "runs", "ppo_0", "ppo", "Hopper-v5", 0, points, 1_000_000))
    write_report(runs, tmp_path / "alike")
    assert "Hopper-v5_ablations.png" not in drawn  # one DISC: no variants to compare
    variant = _run(tmp_path / "runs", "disc_eb", "disc", "Hopper-v5", 0, points, 1_000_000)
    config = json.loads((variant / "config.json").read_text())
    config["settings"]["batch_eps"] = 0.3
    (variant / "config.json").write_text(json.dumps(config))
    figure = tmp_path / "out" / "Hopper-v5_ablations.png"
    assert figure in write_report([*runs, variant], tmp_path / "out") and _is_png(figure)
    (panel,) = drawn["Hopper-v5_ablations.png"]
    assert panel["title"] == "Hopper-v5: DISC and its variants"
    assert panel["legend"] == ["DISC (2 seeds)", "DISC (batch_eps=0.3) (1 seed)"]  # DISC's only, not PPO's


def _run_before_schedules_were_recorded(root: Path, lrs: list[float | str], env: str = "Hopper-v5",
                                        **settings: float) -> Path:
    """A run folder whose config.json has no schedule_timesteps, with the lr of each metrics row."""
    run = root / "old"
    run.mkdir(parents=True)
    settings = {"seed": 0, "n_steps": 2048, "num_envs": 1, "lr": 3e-4, **settings}
    (run / "config.json").write_text(json.dumps({"algo": "disc", "env_id": env, "settings": settings}))
    with (run / "metrics.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["iteration", "global_step", "wall_time", "lr"])
        for i, lr in enumerate(lrs, 1):
            writer.writerow([i, i * 2048, float(i), lr])
    return run


@pytest.mark.parametrize(("n_steps", "num_envs"), [(2048, 1), (512, 4)])
def test_the_schedule_of_a_run_that_did_not_record_it_is_read_off_its_second_lr(tmp_path: Path, n_steps: int,
                                                                                num_envs: int) -> None:
    from discrl.analysis.runs import schedule_label, schedule_of

    # the lr anneals linearly to zero over K iterations: after one, lr (1 - 1/K); K = 73 here
    run = _run_before_schedules_were_recorded(tmp_path, [3e-4, 3e-4 * (1 - 1 / 73), 3e-4 * (1 - 2 / 73)],
                                              n_steps=n_steps, num_envs=num_envs)
    assert schedule_of(run) == 73 * 2048
    assert schedule_label(run) == "0.15M"


@pytest.mark.parametrize("lrs", [[3e-4], [3e-4, ""], [3e-4, 3e-4], [3e-4, 1e-4], [3e-4, 0.5e-4], [3e-4, 4e-4]],
                         ids=["one row", "no lr", "constant lr", "at the floor", "below the floor", "rising lr"])
def test_a_schedule_that_cannot_be_read_off_the_lr_is_the_task_s_budget(tmp_path: Path, lrs: list) -> None:
    from discrl.analysis.runs import schedule_of

    assert schedule_of(_run_before_schedules_were_recorded(tmp_path, lrs)) == 1_000_000  # Hopper's budget
    assert schedule_of(_run_before_schedules_were_recorded(tmp_path / "other", lrs, env="Pendulum-v1")) == 1_000_000


def test_the_lr_floor_a_run_set_is_the_one_its_schedule_is_read_above(tmp_path: Path) -> None:
    from discrl.analysis.runs import schedule_of

    lrs = [1.05e-4, 1.05e-4 * (1 - 1 / 20)]  # K = 20, its second lr below the default floor of 1e-4
    assert schedule_of(_run_before_schedules_were_recorded(tmp_path / "own", lrs, lr=1.05e-4, lr_min=1e-5)) \
        == 20 * 2048
    assert schedule_of(_run_before_schedules_were_recorded(tmp_path / "default", lrs, lr=1.05e-4)) == 1_000_000
    # K = 3 over a floor of 2e-4: its second lr is at the floor already
    run = _run_before_schedules_were_recorded(tmp_path / "floor", [3e-4, 2e-4], lr_min=2e-4)
    assert schedule_of(run) == 1_000_000


def test_a_peer_run_without_an_lr_setting_has_the_task_s_budget(tmp_path: Path) -> None:
    from discrl.analysis.runs import schedule_of

    run = _run_before_schedules_were_recorded(tmp_path, [3e-4, 2e-4])
    config = json.loads((run / "config.json").read_text())
    del config["settings"]["lr"]
    (run / "config.json").write_text(json.dumps(config))
    assert schedule_of(run) == 1_000_000


def _configured(root: Path, name: str, algo: str, env: str, schedule: int | None = 1_000_000, seed: int = 0,
                points: list[tuple[int, float]] | None = None, **settings: object) -> Path:
    """A run folder of ``algo``'s default settings but ``settings``, with its schedule recorded unless None."""
    from discrl.algorithms import ALGORITHMS

    run = _run(root, name, algo, env, seed, points or [(100 * k, float(k)) for k in range(1, 4)])
    config = json.loads((run / "config.json").read_text())
    defaults = ALGORITHMS[algo]().to_dict() if algo in ALGORITHMS else {}
    config["settings"] = {**defaults, "seed": seed, **settings}
    if schedule is None:
        del config["schedule_timesteps"]
    else:
        config["schedule_timesteps"] = schedule
    (run / "config.json").write_text(json.dumps(config))
    return run


def test_a_run_s_label_names_amber_s_eps_b_and_its_task_s_keyword_arguments_in_key_order(tmp_path: Path) -> None:
    from discrl.analysis.runs import run_label

    amber = _configured(tmp_path, "amber", "ppo-amber", "Hopper-v5", batch_eps=0.2,
                        env_kwargs={"reset_noise_scale": 0.1, "ctrl_cost_weight": 0.01})
    assert run_label(amber) == ('Hopper-v5 {"ctrl_cost_weight": 0.01, "reset_noise_scale": 0.1}',
                                "PPO-AMBER (eps_b=0.2)")
    assert run_label(_configured(tmp_path, "disc", "disc", "Hopper-v5", env_kwargs={})) == ("Hopper-v5", "DISC")
    assert run_label(_configured(tmp_path, "other", "my-algo", "Hopper-v5")) == ("Hopper-v5", "my-algo")


def test_a_group_s_note_leaves_out_what_its_label_shows_and_the_evaluation_cadence(tmp_path: Path) -> None:
    amber = _configured(tmp_path, "amber", "ppo-amber", "Hopper-v5", batch_eps=0.2, eval_interval=7,
                        env_kwargs={"ctrl_cost_weight": 0.01})
    disc = _configured(tmp_path, "disc", "disc", "Hopper-v5", batch_eps=0.3, eval_interval=7)
    other = _configured(tmp_path, "other", "my-algo", "Hopper-v5")  # an algorithm this discrl does not know
    pendulum = _configured(tmp_path, "pendulum", "ppo", "Pendulum-v1")  # 1M: the budget of a task outside the paper
    assert set(group_by_settings([amber, disc, other, pendulum])) == {
        ('Hopper-v5 {"ctrl_cost_weight": 0.01}', "PPO-AMBER (eps_b=0.2)"), ("Hopper-v5", "DISC (batch_eps=0.3)"),
        ("Hopper-v5", "my-algo"), ("Pendulum-v1", "PPO")}


def test_a_group_of_a_run_that_did_not_record_its_schedule_names_the_one_read_off_its_lr(tmp_path: Path) -> None:
    run = _run_before_schedules_were_recorded(tmp_path, [3e-4, 3e-4 * (1 - 1 / 73)])
    with (run / "eval.csv").open("w") as f:
        f.write("global_step,iteration,eval_return,episode_returns\n2048,1,5.0,5.0\n")
    assert set(group_by_settings([run])) == {("Hopper-v5", "DISC (schedule 0.15M)")}


@pytest.mark.parametrize(("env", "settings", "recorded", "schedule"), [
    ("Hopper-v5", {"n_steps": 2048, "num_envs": 1}, 999_500, 1_000_000),  # 488 iterations, as 1M has
    ("Hopper-v5", {}, 999_500, 1_000_000),  # a peer's: 2,048 steps an iteration
    ("Hopper-v5", {}, 1_002_000, 1_002_000),  # 489 iterations
    ("Hopper-v5", {"n_steps": 1024, "num_envs": 1}, 1_000_900, 1_000_900),  # 977 iterations of 1,024, not 976
    ("Hopper-v5", {"n_steps": 2048, "num_envs": 2}, 1_002_000, 1_000_000),  # 244 iterations of 4,096
    ("HalfCheetah-v5", {}, 2_999_500, 3_000_000),  # its budget is 3M
    ("Pendulum-v1", {"n_steps": 101, "num_envs": 1}, 999_950, 1_000_000),  # 9,900 iterations, as 1M has
], ids=["paper settings", "peer", "one more iteration", "half the steps", "two envs", "3M budget", "other task"])
def test_a_recorded_schedule_that_anneals_as_the_task_s_budget_is_the_budget(tmp_path: Path, env: str,
                                                                             settings: dict, recorded: int,
                                                                             schedule: int) -> None:
    from discrl.analysis.runs import schedule_of

    run = _run(tmp_path, "r", "sb3-sac", env, 0, [(100, 1.0)], schedule=recorded)
    config = json.loads((run / "config.json").read_text())
    config["settings"] = {"seed": 0, **settings}
    (run / "config.json").write_text(json.dumps(config))
    assert schedule_of(run) == schedule


@pytest.mark.parametrize(("schedule", "label"), [(99_999, "99,999"), (100_000, "0.1M"), (1_050_001, "1.1M"),
                                                 (2_000_000, "2M")])
def test_a_schedule_is_spelt_to_two_significant_digits_from_100_000_steps(tmp_path: Path, schedule: int,
                                                                           label: str) -> None:
    from discrl.analysis.runs import schedule_label

    assert schedule_label(_configured(tmp_path, "r", "ppo", "Pendulum-v1", schedule=schedule)) == label


def test_the_paper_s_figure_is_given_for_its_settings_at_its_budget_only(tmp_path: Path) -> None:
    from discrl.analysis.runs import paper_figure

    def figure(algo: str, schedule: int | None = 1_000_000, env: str = "Hopper-v5", **settings: object) -> str | None:
        return paper_figure(_configured(tmp_path / str(len(list(tmp_path.iterdir()))), "r", algo, env, schedule,
                                        **settings))

    assert figure("disc") == "3570.40 ± 227.53 (1M)"
    assert figure("disc", eval_interval=7) == "3570.40 ± 227.53 (1M)"  # evaluated more sparsely: the same curve
    assert figure("disc", schedule=None) == "3570.40 ± 227.53 (1M)"  # from before schedules were recorded
    assert figure("disc", schedule=500_000) is None
    assert figure("disc", batch_eps=0.3) is None  # DISC's batch_eps is one of its settings
    assert figure("disc", clip_eps=0.8) is None
    assert figure("ppo-amber", batch_eps=0.2) == "2445.57 (1M)"  # Table 1 has eps_b = 0.1 and 0.2
    assert figure("sb3-sac") == "3322.59 (1M)"  # a peer's figure is in Table 2
    assert figure("sb3-sac", env="HalfCheetah-v5", schedule=3_000_000) == "14817.63 (3M)"
    assert figure("sb3-ppo") is None  # PPO (SB3) has no column of its own
    assert figure("my-algo") is None


def test_a_peer_s_paper_column_is_its_algorithm_s_and_ours_are_their_labels() -> None:
    from discrl.analysis.runs import paper_column

    assert [paper_column(label) for label in ("SAC (SB3)", "TRPO (sb3-contrib)", "DISC", "PPO (SB3)", "other")] \
        == ["SAC", "TRPO", "DISC", "PPO (SB3)", "other"]


def test_wall_time_is_that_of_the_last_metrics_row_at_or_before_the_steps(tmp_path: Path) -> None:
    from discrl.analysis.runs import wall_time

    run = _run(tmp_path, "r", "disc", "Pendulum-v1", 0, [(100, 1.0), (200, 2.0), (300, 3.0)])
    with (run / "metrics.csv").open("w", newline="") as f:
        f.write("iteration,global_step,wall_time,lr\n1,100,10.5,3e-4\n2,200,20.5,3e-4\n3,300,,3e-4\n4,400,40.5,\n")
    assert wall_time(run) == 40.5
    assert wall_time(run, at_steps=200) == 20.5
    assert wall_time(run, at_steps=350) == 20.5  # the row at 300 has no wall time
    assert math.isnan(wall_time(run, at_steps=50))


def test_rows_with_an_empty_cell_in_a_column_read_are_skipped(tmp_path: Path) -> None:
    from discrl.analysis.runs import read_eval, read_metrics

    run = _run(tmp_path, "r", "disc", "Pendulum-v1", 0, [(100, 1.0)])
    (run / "eval.csv").write_text("global_step,iteration,eval_return,episode_returns\n"
                                  "100,1,1.5,1.5\n200,2,,\n300,3,3.5,3.5\n")
    steps, returns = read_eval(run)
    assert steps.tolist() == [100.0, 300.0] and returns.tolist() == [1.5, 3.5]
    (run / "metrics.csv").write_text("iteration,global_step,wall_time,lr\n1,100,1.0,\n2,200,2.0,3e-4\n")
    steps, lrs = read_metrics(run, "lr")
    assert steps.tolist() == [200.0] and lrs.tolist() == [3e-4]


def test_find_runs_takes_every_path_and_a_run_folder_given_is_that_run_alone(tmp_path: Path) -> None:
    from discrl.analysis.runs import find_runs

    a = _run(tmp_path, "a", "disc", "Pendulum-v1", 0, [(100, 1.0)])
    b = _run(tmp_path, "b", "disc", "Pendulum-v1", 1, [(100, 1.0)])
    _run(a, "copy", "disc", "Pendulum-v1", 2, [(100, 1.0)])  # a run folder kept inside another
    assert find_runs([a, b]) == [a, b]
    assert find_runs([b, a]) == [b, a]
    assert find_runs([tmp_path]) == [a, a / "copy", b]


def test_a_seed_run_again_counts_once_the_longest_the_first_on_a_tie_with_one_warning(tmp_path: Path) -> None:
    def seed_run(name: str, seed: int, steps: list[int], returns: list[float] | None = None) -> Path:
        returns = returns or [float(len(steps) - i) for i in range(len(steps))]  # falling: the longest ends lowest
        return _configured(tmp_path, name, "disc", "Pendulum-v1", seed=seed, points=list(zip(steps, returns)))

    # seed 0: b and c reach step 500, b first; a's second evaluation is its latest but not its furthest
    runs = [seed_run("a", 0, [100, 400, 300]), seed_run("b", 0, [100, 200, 500]), seed_run("c", 0, [500]),
            seed_run("d", 1, [100, 200, 300]), seed_run("e", 1, [100, 200, 600]), seed_run("f", 2, [100])]
    with pytest.warns(UserWarning) as caught:
        groups = group_by_settings(runs)
        assert group_by_settings(runs) == groups  # a report groups the same runs many times: said once
    assert groups == {("Pendulum-v1", "DISC"): sorted([runs[1], runs[4], runs[5]])}
    assert [str(w.message) for w in caught] == [
        f"Pendulum-v1 DISC, seed 0: 3 runs of it, counted once: the longest (the first on a tie), {runs[1]} "
        f"(left out: {runs[0]}, {runs[2]})",
        f"Pendulum-v1 DISC, seed 1: 2 runs of it, counted once: the longest (the first on a tie), {runs[4]} "
        f"(left out: {runs[3]})"]


@pytest.mark.skipif(hasattr(runs_module, "x__warn_once__mutmut_orig"),
                    reason="mutmut's copy of runs.py calls through trampolines, frames that stacklevel counts")
def test_the_warning_of_a_seed_run_again_points_at_the_caller_of_group_by_settings(tmp_path: Path) -> None:
    runs = [_configured(tmp_path, name, "disc", "Pendulum-v1", seed=5) for name in ("a", "b")]
    with pytest.warns(UserWarning, match="2 runs of it") as caught:
        group_by_settings(runs)
    assert [w.filename for w in caught] == [__file__]


def test_a_seed_s_run_without_evaluations_counts_as_none_reached(tmp_path: Path) -> None:
    at_zero = _configured(tmp_path, "a", "disc", "Pendulum-v1", points=[(0, 1.0)])  # evaluated before training
    empty = _configured(tmp_path, "b", "disc", "Pendulum-v1")
    (empty / "eval.csv").write_text("global_step,iteration,eval_return,episode_returns\n")
    with pytest.warns(UserWarning, match="2 runs of it"):
        assert group_by_settings([at_zero, empty]) == {("Pendulum-v1", "DISC"): [at_zero]}
    later = _configured(tmp_path, "c", "disc", "Pendulum-v1", seed=1)
    empty_first = _configured(tmp_path, "d", "disc", "Pendulum-v1", seed=1)
    (empty_first / "eval.csv").write_text("global_step,iteration,eval_return,episode_returns\n")
    with pytest.warns(UserWarning, match="2 runs of it"):
        assert group_by_settings([empty_first, later]) == {("Pendulum-v1", "DISC"): [later]}


def test_the_warning_of_a_seed_run_again_points_outside_runs_py(tmp_path: Path) -> None:
    runs = [_configured(tmp_path, name, "disc", "Pendulum-v1", seed=6) for name in ("a", "b")]
    with pytest.warns(UserWarning, match="2 runs of it") as caught:
        group_by_settings(runs)
    assert [Path(w.filename) == Path(runs_module.__file__) for w in caught] == [False]


def test_table_2_says_where_each_peer_wins_over_the_columns_that_ran_here_beside_the_paper() -> None:
    from discrl.analysis.table2 import winners_markdown

    def row(env: str, label: str, score: float, paper: bool = True) -> dict:
        return {"env": env, "algorithm": label, "max_average_return": score, "paper": paper}

    assert winners_markdown([row("Hopper-v5", "DISC", 3500.0)]).startswith("No task has DISC and a peer")
    rows = [row("Hopper-v5", "DISC", 3000.0), row("Hopper-v5", "SAC (SB3)", 3400.0),
            row("Hopper-v5", "ACKTR (discrl)", 1000.0), row("Walker2d-v5", "DISC", 4700.0),
            row("Walker2d-v5", "SAC (SB3)", 4000.0), row("Walker2d-v5", "TD3 (SB3)", 9999.0, paper=False),
            row("Ant-v5", "SAC (SB3)", 5000.0)]  # Ant has no DISC run: not ranked
    text = winners_markdown(rows)
    assert "- **Hopper-v5**: ours SAC 3,400 > DISC 3,000 > ACKTR 1,000; the paper's DISC 3,570 > SAC 3,323 > " \
           "ACKTR 3,004" in text
    assert "- **Walker2d-v5**: ours DISC 4,700 > SAC 4,000;" in text and "TD3" not in text  # not the paper's settings
    assert "Ant-v5" not in text
    assert "- SAC beats DISC on 1 of 2 task(s) here (Hopper-v5), on 0 in the paper." in text
    assert "- ACKTR beats DISC on 0 of 1 task(s) here, on 0 in the paper." in text
