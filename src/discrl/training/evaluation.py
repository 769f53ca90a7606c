"""Deterministic evaluation: the episode runner and the frozen policy it runs (SPEC section 5).

The background process that runs evaluations while training goes on is ``discrl.training.background``;
the statistics over seeds are ``discrl.analysis.statistics``.
"""

from __future__ import annotations

import contextlib
import functools
import glob
import itertools
import math
import os
import sys
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from discrl.math.normalization import normalize_array
from discrl.math.numpy_actor import NumpyActor
from discrl.training.env_state import unsaveable_reason
from discrl.training.envs import EnvError, EnvFailure, make_env, registration

__all__ = ["Evaluator", "summarize", "FrozenPolicy", "EvalResult", "EpisodeOutcome", "Claim", "evaluation_after",
           "evaluator_as_built_by", "filming", "INSTALL_VIDEO", "refuse_non_finite_observation"]

INSTALL_VIDEO = 'pip install "discrl[video]"'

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


def refuse_non_finite_observation(obs: np.ndarray) -> None:
    """``predict``'s check: ``ValueError`` naming the entries (one observation) or rows (a batch) that
    hold NaN or inf, instead of a NaN action; training stops on such an observation too."""
    if np.isfinite(obs).all():
        return
    bad = np.flatnonzero(~np.isfinite(obs)) if obs.ndim == 1 else np.flatnonzero(~np.isfinite(obs).all(axis=1))
    where = "entries" if obs.ndim == 1 else "rows"
    raise ValueError(f"observation: NaN or inf in {where} {bad[:10].tolist()}; no action can be computed")


@contextlib.contextmanager
def evaluation_after(iteration: int) -> Iterator[None]:
    """An ``EnvFailure`` inside says which iteration's evaluation it ended."""
    try:
        yield
    except EnvFailure as exc:
        raise EnvFailure(f"evaluation after iteration {iteration}: {exc}") from exc.__cause__


def _checked(episode: int, step: int, observation: Any, reward: float) -> np.ndarray:
    """The observation as an array; ``EnvFailure`` where it or the reward is not finite, as in training."""
    observation = np.asarray(observation)
    if not math.isfinite(reward):
        raise EnvFailure(f"episode {episode}, step {step}: non-finite reward {reward}")
    if not np.isfinite(observation).all():
        where = int(np.flatnonzero(~np.isfinite(observation))[0])
        raise EnvFailure(f"episode {episode}, step {step}: non-finite observation {observation.flat[where]}, "
                         f"dimension {where}")
    return observation


