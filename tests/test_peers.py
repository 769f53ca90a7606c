"""The peers: each SB3 algorithm through ``discrl train`` writes a complete run folder under
the paper's protocol, resumes after SIGKILL (the off-policy replay buffer included), and sits in
``discrl table`` beside a DISC run; a bad setting is one line and exit status 2."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("sb3_contrib")

from discrl.algorithms.sb3 import PEERS, zoo_hyperparams  # noqa: E402
from discrl.cli import main  # noqa: E402
from discrl.common.config import SettingsError  # noqa: E402
from discrl.training.checkpoint import read_checkpoint  # noqa: E402
from discrl.training.run_folder import RunPaths  # noqa: E402

ROW = 256  # environment steps per row in these tests (the protocol's 2,048 in sb3-ppo's test below)
# small networks and batches: these tests check the run folder, the protocol and the resume, not learning
OFF = {"learning_starts": 100, "buffer_size": 5000, "batch_size": 32, "policy_kwargs": {"net_arch": [32, 32]}}
ON = {"n_steps": 128, "batch_size": 64, "policy_kwargs": {"net_arch": [32, 32]}}
FAST = {"sb3-sac": OFF, "sb3-td3": OFF, "sb3-ddpg": OFF, "sb3-ppo": ON, "sb3-trpo": ON}


def _train_args(algo: str, out: Path, rows: int) -> list[str]:
    return ["train", "--algo", algo, "--env", "Hopper-v5", "--timesteps", str(ROW * rows), "--out", str(out),
            "--no-progress", "--set", f"n_steps={ROW}", "--set", "eval_episodes=3", "--set", "checkpoint_interval=1",
            "--set", f"hyperparams={json.dumps(FAST[algo])}"]


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def disc_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    disc = tmp_path_factory.mktemp("disc") / "run"
    assert main(["train", "--algo", "disc", "--env", "Hopper-v5", "--timesteps", "128", "--out", str(disc),
                 "--no-progress", "--set", "n_steps=64", "--set", "eval_episodes=2"]) == 0
    return disc


def test_the_peers_defaults_are_the_zoo_s_and_the_paper_s_protocol() -> None:
    for algo, cls in PEERS.items():
        s = cls()
        assert (s.n_steps, s.eval_interval, s.eval_episodes, s.eval_max_steps) == (2048, 1, 10, 20480), algo
    assert zoo_hyperparams("sb3-td3", "Humanoid-v5")["policy_kwargs"] == {"net_arch": [400, 300]}
    assert zoo_hyperparams("sb3-ppo", "Hopper-v5")["learning_rate"] == pytest.approx(9.80828e-05)
    assert zoo_hyperparams("sb3-sac", "Ant-v5") == {"learning_starts": 10000}
    # every task the zoo tuned (its -v4 entries; HumanoidStandup's is -v2), the MuJoCo defaults elsewhere
    cheetah, walker = zoo_hyperparams("sb3-ppo", "HalfCheetah-v5"), zoo_hyperparams("sb3-ppo", "Walker2d-v5")
    assert (cheetah["n_epochs"], cheetah["clip_range"], cheetah["policy_kwargs"]["log_std_init"]) == (20, 0.1, -2)
    assert walker["learning_rate"] == pytest.approx(5.05041e-05) and "policy_kwargs" not in walker
    assert zoo_hyperparams("sb3-ppo", "HumanoidStandup-v5")["learning_rate"] == pytest.approx(2.55673e-05)
    assert zoo_hyperparams("sb3-ppo", "Ant-v5") == {"normalize": True}
    assert zoo_hyperparams("sb3-trpo", "HalfCheetah-v5")["target_kl"] == 0.04
    assert "target_kl" not in zoo_hyperparams("sb3-trpo", "Hopper-v5")
    with pytest.raises(SettingsError, match="^seed: must be 0 or more"):
        PEERS["sb3-sac"](seed=-1)


# SAC and SB3's PPO stand for the off- and on-policy wrappers in `make test`; the other three share their code
IN_MAKE_TEST = {"sb3-sac", "sb3-ppo"}


@pytest.mark.parametrize("algo", [a if a in IN_MAKE_TEST else pytest.param(a, marks=pytest.mark.slow)
                                  for a in sorted(PEERS)])
def test_a_peer_writes_a_run_folder_resumes_after_sigkill_and_sits_beside_disc(algo: str, tmp_path: Path, capsys,
                                                                              disc_run: Path) -> None:
    out = tmp_path / algo
    rows = 4 if PEERS[algo].off_policy else 12  # an on-policy peer is fast: long enough to be killed midway
    proc = subprocess.Popen([sys.executable, "-m", "discrl.cli", *_train_args(algo, out, rows)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    latest = RunPaths(out).latest
    deadline = time.monotonic() + 300
    while not (latest.is_file() and read_checkpoint(latest)["iteration"] >= 1):
        assert proc.poll() is None, proc.communicate()[1]
        assert time.monotonic() < deadline
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)  # a lost node: no graceful stop
    proc.wait()
    killed_at = read_checkpoint(latest)["num_timesteps"]
    with pytest.warns(RuntimeWarning, match=f"resuming at step {killed_at} with fresh episodes"):
        assert main(["train", "--resume", str(out), "--no-progress"]) == 0
    capsys.readouterr()

    config = json.loads(RunPaths(out).config.read_text())
    assert config["algo"] == algo and config["versions"]["discrl"]
    assert config["sb3_hyperparams"] == {**zoo_hyperparams(algo, "Hopper-v5"), **FAST[algo]}
    metrics, evals = _rows(RunPaths(out).metrics), _rows(RunPaths(out).eval)
    assert [int(r["iteration"]) for r in metrics] == list(range(1, rows + 1))  # every row once
    assert [int(r["global_step"]) for r in evals] == [ROW * (i + 1) for i in range(rows)]
    assert all(len(r["episode_returns"].split()) == 3 for r in evals)
    assert all(r["steps_per_second"] and r["wall_time"] for r in metrics)
    assert any(r.get("n_updates") for r in metrics)  # the peer's own logger reached the CSV
    assert (RunPaths(out).tensorboard).is_dir() and RunPaths(out).final.is_file()
    state = read_checkpoint(RunPaths(out).latest)
    assert state["num_timesteps"] == rows * ROW and killed_at < rows * ROW
    if PEERS[algo].off_policy:  # the buffer went on from the checkpoint's rows, not from empty
        assert state["replay_buffer"]["pos"] == rows * ROW

    assert main(["table", str(out), str(disc_run)]) == 0
    table = capsys.readouterr().out
    assert f"| Hopper-v5 | {PEERS[algo].label}" in table and "| Hopper-v5 | DISC" in table


def test_sb3_ppo_evaluates_every_2048_steps_with_10_episodes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ppo"
    assert main(["train", "--algo", "sb3-ppo", "--env", "Hopper-v5", "--timesteps", "4096", "--out", str(out),
                 "--no-progress"]) == 0
    evals = _rows(RunPaths(out).eval)
    assert [int(r["global_step"]) for r in evals] == [2048, 4096]
    assert all(len(r["episode_returns"].split()) == 10 for r in evals)
    config = json.loads(RunPaths(out).config.read_text())
    assert config["sb3_hyperparams"] == zoo_hyperparams("sb3-ppo", "Hopper-v5")


def test_a_peer_that_ends_between_two_rows_leaves_latest_pt_at_its_target(tmp_path: Path, capsys) -> None:
    """SAC stops at its target exactly, here 50 steps after a row whose iteration is a checkpoint's: those steps
    get a row and an evaluation, and latest.pt is written at the end, or every later sweep would take the
    finished run for a stopped one."""
    from discrl.sweeps.sweep import Job, command

    out = tmp_path / "sac"
    sets = ["n_steps=100", "checkpoint_interval=2", "eval_episodes=1",
            f"hyperparams={json.dumps({**OFF, 'learning_starts': 50})}"]
    assert main(["train", "--algo", "sb3-sac", "--env", "Pendulum-v1", "--timesteps", "250", "--out", str(out),
                 "--no-progress", *[arg for item in sets for arg in ("--set", item)]]) == 0
    capsys.readouterr()
    latest = read_checkpoint(RunPaths(out).latest)
    assert (latest["iteration"], latest["num_timesteps"], latest["replay_buffer"]["pos"]) == (3, 250, 250)
    # the 50 steps after the last whole row have a row and an evaluation of their own: the final policy's
    assert [int(r["global_step"]) for r in _rows(RunPaths(out).metrics)] == [100, 200, 250]
    assert [int(r["global_step"]) for r in _rows(RunPaths(out).eval)] == [100, 200, 250]
    assert command(Job("sb3-sac", "Pendulum-v1", 0, 250, 250, out), sets, 1) is None  # done: nothing to resume

@pytest.mark.parametrize("bad,said", [
    ('hyperparams={"learning_rat": 0.1}', "'learning_rat' is not an argument of SAC"),
    ("eval_episodes=0", "eval_episodes: must be at least 1"),
    ('hyperparams={"policy_kwargs": {"activation_fn": "sigmoid"}}', "activation_fn must be one of"),
    ('hyperparams={"learning_starts": "abc"}', "learning_starts: expected a number, as SAC's default 100"),
    ('hyperparams={"use_sde": 1}', "use_sde: expected true or false, as SAC's default False"),
    ("eval_episode=5", "eval_episode: unknown setting for sb3-sac (did you mean eval_episodes?)"),
    ("learning_rate=0.1", "learning_rate: unknown setting for sb3-sac; an argument of Stable-Baselines3's goes in "
                          "hyperparams"),
    ("eval_max_steps=3", "eval_max_steps: must be at least eval_episodes"),
    ('hyperparams={"noise_type": "uniform"}', "noise_type: one of normal, ornstein-uhlenbeck (or null for none)"),
])
def test_a_peer_with_a_bad_setting_is_one_line_and_status_2(bad: str, said: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / "bad"
    assert main(["train", "--algo", "sb3-sac", "--env", "Hopper-v5", "--out", str(out), "--set", bad]) == 2
    err = capsys.readouterr().err
    assert said in err and err.count("\n") == 1 and not out.exists()


@pytest.mark.parametrize("algo, package", [("sb3-trpo", "sb3_contrib"), ("sb3-sac", "stable_baselines3")])
def test_a_missing_peer_package_is_one_line_with_the_install_command(algo: str, package: str, tmp_path: Path, capsys,
                                                                     monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, package, None)  # its submodules, imported already, cannot be reached either
    assert main(["train", "--algo", algo, "--env", "Hopper-v5", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert 'pip install "discrl[peers]"' in err and err.count("\n") == 1
    assert f"{algo} needs {package}" in err and "SettingsError" not in err  # said once, not wrapped in itself


def test_a_peer_at_the_paper_s_budget_fills_its_column_of_table_2(tmp_path: Path) -> None:
    from discrl.analysis.report import write_report

    run = tmp_path / "sb3-sac_Hopper-v5_s0"
    run.mkdir()
    settings = PEERS["sb3-sac"]().to_dict()
    (run / "config.json").write_text(json.dumps({"algo": "sb3-sac", "env_id": "Hopper-v5", "settings": settings,
                                                 "schedule_timesteps": 1_000_000}))
    steps = range(2048, 1_001_473, 2048)
    with (run / "eval.csv").open("w") as f:
        f.write("global_step,iteration,eval_return,episode_returns\n")
        f.writelines(f"{s},{i + 1},{1000 + i},{1000 + i}\n" for i, s in enumerate(steps))
    with (run / "metrics.csv").open("w") as f:
        f.write("iteration,global_step,wall_time\n")
        f.writelines(f"{i + 1},{s},{i}\n" for i, s in enumerate(steps))
    write_report([run], tmp_path / "report")
    table2 = (tmp_path / "report" / "table2_paper_layout.md").read_text()
    row = next(line for line in table2.splitlines() if line.startswith("| Hopper-v5"))
    cells = [c.strip() for c in row.split("|")[2:-1]]
    assert cells[7] == f"{1000 + len(steps) - 1:.1f} (1) / 3322.59"  # the SAC column: ours / the paper's
    assert cells[0] == "no run / 3570.4"  # DISC's column has no run here


def test_curves_against_the_wall_clock_use_each_run_s_own_minutes(tmp_path: Path, monkeypatch) -> None:  # noqa: ANN001
    import numpy as np
    from matplotlib.figure import Figure

    from discrl.analysis.plotting import _wall_minutes, plot_runs

    panels: list[tuple[str, list[float]]] = []  # each panel's x label and its curve's x values
    save = Figure.savefig

    def saving(fig, *args, **kwargs):  # noqa: ANN001, ANN002, ANN003, ANN202
        panels.extend((ax.get_xlabel(), list(ax.get_lines()[0].get_xdata())) for ax in fig.axes)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", saving)

    runs = []
    for seed, seconds_per_row in ((0, 60.0), (1, 120.0)):
        run = tmp_path / f"sb3-ppo_Hopper-v5_s{seed}"
        run.mkdir()
        settings = {**PEERS["sb3-ppo"]().to_dict(), "seed": seed}
        (run / "config.json").write_text(json.dumps({"algo": "sb3-ppo", "env_id": "Hopper-v5", "settings": settings}))
        (run / "eval.csv").write_text("global_step,iteration,eval_return,episode_returns\n" + "".join(
            f"{2048 * i},{i},{i},{i}\n" for i in range(1, 13)))
        (run / "metrics.csv").write_text("iteration,global_step,wall_time\n" + "".join(
            f"{i},{2048 * i},{seconds_per_row * i}\n" for i in range(1, 13)))
        runs.append(run)
    minutes = _wall_minutes(runs, np.array([2048.0, 4096.0]))
    assert minutes.tolist() == [1.5, 3.0]  # the mean of 1 and 2 minutes per row
    out = plot_runs(runs, tmp_path / "both.png", against=("steps", "wall"))
    assert out.is_file() and out.stat().st_size > 10_000
    (steps_label, steps), (wall_label, minutes) = panels  # the 10-point average from the 10th evaluation on
    assert steps_label == "training steps" and steps == [20480, 22528, 24576]
    assert wall_label.startswith("wall-clock minutes") and minutes == pytest.approx([15.0, 16.5, 18.0])


@pytest.mark.parametrize("as_written_before", [False, True])
def test_a_replay_buffer_goes_through_a_checkpoint_as_tensors_and_old_numpy_ones_still_load(
        as_written_before: bool, tmp_path: Path) -> None:
    import numpy as np
    import torch

    from discrl.peers.sb3_state import load_replay_state, replay_state
    from discrl.training.checkpoint import write_checkpoint

    class Buffer:  # what replay_state reads of an SB3 ReplayBuffer
        def __init__(self, size: int) -> None:
            self.buffer_size, self.pos, self.full = size, 0, False
            self.observations = np.zeros((size, 1, 3))
            self.actions = np.zeros((size, 1, 2), dtype=np.float32)
            self.rewards = np.zeros((size, 1), dtype=np.float32)

    filled = Buffer(10)
    filled.pos = 7
    filled.observations[:7] = np.arange(21.0).reshape(7, 1, 3)
    filled.rewards[:7, 0] = np.arange(7)
    state = replay_state(filled)
    assert all(isinstance(a, torch.Tensor) and len(a) == 7 for a in state["arrays"].values())
    assert np.shares_memory(state["arrays"]["observations"].numpy(), filled.observations)  # no copy until written
    if as_written_before:  # discrl before streamed checkpoints pickled the NumPy views
        state["arrays"] = {k: v.numpy() for k, v in state["arrays"].items()}
    write_checkpoint({"replay_buffer": state}, tmp_path / "latest.pt")
    loaded = Buffer(10)
    load_replay_state(loaded, read_checkpoint(tmp_path / "latest.pt")["replay_buffer"])
    assert loaded.pos == 7 and not loaded.full
    assert np.array_equal(loaded.observations, filled.observations) and np.array_equal(loaded.rewards, filled.rewards)


def test_a_memory_optimised_replay_buffer_keeps_its_last_next_observation_through_a_checkpoint(tmp_path: Path) -> None:
    import gymnasium
    import numpy as np
    from stable_baselines3.common.buffers import ReplayBuffer

    from discrl.peers.sb3_state import load_replay_state, replay_state
    from discrl.training.checkpoint import write_checkpoint

    space = gymnasium.spaces.Box(-10, 10, (3,))

    def buffer() -> ReplayBuffer:
        return ReplayBuffer(10, space, space, optimize_memory_usage=True, handle_timeout_termination=False)

    filled = buffer()
    for t in range(7):
        filled.add(np.full((1, 3), t), np.full((1, 3), t + 1), np.zeros((1, 3)), np.zeros(1), np.zeros(1), [{}])
    write_checkpoint({"replay_buffer": replay_state(filled)}, tmp_path / "latest.pt")
    loaded = buffer()
    load_replay_state(loaded, read_checkpoint(tmp_path / "latest.pt")["replay_buffer"])
    assert loaded.pos == 7
    assert np.array_equal(loaded._get_samples(np.arange(7)).next_observations.numpy(),  # the last one included: 7
                          np.repeat(np.arange(1.0, 8.0)[:, None], 3, axis=1))


@pytest.mark.parametrize("algo", ["sb3-ppo", "sb3-sac"])
def test_a_peer_evaluates_in_process_after_learning_from_a_seed_and_on_film(algo: str, tmp_path: Path,
                                                                           monkeypatch) -> None:  # noqa: ANN001
    """After ``learn`` SB3's PPO keeps its last distribution, whose tensors deepcopy refused: the frozen
    policy leaves it behind. A seed and filming work for the peers as for ours. SB3's logger leaves no
    folder in the temporary directory, and the losses are still read."""
    import tempfile

    from discrl.algorithms import settings_class, trainer_class

    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))

    hyperparams = {"n_steps": 64} if algo == "sb3-ppo" else {"learning_starts": 10}
    settings = settings_class(algo)(n_steps=64, eval_episodes=2, eval_max_steps=400, eval_async=False,
                                    hyperparams={**hyperparams, "policy_kwargs": {"net_arch": [32, 32]}})
    model = trainer_class(algo)("Pendulum-v1", settings=settings)
    model.learn(128)
    assert list((tmp_path / "tmp").glob("SB3-*")) == [] and any(k.endswith("loss") for k in model._losses)
    count = model.evaluations.count
    plain = model.evaluate(2, seed=5)
    assert model.evaluate(2, seed=5, video_folder=tmp_path / "film") == plain and model.evaluations.count == count
    assert sorted(p.name for p in (tmp_path / "film").iterdir()) == [f"{algo}_Pendulum-v1_s0_step128-episode-{i}.mp4"
                                                         for i in (0, 1)]
    assert model.predict(np.zeros(3, np.float32), deterministic=True)[0].shape == (1,)
    with pytest.raises(ValueError, match=r"NaN or inf in entries \[2\]"):  # as our predict, not a NaN action
        model.predict(np.array([0.0, 0.0, np.nan], np.float32))
    model.close()


def test_only_the_schedule_s_end_gets_a_row_off_the_grid_and_it_is_always_evaluated(tmp_path: Path, capsys) -> None:
    """A run split by --stop-after has the rows of one never split; the steps after the last whole row at the
    end of the schedule get a row with an evaluation, also where eval_interval would skip it."""
    out = tmp_path / "sac"
    sets = ["n_steps=100", "eval_interval=2", "eval_episodes=1", "checkpoint_interval=1",
            f"hyperparams={json.dumps({**OFF, 'learning_starts': 50})}"]
    assert main(["train", "--algo", "sb3-sac", "--env", "Pendulum-v1", "--timesteps", "550", "--stop-after", "250",
                 "--out", str(out), "--no-progress", *[arg for item in sets for arg in ("--set", item)]]) == 0
    assert [int(r["global_step"]) for r in _rows(RunPaths(out).metrics)] == [100, 200]  # 250: not the schedule's end
    assert main(["train", "--resume", str(out), "--stop-after", "550", "--no-progress"]) == 0
    rows = _rows(RunPaths(out).metrics)
    assert [(int(r["iteration"]), int(r["global_step"])) for r in rows] == [(i, 100 * i) for i in range(1, 6)] + [
        (6, 550)]
    assert [int(r["global_step"]) for r in _rows(RunPaths(out).eval)] == [200, 400, 550]  # the last: not due, final
    capsys.readouterr()


@pytest.mark.parametrize("noise, kind", [("normal", "NormalActionNoise"),
                                         ("ornstein-uhlenbeck", "OrnsteinUhlenbeckActionNoise"), (None, "NoneType")])
def test_a_peer_s_action_noise_is_the_zoo_s_noise_type(noise: str | None, kind: str) -> None:
    from discrl.peers import PeerTrainer

    settings = PEERS["sb3-td3"](hyperparams={"noise_type": noise, "noise_std": 0.3, "learning_starts": 10})
    model = PeerTrainer("Pendulum-v1", settings=settings)
    try:
        assert type(model.model.action_noise).__name__ == kind
        if noise is not None:
            assert model.model.action_noise._sigma.tolist() == [pytest.approx(0.3)]
    finally:
        model.close()


def test_a_peer_package_that_is_installed_but_broken_shows_its_own_error(monkeypatch) -> None:
    import importlib

    def broken(name: str) -> None:
        raise ModuleNotFoundError("No module named 'a_dependency_of_it'", name="a_dependency_of_it")

    monkeypatch.setattr(importlib, "import_module", broken)
    with pytest.raises(ModuleNotFoundError, match="a_dependency_of_it"):  # not "sb3_contrib is not installed"
        PEERS["sb3-trpo"].sb3()


def test_a_peer_is_evaluated_by_the_same_evaluator_from_the_same_seeds_as_ppo(tmp_path: Path, monkeypatch) -> None:
    from discrl.training.evaluation import Evaluator

    run_episodes = Evaluator.run_episodes
    seeds: list[tuple[str, int, int]] = []

    def recorded(self, policy, seed, claim):  # noqa: ANN001, ANN202
        outcomes = run_episodes(self, policy, seed, claim)
        seeds.append((algo, seed, len(outcomes)))
        return outcomes

    monkeypatch.setattr(Evaluator, "run_episodes", recorded)
    common = ["--env", "Pendulum-v1", "--seed", "3", "--timesteps", "512", "--no-progress", "--set", "n_steps=256",
              "--set", "eval_episodes=3", "--set", "eval_async=false"]
    for algo, extra in (("sb3-ppo", ["--set", f"hyperparams={json.dumps(ON)}"]),
                        ("ppo", ["--set", "epochs=1", "--set", "grad_steps=2"])):
        assert main(["train", "--algo", algo, *common, *extra, "--out", str(tmp_path / algo)]) == 0
    peer = [(seed, n) for who, seed, n in seeds if who == "sb3-ppo"]
    ours = [(seed, n) for who, seed, n in seeds if who == "ppo"]
    assert len(peer) == 2 and peer == ours  # two evaluations of 3 episodes, each from the same first seed
    assert peer[0][0] != peer[1][0]


def test_a_resumed_peer_goes_on_with_its_vec_normalize_statistics(tmp_path: Path) -> None:
    out = tmp_path / "ppo"
    args = ["train", "--algo", "sb3-ppo", "--env", "Pendulum-v1", "--timesteps", "512", "--no-progress",
            "--set", "n_steps=256", "--set", "eval_episodes=1", "--set", "checkpoint_interval=1",
            "--set", f"hyperparams={json.dumps({**ON, 'normalize': True})}", "--out", str(out)]
    assert main([*args, "--stop-after", "256"]) == 0
    first = read_checkpoint(RunPaths(out).latest)["vec_normalize"]["obs_rms"]
    assert 256 < first["count"] < 260  # every observation so far: the 256 steps' and the episodes' first
    assert main(["train", "--resume", str(out), "--stop-after", "512", "--no-progress"]) == 0
    last = read_checkpoint(RunPaths(out).latest)["vec_normalize"]["obs_rms"]
    assert 512 < last["count"] < 516  # the statistics went on from the checkpoint's (afresh: about 257)
    assert not np.allclose(last["mean"], first["mean"])
