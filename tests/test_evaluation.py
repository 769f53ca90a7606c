"""Evaluation: the background process, its fallback, and the paper's aggregate statistics."""

from __future__ import annotations

import functools
import os
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from discrl import PPO
from discrl.analysis.statistics import align_on_grid, max_average_return, moving_average
from discrl.training.background import BackgroundEvaluator, _Claims
from discrl.training.evaluation import Evaluator, summarize

# how long a test waits for the evaluation process: it starts at niceness 19, so on two cores busy with
# other work (the suite's second worker, training runs) its spawn and imports can take minutes
CHILD_DEADLINE_S = 300


def _snapshot(tiny):
    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.learn(128)
    return model._frozen_policy()


def test_background_matches_foreground_and_survives_a_dead_child(tiny) -> None:
    policy = _snapshot(tiny)
    expected = [Evaluator("Pendulum-v1", 2, 1000).run(policy, seed) for seed in (11, 12, 13)]
    bg = BackgroundEvaluator("Pendulum-v1", 2, 1000)
    bg.submit(1, policy, 11)
    got = bg.collect(block=True)
    assert got == [(1, expected[0])]
    if sys.platform.startswith("linux"):  # the child evaluated without loading torch: its policies are NumPy
        assert "libtorch" not in Path(f"/proc/{bg._process.pid}/maps").read_text()
    bg._process.terminate()  # the child dies: the remaining jobs run in the foreground
    bg._process.join()
    with pytest.warns(RuntimeWarning, match="foreground"):
        bg.submit(2, policy, 12)
        bg.submit(3, policy, 13)
        rest = bg.collect(block=True)
    assert rest == [(2, expected[1]), (3, expected[2])] and bg.in_flight == 0
    bg.close()


def test_an_error_in_the_child_is_raised_by_collect_and_the_child_keeps_serving(tiny) -> None:
    import dataclasses

    policy = _snapshot(tiny)
    broken = dataclasses.replace(policy, obs_mean=np.zeros(5, np.float32))  # Pendulum observes 3 numbers
    bg = BackgroundEvaluator("Pendulum-v1", 2, 1000)
    bg.submit(1, broken, 11)
    deadline = time.monotonic() + CHILD_DEADLINE_S
    with pytest.raises(RuntimeError, match="background evaluation failed") as info:
        while time.monotonic() < deadline:  # without block: the child, not this process, runs the episodes
            bg.collect(block=False)
            time.sleep(0.01)
    assert "broadcast" in str(info.value)  # the child's traceback
    bg.submit(2, policy, 12)
    assert bg.collect(block=True) == [(2, Evaluator("Pendulum-v1", 2, 1000).run(policy, 12))]
    bg.close()


@pytest.mark.parametrize("taken_from_top", [0, 1, 3, 5])
def test_an_evaluation_split_between_two_runners_gives_the_same_returns(tiny, taken_from_top) -> None:
    import multiprocessing as mp

    policy = _snapshot(tiny)
    expected = Evaluator("Pendulum-v1", 5, 5000).run(policy, 7)
    claims = _Claims(mp.get_context("spawn"), 1)
    claims.open(0, 5)
    helper = Evaluator("Pendulum-v1", 5, 5000, slots=1)  # the waiting trainer: one at a time, from the top
    outcomes = {}
    for _ in range(taken_from_top):
        episode = claims.take(0, from_top=True)
        outcomes.update(helper.run_episodes(policy, 7, functools.partial(next, iter([episode]), None)))
    assert sorted(outcomes) == list(range(5 - taken_from_top, 5))
    child = Evaluator("Pendulum-v1", 5, 5000, slots=2)  # the child: two side by side, from the bottom
    by_child = child.run_episodes(policy, 7, lambda: claims.take(0, from_top=False))
    assert sorted(by_child) == list(range(5 - taken_from_top))
    outcomes.update(by_child)
    assert sorted(outcomes) == list(range(5))
    assert summarize(outcomes) == expected
    assert len(set(expected[1])) == 5  # the episodes differ, so a mixed-up row or seed would show


def test_the_step_cap_is_per_episode(tiny) -> None:
    policy = _snapshot(tiny)
    mean, returns, steps = Evaluator("Pendulum-v1", 2, 100).run(policy, 3)  # Pendulum episodes: 200 steps
    assert steps == 100 and len(returns) == 2 and mean == pytest.approx(np.mean(returns))
    full = Evaluator("Pendulum-v1", 2, 400).run(policy, 3)
    assert full[2] == 400 and full[1] != returns


