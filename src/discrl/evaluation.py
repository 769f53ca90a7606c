"""Deterministic evaluation and the paper's aggregate statistics (SPEC section 5)."""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
import os
import signal
import threading
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from discrl.envs import _make
from discrl.normalization import normalize_array
from discrl.policy import NumpyActor

__all__ = [
    "Evaluator",
    "summarize",
    "BackgroundEvaluator",
    "FrozenPolicy",
    "EvalResult",
    "moving_average",
    "align_on_grid",
    "max_average_return",
]

Policy = Callable[[np.ndarray], np.ndarray]
EvalResult = tuple[float, list[float], int]  # (mean return, per-episode returns, environment steps)


@dataclass
class FrozenPolicy:
    """The deterministic policy (the mean) with frozen observation statistics; picklable."""

    actor: NumpyActor
    obs_mean: np.ndarray
    obs_inv_std: np.ndarray
    obs_clip: float

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.actor.mean(normalize_array(obs, self.obs_mean, self.obs_inv_std, self.obs_clip))


EpisodeOutcome = tuple[float, int, bool]  # (return, steps, whether it terminated or was truncated)
Claim = Callable[[], "int | None"]  # the next episode index to run, or None when none is left


def summarize(outcomes: dict[int, EpisodeOutcome]) -> EvalResult:
    """Mean over the finished episodes (all of them when none finished), returns in episode order."""
    ordered = [outcomes[i] for i in sorted(outcomes)]
    finished = [r for r, _, done in ordered if done]
    returns = finished if finished else [r for r, _, _ in ordered]
    return float(np.mean(returns)), returns, sum(steps for _, steps, _ in ordered)


