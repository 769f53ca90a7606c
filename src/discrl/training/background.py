"""Evaluation in a child process while training goes on, with the same results as in the foreground.

``BackgroundEvaluator`` runs the queued evaluations' episodes in a child process at the lowest
priority; a trainer that has to wait takes the episodes the child has not started.
``Evaluations`` decides when the protocol evaluates, with which seeds, and in which process.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
import os
import signal
import traceback
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from discrl.common.signals import sigint_ignored
from discrl.training.env_objects import factory_blob, register_blob
from discrl.training.envs import EnvFailure, registration
from discrl.training.evaluation import (
    EpisodeOutcome,
    EvalResult,
    Evaluator,
    FrozenPolicy,
    evaluation_after,
    evaluator_as_built_by,
    filming,
    summarize,
)

__all__ = ["BackgroundEvaluator", "Evaluations", "child_slots", "MAX_IN_FLIGHT",
           "refuse_training_in_a_spawned_import"]

EVAL_NICENESS = 19  # the evaluator takes only the cycles that the trainer's threads leave free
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


def _worker(env_id: str, episodes: int, max_steps: int, conn: Any, niceness: int, claims: _Claims,
            env_kwargs: dict[str, Any], parents: str, factory: bytes | None = None) -> None:
    """Child process: for each ``(eval_id, slot, policy, seed)`` received, run the episodes it can claim
    and send ``(eval_id, {episode: outcome}, error)`` back; ``(None, None, why)`` first, and end, where
    it cannot build the task as the parent does (``parents``: the parent's ``registration``).

    It runs at the lowest scheduling priority: a multi-threaded update needs every core, and a
    busy evaluator beside it stalls each of the update's parallel regions; at low priority it
    takes only the cycles the trainer leaves free.
    """
    if niceness and hasattr(os, "nice"):
        with contextlib.suppress(OSError):
            os.nice(niceness)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the trainer's to handle; EOF ends us
    if factory is not None:  # an environment object or factory of the trainer's: registered here as there
        register_blob(env_id, factory)
    evaluator, why = evaluator_as_built_by(parents, env_id, episodes, max_steps, child_slots(episodes), env_kwargs)
    if evaluator is None:
        with contextlib.suppress(OSError):
            conn.send((None, None, why))
        return
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the trainer is gone (killed): nothing left to serve
            break
        if message is None:
            break
        eval_id, slot, policy, seed = message
        try:
            claim = functools.partial(claims.take, slot, False)  # from the bottom
            conn.send((eval_id, evaluator.run_episodes(policy, seed, claim), None))
        except EnvFailure as exc:  # the task's fault: the trainer raises it as its own, with this traceback
            conn.send((eval_id, None, (str(exc), traceback.format_exc())))
        except Exception:  # report, keep serving
            conn.send((eval_id, None, traceback.format_exc()))
    evaluator.close()


def refuse_training_in_a_spawned_import() -> None:
    """End the evaluation process, with one line, when the user's script that it imports (``spawn`` imports
    the parent's ``__main__``) starts training at import, unguarded: the run would train twice, and
    write the parent's run folder. The parent then evaluates in the foreground."""
    if getattr(mp.current_process(), "_inheriting", False):  # multiprocessing's mark while a child starts
        import sys

        print('discrl: error: a process started with spawn (discrl\'s background evaluation, or a pool of your '
              'own) imported this script again, and it began to train there: put the training under '
              '`if __name__ == "__main__":`; a discrl run goes on, evaluating in the foreground',
              file=sys.stderr, flush=True)
        raise SystemExit(1)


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
        self._slot: dict[int, int] = {}  # eval_id -> its row in the shared claims
        self._taken: dict[int, dict[int, EpisodeOutcome]] = {}  # eval_id -> episodes run here
        self._local: Evaluator | None = None  # the fallback: everything in the foreground
        self._helper: Evaluator | None = None  # one environment, for the episodes taken here
        self._errors: list[tuple[int, Any]] = []  # the child's (eval_id, traceback or (EnvFailure's text, traceback))
        self._unavailable = ""  # why the child cannot evaluate, as it said before it ended
        self.episodes_here = 0  # episodes the waiting trainer ran itself
        ctx = mp.get_context("spawn")
        self._claims = _Claims(ctx, MAX_IN_FLIGHT)
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_worker, daemon=True, args=(
            *self._args, child, niceness, self._claims, self._env_kwargs, registration(env_id), factory_blob(env_id)))
        with sigint_ignored():  # inherited through exec, so the child's start-up is covered too
            self._process.start()
        child.close()

    @property
    def in_flight(self) -> int:
        return len(self._jobs) + len(self._done)

    def submit(self, eval_id: int, policy: FrozenPolicy, seed: int) -> None:
        if eval_id in self._jobs or any(t == eval_id for t, _ in self._done):
            raise ValueError(f"evaluation {eval_id} is already in flight")
        slot = self._free_slot() if self._local is None else None
        self._jobs[eval_id] = (policy, seed)
        if slot is not None:
            self._slot[eval_id] = slot
            self._claims.open(slot, self._args[1])
            try:
                self._conn.send((eval_id, slot, policy, seed))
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
            for eval_id, error in errors:
                if isinstance(error, tuple):
                    failure = EnvFailure(error[0])
                    failure.__cause__ = RuntimeError(f"in the evaluation process:\n{error[1]}")
                    with evaluation_after(eval_id):
                        raise failure
            raise RuntimeError("background evaluation failed:\n" + "\n".join(str(e) for _, e in errors))
        out, self._done = self._done, []
        return sorted(out)

    def _receive(self) -> None:
        """One reply from the child: its episodes, merged with those run here, into ``_done``."""
        eval_id, outcomes, error = self._conn.recv()
        if eval_id is None:  # the child could not start as the parent's evaluator, and has ended
            self._unavailable = error
            raise EOFError(error)
        policy, seed = self._jobs.pop(eval_id)
        del self._slot[eval_id]
        taken = self._taken.pop(eval_id, {})
        if error is not None:
            self._errors.append((eval_id, error))
            return
        outcomes = {**outcomes, **taken}
        missing = [e for e in range(self._args[1]) if e not in outcomes]  # a run here was interrupted
        for episode in missing:
            outcomes.update(self._run_here(eval_id, policy, seed, episode))
        self._done.append((eval_id, summarize(outcomes)))

    def _run_here(self, eval_id: int, policy: FrozenPolicy, seed: int, episode: int) -> dict[int, EpisodeOutcome]:
        if self._helper is None:
            self._helper = Evaluator(*self._args, slots=1, env_kwargs=self._env_kwargs)
        self.episodes_here += 1
        with evaluation_after(eval_id):
            return self._helper.run_episodes(policy, seed, functools.partial(next, iter([episode]), None))

    def _take_one(self) -> bool:
        """Run one episode that the child has not claimed, of the oldest queued evaluation with one left."""
        for eval_id in sorted(self._jobs):
            episode = self._claims.take(self._slot[eval_id], from_top=True)
            if episode is None:
                continue
            policy, seed = self._jobs[eval_id]
            self._taken.setdefault(eval_id, {}).update(self._run_here(eval_id, policy, seed, episode))
            return True
        return False

    def _fall_back(self) -> None:
        why = f" ({self._unavailable})" if self._unavailable else ""
        warnings.warn(f"background evaluation unavailable{why}; evaluating in the foreground", RuntimeWarning,
                      stacklevel=3)
        self._local = Evaluator(*self._args, env_kwargs=self._env_kwargs)

    def _run_locally(self) -> None:
        assert self._local is not None
        self._slot.clear()
        self._taken.clear()
        for eval_id in sorted(self._jobs):
            policy, seed = self._jobs.pop(eval_id)
            with evaluation_after(eval_id):
                self._done.append((eval_id, self._local.run(policy, seed)))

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