def test_an_episode_cap_below_the_time_limit_is_warned_about(tiny) -> None:
    with pytest.warns(UserWarning, match="150 steps per episode, below Pendulum-v1's time limit of 200"):
        PPO("Pendulum-v1", seed=0, **{**tiny, "eval_max_steps": 300})
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PPO("Pendulum-v1", seed=0, **{**tiny, "eval_max_steps": 300, "eval_interval": 0})  # no evaluation
        PPO("Pendulum-v1", seed=0, **{**tiny, "eval_max_steps": 400})


def test_evaluate_with_more_episodes_keeps_the_per_episode_cap(tiny) -> None:
    model = PPO("Pendulum-v1", seed=0, **tiny)  # 2 episodes in 400 steps: 200 each, Pendulum's whole episode
    mean, returns, steps = model.evaluate(5)
    assert len(returns) == 5 and steps == 5 * 200  # not 400 // 5 = 80 steps each, cut and left out


def test_evaluations_of_any_size_take_whole_slots_of_seeds_and_never_repeat_a_start() -> None:
    from types import SimpleNamespace

    from discrl.training.background import Evaluations

    evaluations = Evaluations("Pendulum-v1", lambda: SimpleNamespace(seed=0, eval_episodes=10))
    sizes = [10, 1, 10, 25, 2, 10, 10]  # the protocol's, then evaluate(n) of other sizes between them
    starts = [evaluations._next_seed(n) for n in sizes]
    assert starts == [1, 11, 21, 31, 61, 71, 81]  # n <= 10 episodes: one slot; 25: three
    used = [set(range(start, start + n)) for start, n in zip(starts, sizes)]
    assert sum(map(len, used)) == len(set().union(*used))  # no start twice
    assert evaluations.count == 9


def test_one_episode_off_protocol_is_the_first_of_the_next_protocol_evaluation(tiny) -> None:
    first, second = PPO("Pendulum-v1", seed=0, **tiny), PPO("Pendulum-v1", seed=0, **tiny)
    episodes = tiny["eval_episodes"]
    assert first.evaluate(episodes) == second.evaluate(episodes)  # both at slot 1 now
    one, protocol = first.evaluate(1)[1], second.evaluate(episodes)[1]
    assert one == pytest.approx(protocol[:1], rel=1e-6)  # the policy's batch of 1 against 2 rows: rounding
    assert one != pytest.approx(protocol[1:2], rel=1e-3)  # not the second start
    first.close()
    second.close()


def test_a_waiting_trainer_runs_queued_episodes_itself(tiny) -> None:
    policy = _snapshot(tiny)
    expected = [Evaluator("Pendulum-v1", 4, 4000).run(policy, seed) for seed in (31, 32, 33)]
    bg = BackgroundEvaluator("Pendulum-v1", 4, 4000)
    try:
        bg.submit(0, policy, 30)  # warm-up: wait (without helping) until the child has started
        deadline = time.monotonic() + CHILD_DEADLINE_S
        while bg.busy():
            assert time.monotonic() < deadline
            time.sleep(0.01)
        bg.collect(block=False)
        for iteration, seed in enumerate((31, 32, 33), start=1):
            bg.submit(iteration, policy, seed)
        got = []
        while bg.in_flight:
            got += bg.collect(block=True)
        assert got == [(1, expected[0]), (2, expected[1]), (3, expected[2])]
        assert bg.episodes_here > 0  # the child works on the first job; the others wait for it
    finally:
        bg.close()


def test_an_interrupted_episode_here_is_run_again_and_evaluation_numbers_are_unique(tiny, monkeypatch) -> None:
    policy = _snapshot(tiny)
    expected = Evaluator("Pendulum-v1", 4, 4000).run(policy, 41)
    bg = BackgroundEvaluator("Pendulum-v1", 4, 4000)
    try:
        bg.submit(1, policy, 41)
        with pytest.raises(ValueError, match="already in flight"):
            bg.submit(1, policy, 41)
        run_here = bg._run_here

        class Interrupted(Exception):
            pass

        def interrupted(*args):  # the first episode taken here is interrupted (say, Ctrl-C), after its claim
            monkeypatch.setattr(bg, "_run_here", run_here)
            raise Interrupted

        monkeypatch.setattr(bg, "_run_here", interrupted)
        with pytest.raises(Interrupted):
            bg.collect(block=True)
        got = []
        while bg.in_flight:
            got += bg.collect(block=True)
        assert got == [(1, expected)]
    finally:
        bg.close()


