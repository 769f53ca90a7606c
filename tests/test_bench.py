"""The benchmarks' own arithmetic and smoke runs of their code paths (``python -m bench.*``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench import ab, eval_share, gpu
from bench.harness import REPO, median_run
from bench.sections.arithmetic import flops_per_sample
from bench.sections.iteration import trainer_iteration


def test_flops_per_sample_counts_both_networks_forward_and_backward() -> None:
    actor = 348 * 64 + 64 * 64 + 64 * 17
    critic = 348 * 64 + 64 * 64 + 64 * 1
    assert flops_per_sample(348, 17) == 3 * 2 * (actor + critic) == 323_328
    assert flops_per_sample(11, 3) == 59_136


def test_median_run_keeps_a_whole_round() -> None:
    runs = [{"wall_s": 3.0, "tag": "a"}, {"wall_s": 1.0, "tag": "b"}, {"wall_s": 2.0, "tag": "c"}]
    assert median_run(runs)["tag"] == "c"
    assert median_run(runs[:1])["tag"] == "a"


def test_trainer_iteration_draws_64_samples_per_stored_copy(monkeypatch) -> None:  # noqa: ANN001
    import discrl.training.update

    drawn: list[set[int]] = []  # each gradient step's minibatch sizes, over its fields
    step = discrl.training.update.step

    def counted(s, policy, optimizer, mb, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        drawn.append({len(v) for v in mb.values() if v.ndim})
        return step(s, policy, optimizer, mb, *args, **kwargs)

    monkeypatch.setattr(discrl.training.update, "step", counted)
    res = trainer_iteration("Hopper-v5", batches=2, update_repeats=1, prepare_repeats=1)
    assert res["batches_used"] == 2  # copies of one batch all pass the inclusion rule
    assert res["samples_per_step"] == 128 and drawn == [{128}] * 320  # 10 epochs of 32 steps, 64 samples a copy
    assert res["step_s"] == pytest.approx(res["update_s"] / len(drawn))  # the update's time per gradient step


def test_gpu_bench_runs_its_comparison_on_two_cpu_trainers(tmp_path: Path) -> None:
    """bench.gpu with ``--device cpu``: the code path a GPU run takes, with two CPU workloads that must agree."""
    argv = ["--device", "cpu", "--env", "Hopper-v5", "--batches", "2", "--repeats", "1", "--iterations", "1",
            "--threads", "1", "--out", str(tmp_path)]
    assert gpu.main(argv) == 0
    results = json.loads((tmp_path / "gpu.json").read_text())
    (row,) = results["iterations"]
    assert row["cpu"]["samples_per_step"] == row["device"]["samples_per_step"] == 128
    assert row["parity"]["weights_after_epoch"] == 0.0  # the same arithmetic on the same device: bit for bit
    assert row["parity"]["weights_moved"] > 1e-6  # and the epoch did train
    assert row["parity"]["advantages"] == row["parity"]["targets"] == 0.0
    assert row["cpu"]["update_s"] > 0 and results["end_to_end"]["device"]["steps_per_s"] > 0
    assert "| 2 | 128 |" in (tmp_path / "gpu.md").read_text()


@pytest.mark.filterwarnings("ignore:resuming at step:RuntimeWarning")  # Pendulum's episodes cannot be saved
def test_eval_share_reads_a_checkpoint_and_writes_its_table(tmp_path: Path) -> None:
    from discrl import PPO

    model = PPO("Pendulum-v1", seed=0, n_steps=256, epochs=1, grad_steps=2, minibatch_size=16, eval_episodes=2,
                eval_max_steps=400)
    model.learn(256)
    model.save(tmp_path / "latest.pt", include_replay=True)
    model.close()
    out = tmp_path / "share.md"
    assert eval_share.main([str(tmp_path / "latest.pt"), "--iterations", "1", "--rounds", "1", "--out", str(out)]) == 0
    row = [line for line in out.read_text().splitlines() if line.startswith("| ppo Pendulum-v1")]
    assert len(row) == 1 and row[0].count("|") == 6 and "%" in row[0]  # name, two timings, share, per round


def test_ab_timing_script_times_the_working_tree() -> None:
    """bench.ab's timing script in a fresh process, importing discrl from this checkout's src."""
    result = ab.time_revision(REPO / "src", "ppo", "Pendulum-v1", iterations=1)
    assert result["timesteps"] == 2048 and result["steps_per_s"] > 0
    assert Path(result["discrl"]).resolve().is_relative_to(REPO / "src")


def test_ab_table_reports_medians_spreads_and_the_ratio() -> None:
    rates = {"disc": {"A": [100.0, 300.0, 200.0], "B": [250.0, 150.0, 300.0]}}
    assert ab.rows(rates) == [["disc", "200", "100-300", "250", "150-300", "1.250"]]


def test_speed_runs_the_sections_asked_for_and_those_they_need_and_writes_both_reports(tmp_path: Path) -> None:
    from bench import speed

    assert speed.wanted(["discrl"]) == ["raw_env", "sb3_ppo", "discrl"]
    assert speed.wanted(None) == list(speed.SECTIONS)
    assert speed.main(["--quick", "--sections", "gae_v", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "benchmarks.json").read_text())
    assert report["quick"] is True and "gae_v" in report and "raw_env" not in report
    markdown = (tmp_path / "benchmarks.md").read_text()
    assert markdown.startswith("# Speed benchmarks") and "(quick mode: 1 iteration, fewer repeats)" in markdown


def test_checkpoint_io_measures_a_write_and_a_read_and_rewrites_only_the_latest_figures(tmp_path: Path) -> None:
    import subprocess
    import sys

    out = tmp_path / "checkpoint_io.md"
    out.write_text("# Checkpoint I/O\n\nwhat the figures mean\n\n## The latest run of the benchmark\n\nold figures\n")
    done = subprocess.run([sys.executable, "-m", "bench.checkpoint_io", "--rows", "2000", "--out", str(out)],
                          capture_output=True, text=True, cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr
    text = out.read_text()
    assert text.startswith("# Checkpoint I/O\n\nwhat the figures mean\n\n## The latest run of the benchmark\n\n")
    assert "old figures" not in text and "`python -m bench.checkpoint_io --rows 2000`" in text
    rows = {line.split("|")[1].strip(): line.split("|")[2:-1] for line in text.splitlines()
            if line.startswith("| write |") or line.startswith("| read |")}
    state_mib = 2000 * (2 * 348 * 8 + 17 * 4 + 3 * 4) / 2**20  # two float64 observations, a float32 action, flags
    assert set(rows) == {"write", "read"}
    assert float(rows["write"][0]) == pytest.approx(state_mib, abs=0.6)
    assert float(rows["read"][0]) >= float(rows["write"][0])  # the file: the arrays and the rest of the state


@pytest.mark.slow
def test_peers_times_a_run_past_its_warm_up_and_writes_its_table(tmp_path: Path) -> None:
    from bench import peers

    peers.main(["--envs", "Pendulum-v1", "--algos", "ppo", "acktr", "--rows", "1", "--out", str(tmp_path)])
    results = json.loads((tmp_path / "peers_speed.json").read_text())["results"]
    assert results["ppo Pendulum-v1"]["steps"] == 2 * 2048 and results["ppo Pendulum-v1"]["steps_per_second"] > 0
    assert results["acktr Pendulum-v1"]["steps"] == 2 * 2500  # a row is ACKTR's batch of 2,500 steps
    table = (tmp_path / "peers_speed.md").read_text()
    assert "| ppo | Pendulum-v1 |" in table and "| acktr | Pendulum-v1 |" in table


def test_the_table_2_grid_costs_each_task_at_its_budget_at_the_rate_of_the_task_or_its_stand_in() -> None:
    from bench.peers import grid_cost

    algos = {"DISC": "disc", "DDPG": "sb3-ddpg", "TRPO": "sb3-trpo", "ACKTR": "acktr", "Trust-PCL": "trust-pcl",
             "SQL": "sql", "TD3": "sb3-td3", "SAC": "sb3-sac"}
    rates = {(a, env): rate for a in algos.values() for env, rate in (("Hopper-v5", 100.0), ("Humanoid-v5", 50.0))}
    rates[("disc", "Ant-v5")] = 1e9  # measured on the task itself: its own rate, not Humanoid-v5's
    lines = grid_cost(rates)
    small, large = (1 + 1 + 3) * 1e6 / 100 / 3600, (3 + 10 + 10) * 1e6 / 50 / 3600  # Hopper's tasks, Humanoid's
    sac = next(line for line in lines if line.startswith("| SAC |")).split(" | ")
    assert float(sac[2]) == pytest.approx(small + large, abs=0.05) and sac[3].startswith("55.6 (Humanoid-v5)")
    disc = next(line for line in lines if line.startswith("| DISC |")).split(" | ")
    assert float(disc[2].replace(",", "")) == pytest.approx(small + large - 3e6 / 50 / 3600, abs=0.05)
    assert lines[-1].startswith("The grid (48 runs, 1 seed(s))") and "cluster with 48 free cores" in lines[-1]
    whole = grid_cost(rates, whole={("sb3-sac", "Humanoid-v5"): 100.0})  # a whole run's hours win over the rate
    sac = next(line for line in whole if line.startswith("| SAC |")).split(" | ")
    assert float(sac[2]) == pytest.approx(small + large - 10e6 / 50 / 3600 + 100, abs=0.05)
    assert sac[3] == "100.0 (Humanoid-v5)" and sac[4] == "Humanoid |" and "longest run's 100 hours" in whole[-1]
    del rates[("sql", "Humanoid-v5")]
    lines = grid_cost(rates, seeds=5)
    assert "| SQL | sql | not measured on Hopper-v5 and Humanoid-v5 |" in "\n".join(lines)
    assert lines[-1].startswith("The 7 columns measured (210 runs, 5 seed(s))")


def test_the_grid_takes_whole_runs_only_at_the_paper_s_budget_with_its_settings() -> None:
    from bench.peers import committed_hours

    hours = committed_hours(Path(__file__).resolve().parents[1] / "docs" / "results")
    assert 0.1 < hours[("disc", "Hopper-v5")] < 1  # 1M steps at 936 and 1,028 steps/s
    assert hours[("disc", "Humanoid-v5")] > 5  # 10M steps; not the ablations stopped at 2M, nor the 1M schedule
    assert ("sb3-sac", "Hopper-v5") not in hours  # its committed run has a 300k schedule
