"""experiments/campaign.sh and peers.sh: which sweeps they start (the sweeps themselves replaced by echo)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def _fake_discrl(tmp_path: Path, then: str = "") -> Path:
    """A `discrl` whose `status` is the real one and whose `sweep` prints its arguments, then runs ``then``
    (bash: e.g. a `case "$*"` that fails some sweeps)."""
    fake = tmp_path / "discrl"
    fake.write_text(f'#!/usr/bin/env bash\nif [ "$1" = status ]; then exec {sys.executable} -m discrl.cli "$@"; fi\n'
                    f'echo "SWEEP $*"\n{then}\n')
    fake.chmod(0o755)
    return fake


def _committed_peer(folder: Path, algo: str, steps: int, env_id: str = "Hopper-v5", schedule: int = 300_000,
                    target: int = 300_000) -> None:
    """A committed copy of a run (by default a peer's 300k-step run on Hopper-v5) whose last row is at ``steps``."""
    folder.mkdir(parents=True)
    config = {"algo": algo, "env_id": env_id, "seed": 0, "schedule_timesteps": schedule,
              "target_timesteps": target, "settings": {"n_steps": 2048}}
    (folder / "config.json").write_text(json.dumps(config))
    rows = "".join(f"{k},{2048 * k},{k}.0\n" for k in range(1, steps // 2048 + 1))
    (folder / "metrics.csv").write_text("iteration,global_step,wall_time\n" + rows)
    (folder / "eval.csv").write_text("global_step,iteration,eval_return\n")


def _run(script: str, tmp_path: Path, **env: str) -> list[str]:
    out = subprocess.run(["bash", str(EXPERIMENTS / script)], env={**os.environ, **env}, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    return [line for line in out.splitlines() if line.startswith("SWEEP")]


def test_peers_sh_skips_the_runs_whose_committed_copy_reached_300k(tmp_path: Path) -> None:
    committed = tmp_path / "committed"
    _committed_peer(committed / "sb3-sac_Hopper-v5_s0", "sb3-sac", 299_008)  # done: a peer's last whole row
    _committed_peer(committed / "sb3-td3_Hopper-v5_s0", "sb3-td3", 249_856)  # stopped short of it
    sweeps = _run("peers.sh", tmp_path, PEERS_OUT=str(tmp_path / "peers"), PEERS_GROUPS="off",
                  COMMITTED=str(committed), DISCRL=str(_fake_discrl(tmp_path)))
    assert len(sweeps) == 2
    assert "--algo sb3-ddpg sb3-td3 --env Hopper-v5" in sweeps[0]  # SAC's committed copy is done
    assert "--algo sb3-sac sb3-ddpg sb3-td3 --env Humanoid-v5" in sweeps[1]  # nothing committed there


def test_campaign_sh_runs_the_ten_million_step_tasks_in_the_order_asked(tmp_path: Path) -> None:
    fake = str(_fake_discrl(tmp_path))
    flags = {"avx512": "flags\t\t: fpu sse4_2 avx2 avx512f avx512dq\n", "avx2": "flags\t\t: fpu sse4_2 avx2 fma\n"}
    orders = {"avx512": "HumanoidStandup-v5 Humanoid-v5", "avx2": "Humanoid-v5 HumanoidStandup-v5"}
    for cpu, text in flags.items():  # both branches, whatever this machine's CPU
        (tmp_path / cpu).write_text("processor\t: 0\n" + text)
        default = _run("campaign.sh", tmp_path, CAMPAIGN=str(tmp_path / "c"), STAGES="2", DISCRL=fake,
                       COMMITTED=str(tmp_path / "none"), CPUINFO=str(tmp_path / cpu))
        assert len(default) == 1 and f"--env {orders[cpu]} --seeds 0 --jobs 2" in default[0], (cpu, default)
        assert "--timesteps 10000000 --set eval_interval=5" in default[0]
    asked = _run("campaign.sh", tmp_path, CAMPAIGN=str(tmp_path / "c"), STAGES="2", DISCRL=fake,
                 COMMITTED=str(tmp_path / "none"), TEN_M_ENVS="HumanoidStandup-v5")
    assert len(asked) == 1 and "--env HumanoidStandup-v5 --seeds 0" in asked[0]


def test_campaign_sh_skips_a_sweep_only_when_every_run_of_it_has_a_finished_committed_copy(tmp_path: Path) -> None:
    committed = tmp_path / "committed"
    ablation = {"env_id": "Humanoid-v5", "schedule": 10_000_000, "target": 2_000_000}  # --stop-after 2M
    _committed_peer(committed / "ablation_eb0" / "runs" / "disc_Humanoid-v5_s0", "disc", 2_000_896, **ablation)
    _committed_peer(committed / "ablation_rawactions" / "runs" / "disc_Humanoid-v5_s0", "disc", 1_173_504,
                    **ablation)
    ant = {"env_id": "Ant-v5", "schedule": 3_000_000, "target": 3_000_000}
    for run in ("disc_Ant-v5_s0", "disc_Ant-v5_s1", "ppo_Ant-v5_s0"):  # ppo_Ant-v5_s1 missing
        _committed_peer(committed / "ant" / "runs" / run, run.split("_")[0], 3_000_320, **ant)
    for run in ("ant_amber_eb0.1", "ant_amber_eb0.2"):
        _committed_peer(committed / run / "runs" / "ppo-amber_Ant-v5_s0", "ppo-amber", 3_000_320, **ant)
    sweeps = _run("campaign.sh", tmp_path, CAMPAIGN=str(tmp_path / "c"), STAGES="1 5", COMMITTED=str(committed),
                  DISCRL=str(_fake_discrl(tmp_path)))
    outs = [line.rsplit("--out ", 1)[1] for line in sweeps]
    assert outs == [str(tmp_path / "c" / name) for name in ("ant", "ablation_gae", "ablation_kl",
                                                            "ablation_rawactions")]


def test_campaign_sh_item_6_runs_seed_1_with_clipped_and_with_raw_actions_and_ppo_with_raw(tmp_path: Path) -> None:
    committed = tmp_path / "committed"  # seed 0 of the raw actions finished: seed 1 is another run
    _committed_peer(committed / "ablation_rawactions" / "runs" / "disc_Humanoid-v5_s0", "disc", 2_000_896,
                    env_id="Humanoid-v5", schedule=10_000_000, target=2_000_000)
    sweeps = _run("campaign.sh", tmp_path, CAMPAIGN=str(tmp_path / "c"), STAGES="6", COMMITTED=str(committed),
                  DISCRL=str(_fake_discrl(tmp_path)))
    assert len(sweeps) == 3
    assert "--algo ppo --env Humanoid-v5 --seeds 0 --jobs 1" in sweeps[2]
    assert f"--set clip_actions=false --out {tmp_path / 'c' / 'ablation_ppo_rawactions'}" in sweeps[2]
    for line, setting, name in zip(sweeps, ("clip_actions=true", "clip_actions=false"),
                                   ("ablation_clipped", "ablation_rawactions")):
        assert "--algo disc --env Humanoid-v5 --seeds 1 --jobs 1" in line
        assert "--timesteps 10000000 --set eval_interval=5 --stop-after 2000000" in line
        assert f"--set {setting} --out {tmp_path / 'c' / name}" in line


def test_campaign_sh_puts_back_a_run_from_its_packed_folder_when_further_along(tmp_path: Path) -> None:
    resume, live = tmp_path / "resume", tmp_path / "c" / "humanoid10m"
    ten_m = {"env_id": "Humanoid-v5", "schedule": 10_000_000, "target": 10_000_000}
    for algo, steps in (("disc", 20_480), ("ppo", 8_192)):
        copy = resume / "humanoid10m" / f"{algo}_Humanoid-v5_s0"
        _committed_peer(copy, algo, steps, **ten_m)
        (copy / "checkpoints").mkdir()
        (copy / "checkpoints" / "latest.pt").write_text(f"packed {algo}")
    _committed_peer(live / "disc_Humanoid-v5_s0", "disc", 4_096, **ten_m)  # a rerun from nothing, behind the copy
    _committed_peer(live / "ppo_Humanoid-v5_s0", "ppo", 12_288, **ten_m)  # a run here further than its copy,
    with (live / "ppo_Humanoid-v5_s0" / "metrics.csv").open("a") as f:
        f.write("7,1")  # whose last row a kill cut short: the whole rows before it count
    out = subprocess.run(["bash", str(EXPERIMENTS / "campaign.sh")], capture_output=True, text=True, timeout=120,
                         check=True, env={**os.environ, "CAMPAIGN": str(tmp_path / "c"), "STAGES": "2",
                                          "COMMITTED": str(tmp_path / "none"), "RESUME": str(resume),
                                          "DISCRL": str(_fake_discrl(tmp_path)), "TEN_M_ENVS": "Humanoid-v5"}).stdout
    restored = [line for line in out.splitlines() if " restored " in line]
    assert len(restored) == 1 and "disc_Humanoid-v5_s0" in restored[0] and "rows to step 20480" in restored[0]
    assert (live / "disc_Humanoid-v5_s0" / "checkpoints" / "latest.pt").read_text() == "packed disc"
    assert (live / "disc_Humanoid-v5_s0" / "metrics.csv").read_text() == (
        resume / "humanoid10m" / "disc_Humanoid-v5_s0" / "metrics.csv").read_text()
    assert not (live / "ppo_Humanoid-v5_s0" / "checkpoints").exists()  # left as it was
    assert out.index(" restored ") < out.index("SWEEP")  # before the sweep that resumes it


def test_campaign_sh_does_not_put_back_a_run_that_a_process_holds(tmp_path: Path) -> None:
    from discrl.common.locks import FolderLock
    from discrl.training.run_folder import RunPaths

    resume, live = tmp_path / "resume", tmp_path / "c" / "humanoid10m" / "disc_Humanoid-v5_s0"
    ten_m = {"env_id": "Humanoid-v5", "schedule": 10_000_000, "target": 10_000_000}
    copy = resume / "humanoid10m" / "disc_Humanoid-v5_s0"
    _committed_peer(copy, "disc", 20_480, **ten_m)
    (copy / "checkpoints").mkdir()
    (copy / "checkpoints" / "latest.pt").write_text("packed")
    _committed_peer(live, "disc", 4_096, **ten_m)
    with FolderLock(RunPaths(live).lock):  # a run training there now
        out = subprocess.run(["bash", str(EXPERIMENTS / "campaign.sh")], capture_output=True, text=True,
                             timeout=120, check=True,
                             env={**os.environ, "CAMPAIGN": str(tmp_path / "c"), "STAGES": "2",
                                  "COMMITTED": str(tmp_path / "none"), "RESUME": str(resume),
                                  "DISCRL": str(_fake_discrl(tmp_path)), "TEN_M_ENVS": "Humanoid-v5"}).stdout
    assert f"not restored: {live} is in use" in out
    assert not (live / "checkpoints").exists() and "4096" in (live / "metrics.csv").read_text()


def _failing_discrl(tmp_path: Path) -> Path:
    """A fake `discrl` whose `sweep` fails on its Humanoid-v5 runs only."""
    return _fake_discrl(tmp_path, 'case "$*" in *Humanoid-v5*) exit 1 ;; esac')


def test_campaign_sh_says_which_sweeps_failed_goes_on_with_the_rest_and_exits_1(tmp_path: Path) -> None:
    out = subprocess.run(["bash", str(EXPERIMENTS / "campaign.sh")], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "CAMPAIGN": str(tmp_path / "c"), "STAGES": "2 4",
                              "COMMITTED": str(tmp_path / "none"), "DISCRL": str(_failing_discrl(tmp_path)),
                              "TEN_M_ENVS": "Humanoid-v5"})
    assert out.returncode == 1
    failed = [line for line in out.stdout.splitlines() if "sweep failed" in line]
    assert len(failed) == 1 and "(exit 1): --algo disc ppo --env Humanoid-v5" in failed[0]
    assert sum(line.startswith("SWEEP") for line in out.stdout.splitlines()) == 2  # item 4 ran after the failure
    assert "campaign ended with 1 failed sweep(s)" in out.stdout and "campaign complete" not in out.stdout


def test_campaign_sh_with_a_discrl_that_is_not_a_command_does_not_say_complete(tmp_path: Path) -> None:
    out = subprocess.run(["bash", str(EXPERIMENTS / "campaign.sh")], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "CAMPAIGN": str(tmp_path / "c"), "STAGES": "2",
                              "COMMITTED": str(tmp_path / "none"), "DISCRL": str(tmp_path / "no-such-discrl")})
    assert out.returncode == 1 and "sweep failed (exit 127)" in out.stdout
    assert "campaign complete" not in out.stdout


def test_peers_sh_says_which_sweeps_failed_goes_on_with_the_rest_and_exits_1(tmp_path: Path) -> None:
    out = subprocess.run(["bash", str(EXPERIMENTS / "peers.sh")], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PEERS_OUT": str(tmp_path / "peers"), "PEERS_GROUPS": "off",
                              "COMMITTED": str(tmp_path / "none"), "DISCRL": str(_failing_discrl(tmp_path))})
    assert out.returncode == 1
    failed = [line for line in out.stdout.splitlines() if "sweep failed" in line]
    assert len(failed) == 1 and "(exit 1): sb3-sac sb3-ddpg sb3-td3 on Humanoid-v5" in failed[0]
    assert "ended with 1 failed sweep(s)" in out.stdout and "peers' runs done" not in out.stdout


def test_campaign_sh_stopped_by_sigterm_exits_143_and_still_names_a_sweep_that_failed_before(tmp_path: Path) -> None:
    import signal
    import time

    # Ant's sweep ends at once, eps_b 0.1's runs until it is stopped, eps_b 0.2's fails at once (deaf to the stop
    # that may come between its marker and its exit, so that it always fails rather than stops)
    fake = _fake_discrl(tmp_path, 'case "$*" in *batch_eps=0.2*) trap "" TERM; touch "$CAMPAIGN/failed"; exit 3 ;; '
                        '*batch_eps=0.1*) trap "kill $!; exit 143" TERM; sleep 60 > /dev/null & wait ;; esac')
    script = subprocess.Popen(["bash", str(EXPERIMENTS / "campaign.sh")], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "CAMPAIGN": str(tmp_path / "c"), "STAGES": "1",
                                   "COMMITTED": str(tmp_path / "none"), "DISCRL": str(fake)})
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and not (tmp_path / "c" / "failed").is_file():  # both PPO-AMBER sweeps
        time.sleep(0.1)  # started; the second has failed
    script.send_signal(signal.SIGTERM)
    out, _ = script.communicate(timeout=60)
    assert script.returncode == 143, out
    failed = [line for line in out.splitlines() if "sweep failed" in line]
    assert len(failed) == 1 and "batch_eps=0.2" in failed[0], out  # the failed sweep, not the stopped one
    # its code, or, where bash 5.2 lost the status of a job that ended while the stop's trap ran, that it was lost
    assert "(exit 3)" in failed[0] or "(exit status lost)" in failed[0], out
    assert "campaign stopped; run it again to go on (1 failed sweep(s) before the stop" in out, out


