"""Deterministic evaluation and the paper's aggregate statistics (SPEC section 5)."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from discrl.envs import _make
from discrl.normalization import normalize_array
from discrl.policy import NumpyActor

__all__ = [
    "Evaluator",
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


class Evaluator:
    """Runs ``episodes`` episodes side by side, one batched forward per step for the live ones.

    ``policy`` maps a batch of *raw* observations to actions; the caller freezes the
    normalisation statistics inside it. At most ``max_steps`` environment steps in all.
    """

    def __init__(self, env_id: str, episodes: int, max_steps: int = 20480) -> None:
        self.envs: list[gym.Env] = [_make(env_id) for _ in range(episodes)]
        self.max_steps = max_steps
        space = self.envs[0].action_space
        self.low, self.high = space.low, space.high  # type: ignore[attr-defined]

    def run(self, policy: Policy, seed: int) -> EvalResult:
        """Return ``(mean return, per-episode returns, environment steps used)``."""
        obs = np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)])
        returns = np.zeros(len(self.envs))
        live = np.ones(len(self.envs), dtype=bool)
        finished: list[float] = []
        steps = 0
        while live.any() and steps < self.max_steps:
            idx = np.flatnonzero(live)
            actions = np.clip(policy(obs[idx]), self.low, self.high)
            for j, i in enumerate(idx):
                o, r, terminated, truncated, _ = self.envs[i].step(actions[j])
                obs[i] = o
                returns[i] += float(r)
                steps += 1
                if terminated or truncated:
                    live[i] = False
                    finished.append(float(returns[i]))
        episode_returns = finished if finished else [float(r) for r in returns]
        return float(np.mean(episode_returns)), episode_returns, steps

    def close(self) -> None:
        for env in self.envs:
            env.close()


EVAL_NICENESS = 19  # the evaluator yields its core to the trainer's threads (docs/performance.md)


def _worker(env_id: str, episodes: int, max_steps: int, conn: Any, niceness: int = EVAL_NICENESS) -> None:
    """Child process: evaluate each ``(ticket, policy, seed)`` received, send ``(ticket, result)`` back.

    It runs at the lowest scheduling priority: a multi-threaded update needs both cores, and a
    busy evaluator beside it stalls every one of the update's parallel regions (6.6x the time
    measured here); at low priority it takes only the cycles the trainer leaves free.
    """
    if niceness and hasattr(os, "nice"):
        with contextlib.suppress(OSError):
            os.nice(niceness)
    evaluator = Evaluator(env_id, episodes, max_steps)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the trainer is gone (killed): nothing left to serve
            break
        if message is None:
            break
        ticket, policy, seed = message
        try:
            conn.send((ticket, evaluator.run(policy, seed), None))
        except Exception:  # report, keep serving
            conn.send((ticket, None, traceback.format_exc()))
    evaluator.close()


class BackgroundEvaluator:
    """Runs evaluations in a child process, so training continues on the other core.

    Results are the same as ``Evaluator.run`` with the same policy snapshot and seed. If the
    child cannot start or dies (for example a script fed through stdin, which ``spawn``
    cannot re-import), the jobs run in the foreground instead, with one warning.
    """

    def __init__(self, env_id: str, episodes: int, max_steps: int, niceness: int = EVAL_NICENESS) -> None:
        self._args = (env_id, episodes, max_steps)
        self._jobs: dict[int, tuple[FrozenPolicy, int]] = {}  # in flight, kept for the fallback
        self._done: list[tuple[int, EvalResult]] = []  # finished in the foreground
        self._local: Evaluator | None = None
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_worker, args=(*self._args, child, niceness), daemon=True)
        self._process.start()
        child.close()

    @property
    def in_flight(self) -> int:
        return len(self._jobs) + len(self._done)

    def submit(self, ticket: int, policy: FrozenPolicy, seed: int) -> None:
        self._jobs[ticket] = (policy, seed)
        if self._local is None:
            try:
                self._conn.send((ticket, policy, seed))
                return
            except OSError:
                self._fall_back()
        self._run_locally()

    def busy(self) -> bool:
        """Whether the child is still working on a job (finished results are kept for ``collect``)."""
        if self._local is not None:
            return False
        try:
            while self._jobs and self._conn.poll():
                ticket, result, error = self._conn.recv()
                if error is not None:
                    raise RuntimeError(f"background evaluation failed:\n{error}")
                del self._jobs[ticket]
                self._done.append((ticket, result))
        except (EOFError, OSError):
            return False  # collect() falls back to the foreground
        return bool(self._jobs)

    def collect(self, block: bool) -> list[tuple[int, EvalResult]]:
        """Finished results, oldest first; with ``block``, wait for at least one."""
        out, self._done = self._done, []
        try:
            while self._local is None and self._jobs and (self._conn.poll() or (block and not out)):
                ticket, result, error = self._conn.recv()
                if error is not None:
                    raise RuntimeError(f"background evaluation failed:\n{error}")
                del self._jobs[ticket]
                out.append((ticket, result))
        except (EOFError, OSError):
            self._fall_back()
            self._run_locally()
            out, self._done = out + self._done, []
        return out

    def _fall_back(self) -> None:
        warnings.warn("background evaluation unavailable; evaluating in the foreground", RuntimeWarning,
                      stacklevel=3)
        self._local = Evaluator(*self._args)

    def _run_locally(self) -> None:
        assert self._local is not None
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
        if self._local is not None:
            self._local.close()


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