def test_busy_while_the_child_works_and_results_wait_for_collect(tiny) -> None:
    policy = _snapshot(tiny)
    expected = Evaluator("Pendulum-v1", 2, 1000).run(policy, 21)
    bg = BackgroundEvaluator("Pendulum-v1", 2, 1000)
    try:
        assert not bg.busy()  # nothing submitted
        bg.submit(1, policy, 21)
        assert bg.busy()  # 400 Pendulum steps take longer than this line
        deadline = time.monotonic() + CHILD_DEADLINE_S
        while bg.busy():
            assert time.monotonic() < deadline
            time.sleep(0.01)
        assert bg.in_flight == 1  # finished, kept for collect
        assert bg.collect(block=False) == [(1, expected)] and bg.in_flight == 0
    finally:
        bg.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="process priorities checked on Linux")
def test_the_child_runs_at_the_lowest_priority(tiny) -> None:
    policy = _snapshot(tiny)
    bg = BackgroundEvaluator("Pendulum-v1", 1, 10)
    try:
        bg.submit(1, policy, 0)
        bg.collect(block=True)  # the child has started and served a job
        child = os.getpriority(os.PRIO_PROCESS, bg._process.pid)
        assert child >= min(os.getpriority(os.PRIO_PROCESS, 0) + 19, 19)
    finally:
        bg.close()
    plain = BackgroundEvaluator("Pendulum-v1", 1, 10, niceness=0)
    try:
        plain.submit(1, policy, 0)
        plain.collect(block=True)
        assert os.getpriority(os.PRIO_PROCESS, plain._process.pid) == os.getpriority(os.PRIO_PROCESS, 0)
    finally:
        plain.close()


def test_moving_average_is_trailing() -> None:
    np.testing.assert_allclose(moving_average(np.array([1.0, 2, 3, 4, 5]), window=2), [1, 1.5, 2.5, 3.5, 4.5])
    np.testing.assert_allclose(moving_average(np.arange(20.0), window=10)[-1], np.mean(np.arange(10, 20)))


def test_max_average_return_on_a_common_grid() -> None:
    steps = np.array([1.0, 2, 3, 4])
    runs = [(steps, np.array([0.0, 10, 20, 5])), (steps, np.array([0.0, 30, 10, 5])),
            (np.array([1.0, 2.5, 4]), np.array([0.0, 20, 5]))]
    grid, matrix = align_on_grid(runs)
    np.testing.assert_array_equal(grid, steps)
    np.testing.assert_allclose(matrix[2], [0, 13.3333333, 15.0, 5])
    best, std, at = max_average_return(runs)
    means = matrix.mean(axis=0)
    assert best == pytest.approx(means.max()) and at == grid[np.argmax(means)]
    assert std == pytest.approx(matrix[:, np.argmax(means)].std(ddof=1))  # the sample std, as the tables give
    assert np.isnan(max_average_return(runs[:1])[1])  # one seed: no spread