def test_campaign_sh_items_10_to_12_compare_precisions_fill_table_2s_hopper_row_and_tune(tmp_path: Path) -> None:
    c = tmp_path / "c"
    lines = _run("campaign.sh", tmp_path, CAMPAIGN=str(c), STAGES="10 11 12", COMMITTED=str(tmp_path / "none"),
                 DISCRL=str(_fake_discrl(tmp_path)))
    assert len(lines) == 8
    hopper = lines[:2]
    assert all("--algo disc --env Hopper-v5 --seeds 0 1 2 --jobs 1" in line for line in hopper)
    assert hopper[0].endswith(f"--out {c / 'precision_hopper_fp32'}") and "precision=bf16" not in hopper[0]
    assert hopper[1].endswith(f"--set precision=bf16 --out {c / 'precision_hopper_bf16'}")
    for line in lines[2:4]:
        assert "--env Humanoid-v5 --seeds 0 --jobs 1 --timesteps 10000000 --set eval_interval=5 --stop-after 2000000" \
            in line
    assert "precision=bf16" not in lines[2] and "--set precision=bf16" in lines[3]
    assert "--algo acktr trust-pcl sb3-trpo sb3-td3 sb3-ddpg sb3-sac sql --env Hopper-v5 --seeds 0 --jobs 2" \
        in lines[4]  # the short runs first, then the off-policy ones, in one sweep
    assert "--algo acktr trust-pcl sql --env Humanoid-v5 --seeds 0 --jobs 2 --timesteps 300000" in lines[5]
    tune = lines[6]
    assert tune.startswith("SWEEP tune --threads 1 --algo disc --env Hopper-v5 --timesteps 200000")
    assert "--param j_targ=0.0005:0.01:log --param clip_eps=0.1:0.6 --trials 16" in tune
    assert tune.endswith(f"--out {c / 'tune_hopper'}")
    tuned = lines[-1]
    assert f"--config {c / 'tune_hopper' / 'best.toml'} --algo disc --env Hopper-v5 --seeds 0 --timesteps 1000000" \
        in tuned and tuned.endswith(f"--out {c / 'tuned_hopper'}")


