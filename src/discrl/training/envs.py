"""Environment construction and checks: Gymnasium tasks with flat Box observations and actions."""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from discrl.common.config import Settings, SettingsError
from discrl.training.env_objects import ENV_OBJECT_NAMESPACE, digest, register_factory

__all__ = [
    "EnvError", "EnvFailure", "make_env", "flat_observation", "FLATTENED", "check_env_id", "check_envpool",
    "check_task", "TaskSpaces", "episode_limit", "registration", "PAPER_TASKS",
]

# The paper's tasks in their current versions (SPEC section 5), with the paper's budgets.
PAPER_TASKS: dict[str, int] = {
    "Hopper-v5": 1_000_000,
    "Walker2d-v5": 1_000_000,
    "HalfCheetah-v5": 3_000_000,
    "Ant-v5": 3_000_000,
    "Humanoid-v5": 10_000_000,
    "HumanoidStandup-v5": 10_000_000,
    "BipedalWalker-v3": 3_000_000,
    "BipedalWalkerHardcore-v3": 3_000_000,
}


# Ids that Gymnasium no longer registers, built from a registered id with keyword arguments.
_ALIASES: dict[str, tuple[str, dict[str, Any]]] = {"BipedalWalkerHardcore-v3": ("BipedalWalker-v3", {"hardcore": True})}


class EnvError(ValueError):
    """The environment id is unknown or its spaces are not supported."""


class EnvFailure(RuntimeError):
    """An environment raised in ``step`` or ``reset``, or gave a non-finite observation or reward."""


def _registered(env_id: str) -> tuple[str, dict[str, Any]]:
    """The registered id that builds ``env_id``, and the keyword arguments it needs.

    ``module:EnvId`` (Gymnasium's form) imports ``module`` first, which registers ``EnvId``.
    ``module:callable`` names a factory instead: a function or class of ``module`` that returns a
    ``gymnasium.Env``, registered under an id of its own (the same in every process that imports it).
    """
    if ":" in env_id:
        module_name, env_id = env_id.split(":", 1)
        try:
            module = importlib.import_module(module_name)
        except Exception as exc:
            raise EnvError(f"cannot import {module_name!r} (which should register {env_id!r} or define it): "
                           f"{type(exc).__name__}: {exc}") from None
        if env_id not in gym.registry and env_id not in _ALIASES:
            factory = getattr(module, env_id, None)
            if not callable(factory):
                raise EnvError(f"{module_name!r} neither registers an environment id {env_id!r} nor defines a "
                               f"function or class {env_id!r} that returns a gymnasium.Env")
            return register_factory(f"{module_name}.{env_id}", factory), {}
    return _ALIASES.get(env_id, (env_id, {}))


FLATTENED = (spaces.Dict, spaces.Tuple)  # observation spaces the networks see flattened (FlattenObservation)