class Evaluator:
    """Runs ``episodes`` deterministic episodes, up to ``slots`` side by side, one batched forward per step.

    Episode ``i`` starts from ``reset(seed=seed + i)`` and its observation always sits in row ``i``
    of one ``[episodes, obs_dim]`` array that the policy sees whole, so its trajectory does not
    depend on which episodes run beside it, or in which process: an evaluation split between
    processes (``run_episodes`` with a shared ``claim``) gives the same returns as ``run``.
    Nor on the episodes run before it: MuJoCo's reset restores the whole simulator, but a Box2D
    world keeps its contact and broad-phase state across resets, so every episode of a task that
    is not MuJoCo's starts in a newly made environment (``fresh_env_per_episode``).
    ``policy`` maps a batch of *raw* observations to actions; the caller freezes the normalisation
    statistics inside it. At most ``max_steps // episodes`` environment steps per episode.
    ``env_kwargs`` go to ``gymnasium.make``; ``make`` builds the environments instead, one slot with a
    new environment for every episode, in episode order (``filming``). An environment that raises, or
    gives a non-finite observation or reward, ends the evaluation with ``EnvFailure``.
    """

    def __init__(
        self,
        env_id: str,
        episodes: int,
        max_steps: int = 20480,
        slots: int | None = None,
        env_kwargs: Mapping[str, Any] | None = None,
        make: Callable[[], gym.Env] | None = None,
    ) -> None:
        self.episodes = episodes
        self._make = make or functools.partial(make_env, env_id, env_kwargs)
        self.envs: list[gym.Env] = [self._make() for _ in range(1 if make else slots or episodes)]
        self.fresh_env_per_episode = make is not None or unsaveable_reason(self.envs[0]) is not None
        self._used = [False] * len(self.envs)  # whether the slot's environment has run an episode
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
                if self._used[k] and self.fresh_env_per_episode:
                    self.envs[k].close()
                    self.envs[k] = self._make()
                self._used[k] = True
                first, _ = self._env_call(episode, 0, self.envs[k].reset, seed=seed + episode)
                first = _checked(episode, 0, first, 0.0)
                if obs is None:
                    obs = np.zeros((self.episodes, *first.shape), dtype=first.dtype)
                obs[episode] = first
                live[k] = episode
            if not live:
                return out
            assert obs is not None
            actions = np.clip(policy(obs), self.low, self.high)  # all rows: each episode's row alone decides
            for k, episode in list(live.items()):
                steps[episode] += 1
                o, r, terminated, truncated, _ = self._env_call(episode, steps[episode], self.envs[k].step,
                                                                actions[episode])
                obs[episode] = _checked(episode, steps[episode], o, float(r))
                returns[episode] += float(r)
                if terminated or truncated or steps[episode] >= self.max_episode_steps:
                    out[episode] = (float(returns[episode]), int(steps[episode]), bool(terminated or truncated))
                    del live[k]
                    free.append(k)

    @staticmethod
    def _env_call(episode: int, step: int, call: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        try:
            return call(*args, **kwargs)
        except Exception as exc:
            what = "reset" if step == 0 else f"step {step}"
            raise EnvFailure(f"episode {episode}, {what}: the environment raised {type(exc).__name__}: {exc}") from exc

    def close(self) -> None:
        for env in self.envs:
            env.close()


REGISTER_AT_IMPORT = ('register the environment where your script or module is imported, not under '
                      '`if __name__ == "__main__":` (the evaluation process imports the script without running that '
                      'block), or name it as \'module:EnvId\', or set eval_async=False')


def evaluator_as_built_by(parents: str, env_id: str, episodes: int, max_steps: int, slots: int,
                          env_kwargs: Mapping[str, Any]) -> tuple[Evaluator | None, str | None]:
    """An evaluator in a process of its own, or why it cannot be the parent's: this process builds the
    task otherwise (``parents``: the parent's ``envs.registration``), or not at all."""
    try:
        here = registration(env_id)  # compared before any environment is built
        if here != parents:
            return None, (f"the evaluation process builds {env_id!r} otherwise ({here}; the trainer: {parents}): "
                          f"{REGISTER_AT_IMPORT}")
        return Evaluator(env_id, episodes, max_steps, slots=slots, env_kwargs=env_kwargs), None
    except Exception as exc:
        return None, (f"the evaluation process cannot build {env_id!r} ({type(exc).__name__}: {exc}): "
                      f"{REGISTER_AT_IMPORT}")


class _Filmed(gym.wrappers.RecordVideo):
    """Gymnasium's ``RecordVideo`` filming every episode, its file named ``name_prefix``.mp4; a file that
    cannot be written is an ``EnvFailure``."""

    def start_recording(self, video_name: str) -> None:
        super().start_recording(self.name_prefix)

    def stop_recording(self) -> None:
        try:
            super().stop_recording()
        except Exception as exc:
            raise EnvFailure(f"writing {self.name_prefix}.mp4 into {self.video_folder}: {type(exc).__name__}: "
                             f"{exc}") from exc


def _off_screen() -> None:
    """Where no window can be shown (Linux without X11 or Wayland), MuJoCo renders with EGL and pygame
    (Box2D, classic control) with SDL's dummy driver, unless ``MUJOCO_GL`` or ``SDL_VIDEODRIVER`` say
    otherwise. For the whole process: MuJoCo reads its variable when it first renders."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("MUJOCO_GL", "egl")
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def filming(env_id: str, env_kwargs: Mapping[str, Any] | None, folder: str | Path, name: str) -> Callable[[], gym.Env]:
    """A maker of environments that film their episode: the n-th one made writes ``folder/name-episode-n.mp4``
    (an ``Evaluator`` given it as ``make`` runs episode n in its n-th environment).

    Rendering does not change the episode: the same seed gives the same returns as without it (tested).
    ``RecordVideo`` holds the frames until the episode ends and MoviePy encodes them. Refused with
    ``EnvError`` before anything is written: without MoviePy, where ``folder`` holds videos of ``name``
    already (nothing is overwritten) or is a file, and (at the first ``make``) where the task cannot be
    built to render.
    """
    try:
        import moviepy  # noqa: F401
    except ImportError:
        raise EnvError(f"a video needs MoviePy: {INSTALL_VIDEO}") from None
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise EnvError(f"video folder {folder} is a file")
    there = sorted(folder.glob(f"{glob.escape(name)}-episode-*.mp4")) if folder.is_dir() else []
    if there:
        raise EnvError(f"{folder} holds videos of {name} already ({there[0].name}): remove them or give another "
                       f"folder")
    _off_screen()
    made = itertools.count()

    def make() -> gym.Env:
        try:
            env = make_env(env_id, {**(env_kwargs or {}), "render_mode": "rgb_array"})
        except Exception as exc:  # a task that takes no render_mode, or cannot render here
            raise EnvError(f"cannot film {env_id}: gymnasium.make(..., render_mode='rgb_array') raised "
                           f"{type(exc).__name__}: {exc}") from None
        with warnings.catch_warnings():  # the folder exists from the second episode on: files are named apart
            warnings.filterwarnings("ignore", message=".*Overwriting existing videos")
            return _Filmed(env, str(folder), episode_trigger=lambda _: True, name_prefix=f"{name}-episode-{next(made)}")

    return make