def test_campaign_sh_puts_a_tune_s_study_back_from_resume_and_leaves_one_it_has(tmp_path: Path) -> None:
    c, resume = tmp_path / "c", tmp_path / "resume"
    (resume / "tune_hopper").mkdir(parents=True)
    (resume / "tune_hopper" / "tune.db").write_bytes(b"the study at the last stop")
    env = {"CAMPAIGN": str(c), "STAGES": "12", "COMMITTED": str(tmp_path / "none"), "RESUME": str(resume),
           "DISCRL": str(_fake_discrl(tmp_path))}
    _run("campaign.sh", tmp_path, **env)
    assert (c / "tune_hopper" / "tune.db").read_bytes() == b"the study at the last stop"
    (c / "tune_hopper" / "tune.db").write_bytes(b"the study here, further on")
    _run("campaign.sh", tmp_path, **env)
    assert (c / "tune_hopper" / "tune.db").read_bytes() == b"the study here, further on"


def test_campaign_sh_default_order_puts_items_10_to_12_between_humanoid_and_humanoidstandup_seeds(
        tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "STAGES"}
    out = subprocess.run(["bash", str(EXPERIMENTS / "campaign.sh")], capture_output=True, text=True, timeout=120,
                         check=True, env={**env, "CAMPAIGN": str(tmp_path / "c"), "COMMITTED": str(tmp_path / "none"),
                                          "DISCRL": str(_fake_discrl(tmp_path))}).stdout
    lines = [line for line in out.splitlines() if line.startswith("SWEEP")]

    def first(*parts: str) -> int:
        return next(i for i, line in enumerate(lines) if all(p in line for p in parts))

    humanoid = first("--algo disc ppo --env Humanoid-v5 --seeds 1 2")
    standup = first("--algo disc ppo --env HumanoidStandup-v5 --seeds 1 2")
    assert "HumanoidStandup" not in lines[humanoid] and lines[standup].endswith("humanoid10m")
    assert humanoid < first("precision_hopper_fp32") < first("table2_hopper") < first("tuned_hopper") < standup
    assert standup < first("BipedalWalker-v3", "--seeds 1 2") < first("--seeds 2 --jobs 2", "seed2")