def make_env(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> gym.Env:
    """``gymnasium.make(env_id, **env_kwargs)``, aliases resolved; a Dict or Tuple observation space flattened
    into one vector by Gymnasium's ``FlattenObservation`` (the normaliser and the networks work on it)."""
    base, kwargs = _registered(env_id)
    env = gym.make(base, **{**kwargs, **(env_kwargs or {})})
    if isinstance(env.observation_space, FLATTENED):
        env = gym.wrappers.FlattenObservation(env)
    return env


def flat_observation(space: spaces.Space | None, observation: Any) -> Any:
    """An observation as the networks see it: one of a Dict or Tuple ``space`` (or a batch of them, as a
    vectorised environment gives a Dict: each entry with a leading axis) flattened as ``FlattenObservation``
    does; anything else as it is."""
    if space is None or not isinstance(observation, (Mapping, tuple, list)):
        return observation
    if isinstance(space, spaces.Dict) and isinstance(observation, Mapping):
        first = next(iter(space.spaces))
        leaf = np.asarray(observation[first])
        if leaf.ndim == len(space[first].shape or ()) + 1:  # a batch
            return np.stack([spaces.flatten(space, {k: np.asarray(v)[i] for k, v in observation.items()})
                             for i in range(leaf.shape[0])])
    if isinstance(observation, list) and not isinstance(space, spaces.Tuple):  # a list of observations
        return np.stack([spaces.flatten(space, o) for o in observation])
    return spaces.flatten(space, observation)


class TaskSpaces(NamedTuple):
    """What a trainer reads off a task's spaces: the flat sizes and the action bounds (for predict)."""

    obs_dim: int
    act_dim: int
    low: np.ndarray
    high: np.ndarray
    raw_observation: spaces.Space | None = None  # a Dict or Tuple space that the networks see flattened


def _checked_spaces(env_id: str, env_kwargs: Mapping[str, Any] | None) -> TaskSpaces:
    """Build one instance and check its spaces, or raise ``EnvError``."""
    if _registered(env_id)[0] not in gym.registry:
        raise EnvError(f"unknown environment id {env_id!r} (not registered with Gymnasium)")
    try:
        env = make_env(env_id, env_kwargs)
    except Exception as exc:  # a registered id whose dependencies are missing, or a bad keyword
        with_kwargs = f" with env_kwargs {dict(env_kwargs)}" if env_kwargs else ""
        raise EnvError(f"cannot build {env_id!r}{with_kwargs}: {type(exc).__name__}: {exc}") from None
    try:
        act, obs = env.action_space, env.observation_space
        if not isinstance(act, spaces.Box):
            raise EnvError(f"{env_id}: action space {act} is not continuous (need gymnasium.spaces.Box)")
        if len(act.shape) != 1:
            raise EnvError(f"{env_id}: action space must be flat, got shape {act.shape}")
        if not np.issubdtype(act.dtype, np.floating):
            raise EnvError(f"{env_id}: action space {act} holds {act.dtype} numbers; the Gaussian policy's actions "
                           f"are real numbers (need a float Box)")
        if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
            raise EnvError(f"{env_id}: observation space {obs} is not a flat Box (a Box of shape (n,), or a Dict or "
                           f"Tuple of spaces, which is flattened; wrap an image task in your own encoder)")
        raw = env.env.observation_space if isinstance(env, gym.wrappers.FlattenObservation) else None
        return TaskSpaces(int(obs.shape[0]), int(act.shape[0]), act.low, act.high, raw)
    finally:
        env.close()


def check_env_id(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> tuple[int, int]:
    """Build one instance and check it; return ``(obs_dim, act_dim)`` or raise ``EnvError``."""
    task = _checked_spaces(env_id, env_kwargs)
    return task.obs_dim, task.act_dim


def check_task(env_id: str, settings: Settings) -> TaskSpaces:
    """What a trainer needs before it can run ``env_id`` with ``settings``: its spaces, checked.

    Raises ``EnvError`` (task, EnvPool) or ``SettingsError`` (CUDA asked for but absent).
    """
    import torch

    if settings.device.startswith("cuda") and not torch.cuda.is_available():
        raise SettingsError(f"device: {settings.device!r} requested but CUDA is not available")
    task = _checked_spaces(env_id, settings.env_kwargs)
    if settings.sampler == "envpool":
        check_envpool(env_id)
    return task


def episode_limit(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> int | None:
    """The time limit that ``gymnasium.make(env_id, **env_kwargs)`` gives (``None``: none). For an environment
    object or factory, whose registration has none, the ``TimeLimit`` that the environment it builds holds."""
    if env_kwargs and env_kwargs.get("max_episode_steps") is not None:  # None: gymnasium.make uses the spec's
        return env_kwargs["max_episode_steps"]
    base = _registered(env_id)[0]
    limit = gym.spec(base).max_episode_steps
    if limit is None and base.startswith(ENV_OBJECT_NAMESPACE):
        env = make_env(env_id, env_kwargs)
        try:
            inner: Any = env
            while isinstance(inner, gym.Wrapper) and limit is None:
                limit = inner._max_episode_steps if isinstance(inner, gym.wrappers.TimeLimit) else None
                inner = inner.env
        finally:
            env.close()
    return limit


def registration(env_id: str) -> str:
    """How this process's registry builds ``env_id`` (entry point, keyword arguments, time limit), as text
    that another process compares: one that imported the user's script without running its
    ``if __name__ == "__main__":`` block may hold another registration, or none."""
    if (fingerprint := digest(env_id)) is not None:
        return f"an environment object or factory, cloudpickled {fingerprint}"
    base, kwargs = _registered(env_id)
    spec = gym.spec(base)
    entry = spec.entry_point
    if not isinstance(entry, str):  # a class or function; the script it lives in is __mp_main__ in a spawned child
        module = getattr(entry, "__module__", "?")
        entry = f"{'__main__' if module == '__mp_main__' else module}.{getattr(entry, '__qualname__', '?')}"
    arguments = sorted(((str(k), _as_text(v)) for k, v in {**spec.kwargs, **kwargs}.items()), key=lambda kv: kv[0])
    return f"entry point {entry}, kwargs {dict(arguments)}, max_episode_steps {spec.max_episode_steps}"


def _as_text(value: Any) -> str:
    """``value`` as text that two processes write alike (objects by their type, not their address)."""
    try:
        return json.dumps(value, sort_keys=True, default=lambda o: type(o).__qualname__)
    except (TypeError, ValueError):  # keys of mixed types, a circular structure
        return f"<{type(value).__qualname__}>"


def check_envpool(env_id: str) -> None:
    """Raise ``EnvError`` unless EnvPool is installed and provides ``env_id``."""
    try:
        import envpool
    except ImportError:
        raise EnvError("sampler 'envpool' needs the envpool package: pip install 'discrl[envpool]'") from None
    if env_id not in envpool.list_all_envs():
        raise EnvError(f"envpool has no task {env_id!r}; use sampler=gymnasium")