class Evaluator:
    """Runs ``episodes`` deterministic episodes, up to ``slots`` side by side, one batched forward per step.

    Episode ``i`` starts from ``reset(seed=seed + i)`` and its observation always sits in row ``i``
    of one ``[episodes, obs_dim]`` array that the policy sees whole, so its trajectory does not
    depend on which episodes run beside it, or in which process: an evaluation split between
    processes (``run_episodes`` with a shared ``claim``) gives the same returns as ``run``.
    ``policy`` maps a batch of *raw* observations to actions; the caller freezes the normalisation
    statistics inside it. At most ``max_steps // episodes`` environment steps per episode.
    ``env_kwargs`` go to ``gymnasium.make``.
    """

    def __init__(
        self,
        env_id: str,
        episodes: int,
        max_steps: int = 20480,
        slots: int | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        self.episodes = episodes
        self.envs: list[gym.Env] = [_make(env_id, env_kwargs) for _ in range(slots or episodes)]
        self.max_episode_steps = max(1, max_steps // episodes)
        space = self.envs[0].action_space
        self.low, self.high = space.low, space.high  # type: ignore[attr-defined]

    def run(self, policy: Policy, seed: int) -> EvalResult:
        """Return ``(mean return, per-episode returns, environment steps used)``."""
        episodes = iter(range(self.episodes))
        return summarize(self.run_episodes(policy, seed, lambda: next(episodes, None)))

    def run_episodes(self, policy: Policy, seed: int, claim: Claim) -> dict[int, EpisodeOutcome]:
        """Run the episodes that ``claim`` hands out, a new one whenever a slot frees up."""
        obs: np.ndarray | None = None
        free, live = list(range(len(self.envs))), {}  # env index -> episode index
        returns, steps = np.zeros(self.episodes), np.zeros(self.episodes, dtype=np.int64)
        out: dict[int, EpisodeOutcome] = {}
        claiming = True
        while True:
            while claiming and free:
                episode = claim()
                if episode is None:
                    claiming = False
                    break
                k = free.pop()
                first = np.asarray(self.envs[k].reset(seed=seed + episode)[0])
                if obs is None:
                    obs = np.zeros((self.episodes, *first.shape), dtype=first.dtype)
                obs[episode] = first
                live[k] = episode
            if not live:
                return out
            assert obs is not None
            actions = np.clip(policy(obs), self.low, self.high)  # all rows: each episode's row alone decides
            for k, episode in list(live.items()):
                o, r, terminated, truncated, _ = self.envs[k].step(actions[episode])
                obs[episode] = o
                returns[episode] += float(r)
                steps[episode] += 1
                if terminated or truncated or steps[episode] >= self.max_episode_steps:
                    out[episode] = (float(returns[episode]), int(steps[episode]), bool(terminated or truncated))
                    del live[k]
                    free.append(k)

    def close(self) -> None:
        for env in self.envs:
            env.close()


EVAL_NICENESS = 19  # the evaluator yields its core to the trainer's threads (docs/performance.md)
MAX_IN_FLIGHT = 64  # evaluations queued at once (the trainer lets them lag by two iterations)


class _Claims:
    """Which episodes of each queued evaluation are taken: the child counts up, the trainer down.

    No lock (a child killed while holding one would hang the trainer): each counter has one
    writer, and the only race, both sides taking the last episode, runs it twice with the same
    result.
    """

    def __init__(self, ctx: Any, slots: int) -> None:
        self.array = ctx.RawArray("i", 2 * slots)  # per slot: next episode from the bottom, from the top

    def open(self, slot: int, episodes: int) -> None:
        self.array[2 * slot], self.array[2 * slot + 1] = 0, episodes - 1

    def take(self, slot: int, from_top: bool) -> int | None:
        low, high = self.array[2 * slot], self.array[2 * slot + 1]
        if low > high:
            return None
        if from_top:
            self.array[2 * slot + 1] = high - 1
            return high
        self.array[2 * slot] = low + 1
        return low


def child_slots(episodes: int) -> int:
    """Episodes the child runs side by side: half, so that a waiting trainer finds some left to take."""
    return max(1, (episodes + 1) // 2)


def _worker(
    env_id: str, episodes: int, max_steps: int, conn: Any, niceness: int, claims: _Claims, env_kwargs: dict[str, Any]
) -> None:
    """Child process: for each ``(ticket, slot, policy, seed)`` received, run the episodes it can claim
    and send ``(ticket, {episode: outcome}, error)`` back.

    It runs at the lowest scheduling priority: a multi-threaded update needs both cores, and a
    busy evaluator beside it stalls every one of the update's parallel regions (6.6x the time
    measured here); at low priority it takes only the cycles the trainer leaves free.
    """
    if niceness and hasattr(os, "nice"):
        with contextlib.suppress(OSError):
            os.nice(niceness)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the trainer's to handle; EOF ends us
    evaluator = Evaluator(env_id, episodes, max_steps, slots=child_slots(episodes), env_kwargs=env_kwargs)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the trainer is gone (killed): nothing left to serve
            break
        if message is None:
            break
        ticket, slot, policy, seed = message
        try:
            claim = functools.partial(claims.take, slot, False)  # from the bottom
            conn.send((ticket, evaluator.run_episodes(policy, seed, claim), None))
        except Exception:  # report, keep serving
            conn.send((ticket, None, traceback.format_exc()))
    evaluator.close()


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored while a child process starts (main thread only; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class BackgroundEvaluator:
    """Runs evaluations in a child process, so training continues on the other core.

    A trainer that has to wait for a result (``collect(block=True)``) does not idle: it takes
    the queued evaluations' episodes that the child has not started, from the top, one at a
    time. Results are the same as ``Evaluator.run`` with the same policy snapshot and seed,
    whoever ran which episode. If the child cannot start or dies (for example a script fed
    through stdin, which ``spawn`` cannot re-import), the jobs run in the foreground instead,
    with one warning.
    """

    def __init__(
        self,
        env_id: str,
        episodes: int,
        max_steps: int,
        niceness: int = EVAL_NICENESS,
        env_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        self._args = (env_id, episodes, max_steps)
        self._env_kwargs = dict(env_kwargs or {})
        self._jobs: dict[int, tuple[FrozenPolicy, int]] = {}  # in flight, kept for the fallback
        self._done: list[tuple[int, EvalResult]] = []  # finished, not yet collected
        self._slot: dict[int, int] = {}  # ticket -> its row in the shared claims
        self._taken: dict[int, dict[int, EpisodeOutcome]] = {}  # ticket -> episodes run here
        self._local: Evaluator | None = None  # the fallback: everything in the foreground
        self._helper: Evaluator | None = None  # one environment, for the episodes taken here
        self._errors: list[str] = []  # tracebacks from the child, raised by collect
        self.episodes_here = 0  # episodes the waiting trainer ran itself
        ctx = mp.get_context("spawn")
        self._claims = _Claims(ctx, MAX_IN_FLIGHT)
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(
            target=_worker, args=(*self._args, child, niceness, self._claims, self._env_kwargs), daemon=True
        )
        with _sigint_ignored():  # inherited through exec, so the child's start-up is covered too
            self._process.start()
        child.close()

    @property
    def in_flight(self) -> int:
        return len(self._jobs) + len(self._done)

    def submit(self, ticket: int, policy: FrozenPolicy, seed: int) -> None:
        if ticket in self._jobs or any(t == ticket for t, _ in self._done):
            raise ValueError(f"evaluation {ticket} is already in flight")
        slot = self._free_slot() if self._local is None else None
        self._jobs[ticket] = (policy, seed)
        if slot is not None:
            self._slot[ticket] = slot
            self._claims.open(slot, self._args[1])
            try:
                self._conn.send((ticket, slot, policy, seed))
                return
            except OSError:
                self._fall_back()
        self._run_locally()

    def _free_slot(self) -> int:
        used = set(self._slot.values())
        slot = next((i for i in range(MAX_IN_FLIGHT) if i not in used), None)
        if slot is None:
            raise RuntimeError(f"more than {MAX_IN_FLIGHT} evaluations in flight")
        return slot

    def busy(self) -> bool:
        """Whether the child is still working on a job (finished results are kept for ``collect``)."""
        if self._local is not None:
            return False
        try:
            while self._jobs and self._conn.poll():
                self._receive()
        except (EOFError, OSError):
            return False  # collect() falls back to the foreground
        return bool(self._jobs)

    def collect(self, block: bool) -> list[tuple[int, EvalResult]]:
        """Finished results, oldest first; with ``block``, wait for at least one, helping meanwhile."""
        while self._local is None and self._jobs:
            try:
                if self._conn.poll():
                    self._receive()
                    continue
                if not block or self._done or self._errors:
                    break
            except (EOFError, OSError):
                self._fall_back()
                break
            if self._take_one():  # an episode the child has not started, run here
                continue
            try:  # nothing left to take: wait for the child
                self._receive()
            except (EOFError, OSError):
                self._fall_back()
                break
        if self._local is not None:
            self._run_locally()
        if self._errors:
            errors, self._errors = self._errors, []
            raise RuntimeError("background evaluation failed:\n" + "\n".join(errors))
        out, self._done = self._done, []
        return sorted(out)

    def _receive(self) -> None:
        """One reply from the child: its episodes, merged with those run here, into ``_done``."""
        ticket, outcomes, error = self._conn.recv()
        policy, seed = self._jobs.pop(ticket)
        del self._slot[ticket]
        taken = self._taken.pop(ticket, {})
        if error is not None:
            self._errors.append(error)
            return
        outcomes = {**outcomes, **taken}
        missing = [e for e in range(self._args[1]) if e not in outcomes]  # a run here was interrupted
        for episode in missing:
            outcomes.update(self._run_here(policy, seed, episode))
        self._done.append((ticket, summarize(outcomes)))

    def _run_here(self, policy: FrozenPolicy, seed: int, episode: int) -> dict[int, EpisodeOutcome]:
        if self._helper is None:
            self._helper = Evaluator(*self._args, slots=1, env_kwargs=self._env_kwargs)
        self.episodes_here += 1
        return self._helper.run_episodes(policy, seed, functools.partial(next, iter([episode]), None))

    def _take_one(self) -> bool:
        """Run one episode that the child has not claimed, of the oldest queued evaluation with one left."""
        for ticket in sorted(self._jobs):
            episode = self._claims.take(self._slot[ticket], from_top=True)
            if episode is None:
                continue
            policy, seed = self._jobs[ticket]
            self._taken.setdefault(ticket, {}).update(self._run_here(policy, seed, episode))
            return True
        return False

    def _fall_back(self) -> None:
        warnings.warn("background evaluation unavailable; evaluating in the foreground", RuntimeWarning,
                      stacklevel=3)
        self._local = Evaluator(*self._args, env_kwargs=self._env_kwargs)

    def _run_locally(self) -> None:
        assert self._local is not None
        self._slot.clear()
        self._taken.clear()
        for ticket in sorted(self._jobs):
            policy, seed = self._jobs.pop(ticket)
            self._done.append((ticket, self._local.run(policy, seed)))

    def close(self) -> None:
        if self._process.is_alive():
            with contextlib.suppress(OSError):
                self._conn.send(None)
            self._process.join(timeout=5)
            if self._process.is_alive():
                self._process.terminate()
        self._conn.close()
        for evaluator in (self._local, self._helper):
            if evaluator is not None:
                evaluator.close()


def moving_average(values: np.ndarray, window: int = 10) -> np.ndarray:
    """Trailing moving average over ``window`` points (shorter at the start), same length."""
    values = np.asarray(values, dtype=np.float64)
    csum = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(1, len(values) + 1)
    lo = np.maximum(idx - window, 0)
    return (csum[idx] - csum[lo]) / (idx - lo)


def align_on_grid(
    runs: Sequence[tuple[np.ndarray, np.ndarray]], grid: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Put every seed's ``(steps, returns)`` on one grid of training steps by linear interpolation.

    The default grid is the first run's evaluation steps, cut to the range all runs cover.
    Returns ``(grid, matrix [seeds, len(grid)])``.
    """
    if grid is None:
        last = min(float(s[-1]) for s, _ in runs)
        first = max(float(s[0]) for s, _ in runs)
        base = np.asarray(runs[0][0], dtype=np.float64)
        grid = base[(base >= first) & (base <= last)]
    matrix = np.stack([np.interp(grid, s, r) for s, r in runs])
    return grid, matrix


def max_average_return(runs: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float, float]:
    """Tables 1 and 2: average over seeds on one grid, take the max over the grid.

    Returns ``(max average return, std across seeds at that point, training step of it)``.
    """
    grid, matrix = align_on_grid(runs)
    mean = matrix.mean(axis=0)
    best = int(np.argmax(mean))
    return float(mean[best]), float(matrix[:, best].std()), float(grid[best])