class Evaluations:
    """The protocol's evaluations during training: after which iterations, with which seeds, in which process.

    The starts are slots of ``eval_episodes`` seeds: slot ``k`` (counted over the run's whole life,
    resumes included) holds seeds ``seed * 1_000_003 + k * eval_episodes + 1`` on. The protocol's
    evaluations take one slot each; an evaluation of ``n`` episodes (``evaluate(n)``, ``discrl eval``)
    takes the next ``ceil(n / eval_episodes)`` slots. So its first episodes are the ones the next
    protocol evaluation would have run, and a run's evaluations never repeat a start. (A checkpoint
    written before the slots counted evaluations; for a run whose evaluations were all the protocol's
    the count is the same.)
    With ``eval_async`` they go to a ``BackgroundEvaluator``, started on first use.
    """

    def __init__(self, env_id: str, settings: Callable[[], Any]) -> None:
        self.env_id, self._settings = env_id, settings  # the trainer's settings as they are at each call
        self.count = 0
        self.background: BackgroundEvaluator | None = None
        self._foreground: Evaluator | None = None

    @property
    def settings(self) -> Any:
        return self._settings()

    def due(self, iteration: int) -> bool:
        """Whether the protocol evaluates after ``iteration`` (counted from 1)."""
        every = self.settings.eval_interval
        return bool(every) and iteration % every == 0

    def after_iteration(self, iteration: int, policy: FrozenPolicy) -> EvalResult | bool:
        """Evaluate ``policy`` for ``iteration``: the result, or ``True`` when it went to the background."""
        s = self.settings
        if not s.eval_async:
            with evaluation_after(iteration):
                return self.run(policy, s.eval_episodes)
        if self.background is None:
            self.background = BackgroundEvaluator(self.env_id, s.eval_episodes, s.eval_max_steps,
                                                  env_kwargs=s.env_kwargs)
        self.background.submit(iteration, policy, self._next_seed(s.eval_episodes))
        return True

    def run(self, policy: FrozenPolicy, episodes: int, video: tuple[str | Path, str] | None = None,
            seed: int | None = None) -> EvalResult:
        """``episodes`` episodes here and now, each capped at the protocol's ``eval_max_steps // eval_episodes``:
        episode i from ``reset(seed + i)``, by default from the run's next evaluation seed (``seed`` given: the
        run's sequence is left where it is); with ``video = (folder, name)`` each filmed to
        ``folder/name-episode-i.mp4`` (``filming``)."""
        s = self.settings
        per_episode = s.eval_max_steps // s.eval_episodes
        if video is not None:  # a one-off evaluator, each episode in an environment that films it; a refusal
            make = filming(self.env_id, s.env_kwargs, *video)  # comes before the run's seeds move on
            with contextlib.closing(Evaluator(self.env_id, episodes, per_episode * episodes, make=make)) as filmed:
                return filmed.run(policy, self._next_seed(episodes) if seed is None else seed)
        if self._foreground is None or len(self._foreground.envs) != episodes:
            if self._foreground is not None:
                self._foreground.close()
            self._foreground = Evaluator(self.env_id, episodes, per_episode * episodes, env_kwargs=s.env_kwargs)
        return self._foreground.run(policy, self._next_seed(episodes) if seed is None else seed)

    def _next_seed(self, episodes: int) -> int:
        """The first seed of the next free slot, and the slots ``episodes`` episodes take marked used."""
        slot = self.settings.eval_episodes
        seed = (self.settings.seed * 1_000_003 + self.count * slot + 1) % (2**31)
        self.count += -(-episodes // slot)
        return seed

    def close(self) -> None:
        for evaluator in (self._foreground, self.background):
            if evaluator is not None:
                evaluator.close()
        self._foreground = self.background = None
