"""An environment object, or a factory of one, where a Gymnasium id is expected: registered in this process
under an id of its own (``discrl/NAME-vN``), so that training, evaluation and checkpoints build it as they
build any task. The evaluation process gets the factory by cloudpickle (a lambda or a class of the user's
script or notebook works), and registers it under the same id before it builds anything.

An object is built again for each training and evaluation environment, from its spec where that builds
the same task (``gymnasium.make(env.spec)``, the wrappers made through it included), else as a deep copy
of the object as it was given: the object itself stays the caller's, never stepped or closed by discrl.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import re
from collections.abc import Callable
from typing import Any

import cloudpickle
import gymnasium as gym

__all__ = ["as_env_id", "factory_blob", "register_blob", "register_factory", "is_env_object_id",
           "ENV_OBJECT_NAMESPACE"]

ENV_OBJECT_NAMESPACE = "discrl"
_BLOBS: dict[str, bytes | None] = {}  # id -> its factory, cloudpickled (None: it cannot be pickled)
_COUNTER = itertools.count()


def is_env_object_id(env_id: str) -> bool:
    """Whether ``env_id`` names an environment object or factory registered by ``as_env_id`` (in some process)."""
    return env_id.startswith(f"{ENV_OBJECT_NAMESPACE}/")


def _name(env: Any) -> str:
    if isinstance(env, gym.Env):
        name = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    else:
        name = getattr(env, "__name__", type(env).__name__)
    return re.sub(r"[^A-Za-z0-9_]", "_", name.split("/")[-1].split("-v")[0]) or "Env"


def _builds_alike(env: gym.Env) -> bool:
    """Whether ``gymnasium.make(env.spec)`` gives an environment with ``env``'s spaces (its own wrappers, applied
    by hand rather than through ``make``, are not in the spec)."""
    if env.spec is None:
        return False
    try:
        other = gym.make(env.spec)
    except Exception:
        return False
    try:
        return other.observation_space == env.observation_space and other.action_space == env.action_space
    finally:
        other.close()


def _object_factory(env: gym.Env) -> Callable[..., gym.Env]:
    spec = env.spec if _builds_alike(env) else None
    original = copy.deepcopy(env) if spec is None else None  # as given, before anyone steps it

    def build(**kwargs: Any) -> gym.Env:
        return gym.make(spec, **kwargs) if spec is not None else copy.deepcopy(original)

    return build


def _checked_factory(factory: Callable[..., Any], name: str) -> Callable[..., gym.Env]:
    def build(**kwargs: Any) -> gym.Env:
        env = factory(**kwargs)
        if not isinstance(env, gym.Env):
            raise TypeError(f"the factory {name} gave a {type(env).__name__}, not a gymnasium.Env")
        return env

    return build


def as_env_id(env: Any) -> str:
    """``env`` itself if it is an id; an environment object or a callable that returns one, registered under an
    id of its own in this process. ``TypeError`` for anything else."""
    if isinstance(env, str):
        return env
    if isinstance(env, gym.Env):
        entry = _object_factory(env)
    elif callable(env):
        entry = _checked_factory(env, _name(env))
    else:
        raise TypeError(f"env: a Gymnasium id such as 'Hopper-v5', a gymnasium.Env, or a callable that returns one; "
                        f"not a {type(env).__name__}")
    env_id = f"{ENV_OBJECT_NAMESPACE}/{_name(env)}-v{next(_COUNTER)}"
    while env_id in gym.registry:
        env_id = f"{ENV_OBJECT_NAMESPACE}/{_name(env)}-v{next(_COUNTER)}"
    gym.register(env_id, entry_point=entry, disable_env_checker=True)
    try:
        _BLOBS[env_id] = cloudpickle.dumps(entry)
    except Exception:  # a task that cannot be pickled: evaluated in this process (one warning says why)
        _BLOBS[env_id] = None
    return env_id


def register_factory(name: str, factory: Callable[..., Any]) -> str:
    """A factory that a module defines (``--env module:callable``), registered once under ``discrl-module/NAME``:
    every process that imports the module gets the same id, so nothing is pickled for the evaluator."""
    env_id = f"{ENV_OBJECT_NAMESPACE}-module/{name}"
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=_checked_factory(factory, name), disable_env_checker=True)
    return env_id


def factory_blob(env_id: str) -> bytes | None:
    """The cloudpickled factory of an id that ``as_env_id`` registered here (``None`` for any other id)."""
    return _BLOBS.get(env_id)


def register_blob(env_id: str, blob: bytes) -> None:
    """In another process (the evaluator), the factory of ``env_id`` as the trainer's process registered it."""
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=cloudpickle.loads(blob), disable_env_checker=True)
    _BLOBS[env_id] = blob


def digest(env_id: str) -> str | None:
    """The factory's fingerprint, as the evaluation process compares it with the trainer's."""
    blob = _BLOBS.get(env_id)
    return hashlib.sha256(blob).hexdigest()[:16] if blob is not None else None