class _RemembersEpisodes(gym.Env):
    """A task whose reset keeps something of the episodes before it, as a Box2D world keeps its contacts."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self) -> None:
        self.history = 0.0

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN202
        super().reset(seed=seed)
        self.t = 0
        return np.array([self.np_random.normal() + self.history], np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN202
        self.t += 1
        self.history += 1e-3 * float(action[0])
        return np.array([self.np_random.normal() + self.history], np.float32), float(action[0]), False, self.t >= 5, {}


def test_an_episode_s_return_does_not_depend_on_the_episodes_its_environment_ran_before() -> None:
    gym.register("RemembersEpisodes-v0", entry_point=_RemembersEpisodes)
    policy = lambda obs: np.tanh(obs)  # noqa: E731
    alone = {e: Evaluator("RemembersEpisodes-v0", 4, 100, slots=1).run_episodes(policy, 7, iter([e, None]).__next__)
             for e in range(4)}
    one_env = Evaluator("RemembersEpisodes-v0", 4, 100, slots=1)
    assert one_env.run_episodes(policy, 7, iter([3, 2, 1, 0, None]).__next__) == {e: alone[e][e] for e in range(4)}
    assert one_env.fresh_env_per_episode
    assert not Evaluator("Hopper-v5", 2, 100).fresh_env_per_episode  # MuJoCo's reset restores everything


def test_a_script_that_trains_at_import_is_stopped_in_the_evaluation_process(tmp_path) -> None:  # noqa: ANN001
    """spawn imports the parent's script in the child: without `if __name__ == "__main__":` the child would
    train too, into the same run folder. It stops there with one line; the parent evaluates in the
    foreground and its run folder has every row once."""
    import csv
    import subprocess

    script = tmp_path / "unguarded.py"
    script.write_text("from discrl import PPO\n"
                      f"model = PPO('Pendulum-v1', n_steps=256, eval_episodes=2, eval_max_steps=400, "
                      f"run_dir={str(tmp_path / 'run')!r})\n"
                      "model.learn(768)\nprint('trained', model.num_timesteps)\n")
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0 and "trained 768" in done.stdout, done.stderr
    assert 'put the training under `if __name__ == "__main__":`' in done.stderr and "Traceback" not in done.stderr
    with (tmp_path / "run" / "metrics.csv").open() as f:
        assert [r["iteration"] for r in csv.DictReader(f)] == ["1", "2", "3"]
    with (tmp_path / "run" / "eval.csv").open() as f:
        assert [r["global_step"] for r in csv.DictReader(f)] == ["256", "512", "768"]


class _NaNInEvaluation(gym.Env):
    """Pendulum-like: a NaN reward at step 3 of an episode whose reset seed is 1 or more (evaluation's seeds;
    training with seed 0 resets with 0 and then with none)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN202
        super().reset(seed=seed)
        self.t, self.evaluating = 0, bool(seed)
        return np.zeros(3, np.float32), {}

    def step(self, action):  # noqa: ANN001, ANN202
        self.t += 1
        reward = float("nan") if self.evaluating and self.t == 3 else -float(action[0]) ** 2
        return np.full(3, 0.1 * self.t, np.float32), reward, False, self.t >= 20, {}


gym.register("discrl-test/NaNInEvaluation-v0", entry_point=_NaNInEvaluation, max_episode_steps=20)
IN_THE_CHILD_TOO = f"{__name__}:discrl-test/NaNInEvaluation-v0"  # the spawned evaluator imports this module for it


@pytest.mark.parametrize("eval_async", [False, True])
def test_a_non_finite_reward_in_an_evaluation_ends_the_run_as_one_in_training_does(eval_async: bool, tiny,
                                                                                   tmp_path) -> None:  # noqa: ANN001
    from discrl import PPO
    from discrl.training.envs import EnvFailure

    model = PPO(IN_THE_CHILD_TOO, seed=0, run_dir=tmp_path / "run", tensorboard=False,
                **{**tiny, "eval_async": eval_async})
    with pytest.raises(EnvFailure, match=r"^evaluation after iteration 1: episode \d, step 3: non-finite reward nan$"):
        model.learn(256)
    model.close()
    assert not (tmp_path / "run" / "eval.csv").is_file() or "nan" not in (tmp_path / "run" / "eval.csv").read_text()


class _RaisesInEvaluation(_NaNInEvaluation):
    def step(self, action):  # noqa: ANN001, ANN202
        if self.evaluating and self.t == 1:
            raise RuntimeError("the simulator lost its licence")
        return super().step(action)


def test_an_environment_that_raises_in_an_evaluation_is_an_env_failure() -> None:
    from discrl.training.envs import EnvFailure

    evaluator = Evaluator("discrl-test/RaisesInEvaluation-v0", 2, 400)
    with pytest.raises(EnvFailure, match=r"^episode \d, step 2: the environment raised RuntimeError: the simulator"):
        evaluator.run(lambda obs: np.zeros((len(obs), 1)), 1)
    evaluator.close()


gym.register("discrl-test/RaisesInEvaluation-v0", entry_point=_RaisesInEvaluation)


def _register(steps: int) -> str:
    return (f"gym.register('discrl-test/MainOnly-v0', max_episode_steps={steps}, "
            f"entry_point='gymnasium.envs.classic_control.pendulum:PendulumEnv')\n")


@pytest.mark.parametrize("at_import,in_main,says", [
    ("", _register(200), "the evaluation process cannot build 'discrl-test/MainOnly-v0'"),
    (_register(200), "gym.registry.pop('discrl-test/MainOnly-v0')\n" + _register(20),
     "the evaluation process builds 'discrl-test/MainOnly-v0' otherwise"),
])
def test_a_task_registered_under_main_is_evaluated_in_the_foreground_with_one_warning_that_says_why(
        at_import: str, in_main: str, says: str, tmp_path) -> None:  # noqa: ANN001
    """The spawned evaluator imports the script but does not run its guarded block: a task registered there
    is unknown to it, or registered otherwise; evaluating there would give another task's returns."""
    import csv
    import subprocess
    import textwrap

    main = in_main + textwrap.dedent(f"""\
        from discrl import PPO
        for eval_async in (True, False):
            m = PPO("discrl-test/MainOnly-v0", n_steps=128, epochs=1, eval_episodes=2, eval_max_steps=400,
                    eval_async=eval_async, run_dir=f"{tmp_path}/run_{{eval_async}}", tensorboard=False)
            m.learn(384)
            m.close()
        """)
    script = tmp_path / "in_main.py"
    script.write_text("import gymnasium as gym\n" + at_import + "if __name__ == '__main__':\n"
                      + textwrap.indent(main, "    "))
    done = subprocess.run([sys.executable, "-W", "always::RuntimeWarning", str(script)], capture_output=True,
                          text=True, timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and done.stderr.count("background evaluation unavailable") == 1
    assert says in done.stderr and 'not under `if __name__ == "__main__":`' in done.stderr

    def evaluations(run: str) -> list[tuple[str, str]]:
        with (tmp_path / run / "eval.csv").open() as f:
            return [(r["global_step"], r["episode_returns"]) for r in csv.DictReader(f)]

    assert evaluations("run_True") == evaluations("run_False") and len(evaluations("run_True")) == 3


def test_discrl_train_ends_a_run_whose_evaluation_fails_with_one_line_and_error_txt(tmp_path, capsys) -> None:  # noqa: ANN001
    from discrl.cli import main

    out = tmp_path / "run"
    tiny = ["n_steps=64", "epochs=1", "grad_steps=2", "minibatch_size=16", "eval_episodes=2", "eval_max_steps=100"]
    assert main(["train", "--algo", "disc", "--env", "discrl-test/NaNInEvaluation-v0", "--timesteps", "256",
                 "--out", str(out), "--no-progress", *(x for item in tiny for x in ("--set", item))]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("discrl: the environment failed: evaluation after iteration 1: ") \
        and err[0].endswith("step 3: non-finite reward nan"), err
    assert "non-finite reward nan" in (out / "error.txt").read_text()


def test_an_env_failure_in_the_evaluation_process_keeps_its_traceback(tiny) -> None:  # noqa: ANN001
    from discrl.training.envs import EnvFailure

    policy = _snapshot(tiny)
    bg = BackgroundEvaluator(IN_THE_CHILD_TOO, 2, 400)
    bg.submit(7, policy, 11)
    deadline = time.monotonic() + CHILD_DEADLINE_S
    with pytest.raises(EnvFailure, match=r"^evaluation after iteration 7: episode \d, step 3: non-finite reward nan$") \
            as caught:
        while time.monotonic() < deadline:  # without block: the child, not this process, runs the episodes
            bg.collect(block=False)
            time.sleep(0.01)
    assert "in the evaluation process:" in str(caught.value.__cause__) and "_checked" in str(caught.value.__cause__)
    bg.close()


def _frames(video) -> int:  # noqa: ANN001
    import imageio  # MoviePy's own dependency, with its ffmpeg

    with imageio.get_reader(video) as reader:
        return reader.count_frames()


@pytest.fixture
def off_screen(monkeypatch) -> None:  # noqa: ANN001
    """No display; what filming sets for rendering off-screen is undone after the test."""
    for name in ("DISPLAY", "MUJOCO_GL", "SDL_VIDEODRIVER"):
        monkeypatch.delenv(name, raising=False)


def test_filmed_episodes_are_the_evaluation_episodes_one_video_each(tmp_path, tiny, off_screen) -> None:
    """Filming changes nothing in the episodes: the same seeds give the same returns; each episode is one
    file, a frame at the reset and one per step (of which MoviePy 2's file keeps all but the last)."""
    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.learn(128)
    plain = model.evaluate(2)
    model.evaluations.count -= 1  # the same evaluation again, from the same seeds
    filmed = model.evaluate(2, video_folder=tmp_path / "videos")
    model.close()
    assert filmed == plain and filmed[2] == 400
    videos = sorted((tmp_path / "videos").iterdir())
    assert [v.name for v in videos] == [f"ppo_Pendulum-v1_s0_step128-episode-{i}.mp4" for i in (0, 1)]
    assert all(_frames(v) in (200, 201) for v in videos)  # 200 steps after the reset; MoviePy 2 drops the last


def test_a_mujoco_task_is_filmed_without_a_display(tmp_path, tiny, off_screen) -> None:
    model = PPO("Hopper-v5", seed=0, **{**tiny, "eval_max_steps": 60})
    plain = model.evaluate(2)
    model.evaluations.count -= 1
    try:
        filmed = model.evaluate(2, video_folder=tmp_path)
    except Exception as exc:  # noqa: BLE001 - a machine without an OpenGL library for EGL
        if "OpenGL" not in str(exc) and "EGL" not in str(exc):
            raise
        pytest.skip(f"MuJoCo cannot render here: {exc}")
    finally:
        model.close()
    assert filmed == plain
    videos = sorted(tmp_path.glob("*.mp4"))
    assert len(videos) == 2 and plain[2] <= sum(_frames(v) for v in videos) <= plain[2] + 2  # resets and steps


def test_evaluate_with_a_seed_starts_every_model_alike_and_leaves_the_protocol_sequence(tiny, monkeypatch) -> None:
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    starts: list[int | None] = []  # the seed of every reset, in order
    reset = PendulumEnv.reset

    def recorded_reset(self, *, seed=None, options=None):  # noqa: ANN001, ANN202
        starts.append(seed)
        return reset(self, seed=seed, options=options)

    monkeypatch.setattr(PendulumEnv, "reset", recorded_reset)
    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.learn(128)
    policy = model._frozen_policy()
    count = model.evaluations.count
    starts.clear()
    model.evaluate(3, seed=7)
    assert starts == [7, 8, 9]  # episode i from reset(seed=7 + i)
    evaluator = Evaluator("Pendulum-v1", 4, 800, slots=2)  # two episodes at a time, in two environments
    starts.clear()
    evaluator.run(policy, 20)
    assert starts == [20, 21, 22, 23]
    claims = iter([3, 1])  # episodes handed out of order, as to one of the processes that share an evaluation
    starts.clear()
    assert sorted(evaluator.run_episodes(policy, 20, lambda: next(claims, None))) == [1, 3]
    assert starts == [23, 21]
    evaluator.close()
    assert model.evaluate(2, seed=7) == Evaluator("Pendulum-v1", 2, 400).run(policy, 7) == model.evaluate(2, seed=7)
    assert model.evaluations.count == count  # the run's own evaluations go on from their next seed
    other = PPO("Pendulum-v1", seed=1, **tiny)  # another model, the same starts: Pendulum's start angles
    assert other.evaluate(2, seed=7) == Evaluator("Pendulum-v1", 2, 400).run(other._frozen_policy(), 7)
    model.close()
    other.close()


def test_filming_overwrites_nothing_and_refuses_before_the_seeds_move_on(tmp_path, tiny, off_screen) -> None:
    from discrl.training.envs import EnvError

    model = PPO("Pendulum-v1", seed=0, **tiny)
    model.evaluate(1, video_folder=tmp_path)
    count = model.evaluations.count
    with pytest.raises(EnvError, match="holds videos of ppo_Pendulum-v1_s0_step0 already .*episode-0.mp4.: remove"):
        model.evaluate(1, video_folder=tmp_path)  # a second call, or another run of the same name and step
    (tmp_path / "a-file").write_text("")
    with pytest.raises(EnvError, match="video folder .*a-file is a file"):
        model.evaluate(1, video_folder=tmp_path / "a-file")
    gym.register("discrl-test/NoRender-v0", entry_point=lambda: gym.make("Pendulum-v1").unwrapped,
                 max_episode_steps=200)  # its entry point takes no render_mode
    try:
        other = PPO("discrl-test/NoRender-v0", seed=0, **tiny)
        with pytest.raises(EnvError, match="cannot film discrl-test/NoRender-v0: gymnasium.make.*TypeError"):
            other.evaluate(1, video_folder=tmp_path / "none")
        assert other.evaluations.count == 0
        other.close()
    finally:
        gym.registry.pop("discrl-test/NoRender-v0")
    assert model.evaluations.count == count
    model.close()
