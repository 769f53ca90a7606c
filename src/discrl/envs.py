"""Environment construction and checks: Gymnasium tasks with flat Box observations and actions."""

from __future__ import annotations

import importlib
import json
from collections.abc import Mapping
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from discrl.config import Settings, SettingsError

__all__ = [
    "EnvError", "EnvFailure", "EnvColumns", "EnvPoolColumns", "make_sampler", "check_env_id", "check_envpool",
    "check_task", "TaskSpaces", "episode_limit", "registration", "env_state", "restore_env_state",
    "mjdata_state", "restore_mjdata_state", "unsaveable_reason", "PAPER_TASKS",
]

# The paper's tasks in today's versions (SPEC section 5), with the paper's budgets.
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
    """
    if ":" in env_id:
        module, env_id = env_id.split(":", 1)
        try:
            importlib.import_module(module)
        except Exception as exc:
            raise EnvError(f"cannot import {module!r} (which should register {env_id!r}): "
                           f"{type(exc).__name__}: {exc}") from None
    return _ALIASES.get(env_id, (env_id, {}))


def _make(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> gym.Env:
    """``gymnasium.make(env_id, **env_kwargs)``, aliases resolved."""
    base, kwargs = _registered(env_id)
    return gym.make(base, **{**kwargs, **(env_kwargs or {})})


class TaskSpaces(NamedTuple):
    """What a trainer reads off a task's spaces: the flat sizes and the action bounds (for predict)."""

    obs_dim: int
    act_dim: int
    low: np.ndarray
    high: np.ndarray


def _checked_spaces(env_id: str, env_kwargs: Mapping[str, Any] | None) -> TaskSpaces:
    """Build one instance and check its spaces, or raise ``EnvError``."""
    if _registered(env_id)[0] not in gym.registry:
        raise EnvError(f"unknown environment id {env_id!r} (not registered with Gymnasium)")
    try:
        env = _make(env_id, env_kwargs)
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
            raise EnvError(f"{env_id}: observation space {obs} is not a flat Box")
        return TaskSpaces(int(obs.shape[0]), int(act.shape[0]), act.low, act.high)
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
    """The time limit that ``gymnasium.make(env_id, **env_kwargs)`` gives (``None``: none)."""
    if env_kwargs and env_kwargs.get("max_episode_steps") is not None:  # None: gymnasium.make uses the spec's
        return env_kwargs["max_episode_steps"]
    return gym.spec(_registered(env_id)[0]).max_episode_steps


def registration(env_id: str) -> str:
    """How this process's registry builds ``env_id`` (entry point, keyword arguments, time limit), as text
    that another process compares: one that imported the user's script without running its
    ``if __name__ == "__main__":`` block may hold another registration, or none."""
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


def _wrappers(env: gym.Env) -> list[gym.Env]:
    chain = [env]
    while isinstance(chain[-1], gym.Wrapper):
        chain.append(chain[-1].env)
    return chain


def unsaveable_reason(env: gym.Env) -> str | None:
    """Why ``env_state`` cannot capture ``env`` (``None``: it can): only MuJoCo's simulator can be saved."""
    try:
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
    except ImportError:
        return "MuJoCo is not installed"
    if not isinstance(env.unwrapped, MujocoEnv):
        return f"{type(env.unwrapped).__name__} is not a MuJoCo task (its simulator's state cannot be saved)"
    return None


def env_state(env: gym.Env) -> dict[str, Any]:
    """Everything that decides ``env``'s next steps, as plain data: the simulator's state (``mjdata``,
    see ``mjdata_state``), the environment's RNG and every wrapper's counters (the time limit's elapsed
    steps). Only for ``unsaveable_reason(env) is None``."""
    base = env.unwrapped
    wrappers = {i: {k: v for k, v in vars(w).items() if k in _WRAPPER_FIELDS} for i, w in enumerate(_wrappers(env))}
    return {"mjdata": mjdata_state(base.model, base.data), "np_random": base.np_random.bit_generator.state,  # type: ignore[attr-defined]
            "wrappers": wrappers}


def restore_env_state(env: gym.Env, state: dict[str, Any]) -> None:
    """Put ``env`` (reset once, so its wrappers are ready) where ``env_state`` found it."""
    base = env.unwrapped
    if not isinstance(state["mjdata"], dict):  # bytes: a pickle of MjData, from checkpoint formats 1-3
        _restore_pickled_mjdata(base, state["mjdata"])
    else:
        restore_mjdata_state(base.model, base.data, state["mjdata"])
    base.np_random.bit_generator.state = state["np_random"]  # type: ignore[attr-defined]
    chain = _wrappers(env)
    for i, fields in state["wrappers"].items():
        vars(chain[int(i)]).update(fields)


def _restore_pickled_mjdata(base: Any, blob: bytes) -> None:
    """A checkpoint of formats 1-3 holds ``pickle.dumps(MjData)``; only read once the user trusts the file
    (``discrl.checkpoint.read_checkpoint(trusted=True)``), since a pickle can run code."""
    import pickle

    import mujoco

    mujoco.mj_copyData(base.data, base.model, pickle.loads(blob))


# The simulator's integration state (positions, velocities, actuator activations, the solver's warm start,
# controls, applied forces, mocap, user and plugin data, time), which mj_setState puts back.
_MJ_STATE = "mjSTATE_INTEGRATION"
# MjData's flags that say which derived quantities are up to date (read by sensors and by mj_rnePostConstraint).
_MJ_FLAGS = ("flg_energypos", "flg_energyvel", "flg_rnepost", "flg_subtreevel")


def _mjdata_arrays(model: Any, data: Any) -> dict[str, np.ndarray]:
    """MjData's arrays whose size the model fixes: the state and every derived quantity (body positions,
    centres of mass, contact forces), which rewards read before the next step recomputes them (Humanoid's
    centre of mass, Ant's torso position). The arrays sized by this step's contacts and constraints
    (``efc_*``, islands: empty in a new MjData, whatever the model) are left out: mj_step makes them anew."""
    import mujoco

    fresh = mujoco.MjData(model)
    arrays = {}
    for name in dir(data):
        if name.startswith("_"):
            continue
        value = getattr(data, name, None)
        model_sized = getattr(fresh, name, None)  # a new MjData has no contacts, constraints or islands yet
        if isinstance(value, np.ndarray) and model_sized is not None and model_sized.size and (
                model_sized.shape == value.shape):
            arrays[name] = value
    return arrays


def mjdata_state(model: Any, data: Any) -> dict[str, Any]:
    """A MuJoCo simulator's state as NumPy arrays and numbers, no pickle: ``mj_getState`` of the
    integration state, the fixed-size derived arrays and the up-to-date flags. ``restore_mjdata_state``
    puts it back so that the next steps are bit-identical to those of ``data``."""
    import mujoco

    spec = getattr(mujoco.mjtState, _MJ_STATE)
    physics = np.empty(mujoco.mj_stateSize(model, spec), np.float64)
    mujoco.mj_getState(model, data, physics, spec)
    return {"physics": physics, "arrays": {k: v.copy() for k, v in _mjdata_arrays(model, data).items()},
            "flags": {k: int(getattr(data, k)) for k in _MJ_FLAGS if hasattr(data, k)}}


def restore_mjdata_state(model: Any, data: Any, state: dict[str, Any]) -> None:
    """The counterpart of ``mjdata_state``; ``ValueError`` for a state of another model (an array of
    another shape or type, a name MjData has not, a state vector of another size)."""
    import mujoco

    spec = getattr(mujoco.mjtState, _MJ_STATE)
    physics = np.asarray(state["physics"])
    if physics.shape != (mujoco.mj_stateSize(model, spec),) or physics.dtype != np.float64:
        raise ValueError(f"a MuJoCo state of shape {physics.shape} ({physics.dtype}) for this model's "
                         f"{mujoco.mj_stateSize(model, spec)} numbers")
    live = _mjdata_arrays(model, data)
    for name, value in state["arrays"].items():
        value = np.asarray(value)
        if name not in live or live[name].shape != value.shape or live[name].dtype != value.dtype:
            raise ValueError(f"MjData.{name} of shape {value.shape} ({value.dtype}) does not fit this model")
    mujoco.mj_setState(model, data, physics, spec)
    for name, value in state["arrays"].items():
        live[name][...] = value
    for name, value in state["flags"].items():
        if name in _MJ_FLAGS:
            setattr(data, name, int(value))


# Wrapper attributes that change as an episode runs (TimeLimit, OrderEnforcing, the passive checker).
_WRAPPER_FIELDS = ("_elapsed_steps", "_has_reset", "checked_reset", "checked_step")


class EnvColumns:
    """``num_envs`` environments stepped in turn, each a column of the time-major store.

    The semantics of ``SyncVectorEnv`` with same-step autoreset, without its per-step
    bookkeeping of infos (a sizeable part of a cheap MuJoCo step):
    ``step`` returns the reset observation for a finished episode and its final
    observation in ``final_obs[i]``.
    """

    def __init__(self, env_id: str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None) -> None:
        self.envs = [_make(env_id, env_kwargs) for _ in range(num_envs)]
        space = self.envs[0].action_space
        assert isinstance(space, spaces.Box)
        self.low, self.high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.obs_dim = int(self.envs[0].observation_space.shape[0])  # type: ignore[index]

    def reset(self, seed: int) -> np.ndarray:
        for i, env in enumerate(self.envs):
            env.action_space.seed(seed + i)
        return np.stack([env.reset(seed=seed + i)[0] for i, env in enumerate(self.envs)]).astype(np.float32)

    def unsaveable_reason(self) -> str | None:
        return unsaveable_reason(self.envs[0])

    def state_dict(self) -> list[dict[str, Any]]:
        """Each environment's ``env_state``; only when ``unsaveable_reason()`` is ``None``."""
        return [env_state(env) for env in self.envs]

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        """Continue where ``state_dict`` was taken (after a ``reset``, which readies the wrappers)."""
        if len(states) != len(self.envs):
            raise ValueError(f"{len(states)} environment states for {len(self.envs)} environments")
        for env, state in zip(self.envs, states):
            restore_env_state(env, state)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        n = len(self.envs)
        obs = np.empty((n, self.obs_dim), np.float32)
        rewards = np.empty(n, np.float64)
        terminated = np.empty(n, bool)
        truncated = np.empty(n, bool)
        final_obs: dict[int, np.ndarray] = {}
        for i, env in enumerate(self.envs):
            o, r, term, trunc, _ = env.step(actions[i])
            try:
                rewards[i], terminated[i], truncated[i] = r, term, trunc
            except (TypeError, ValueError) as exc:  # not what the spaces promised
                raise EnvFailure(f"environment {i} returned a reward of shape {np.shape(r)}, where a reward is one "
                                 f"number ({exc})") from exc
            if term or trunc:
                final_obs[i] = np.asarray(o, np.float32)
                o, _ = env.reset()
            try:
                obs[i] = o
            except (TypeError, ValueError) as exc:
                raise EnvFailure(f"environment {i} returned an observation of shape {np.shape(o)}, where its "
                                 f"observation_space has shape ({self.obs_dim},) ({exc})") from exc
        return obs, rewards, terminated, truncated, final_obs

    def close(self) -> None:
        for env in self.envs:
            env.close()


def check_envpool(env_id: str) -> None:
    """Raise ``EnvError`` unless EnvPool is installed and provides ``env_id``."""
    try:
        import envpool
    except ImportError:
        raise EnvError("sampler 'envpool' needs the envpool package: pip install 'discrl[envpool]'") from None
    if env_id not in envpool.list_all_envs():
        raise EnvError(f"envpool has no task {env_id!r}; use sampler=gymnasium")


class EnvPoolColumns:
    """``num_envs`` environments stepped together by EnvPool's C++ thread pool (optional sampler).

    The interface and the same-step autoreset of ``EnvColumns``: EnvPool resets a finished
    environment on the *next* step, so a finished one is reset at once (``reset(env_id)``)
    and ``final_obs[i]`` keeps its last observation. EnvPool ships its own MuJoCo build and
    seeds its own reset noise, so runs match Gymnasium's in distribution, not bit for bit.
    """

    def __init__(self, env_id: str, num_envs: int) -> None:
        check_envpool(env_id)
        reference = _make(env_id)  # the Gymnasium task: action bounds, observation size, time limit
        space = reference.action_space
        assert isinstance(space, spaces.Box)
        self.env_id, self.num_envs = env_id, num_envs
        self.low, self.high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.obs_dim = int(reference.observation_space.shape[0])  # type: ignore[index]
        self.max_episode_steps = reference.spec.max_episode_steps if reference.spec else None
        reference.close()
        self.pool: Any = None

    def unsaveable_reason(self) -> str | None:
        return "EnvPool's environments cannot be saved"

    def state_dict(self) -> list[dict[str, Any]]:
        raise NotImplementedError(self.unsaveable_reason())

    def load_state_dict(self, states: list[dict[str, Any]]) -> None:
        raise NotImplementedError(self.unsaveable_reason())

    def reset(self, seed: int) -> np.ndarray:
        import envpool

        if self.pool is not None:
            self.pool.close()
        kwargs = {"max_episode_steps": self.max_episode_steps} if self.max_episode_steps else {}
        self.pool = envpool.make_gymnasium(self.env_id, num_envs=self.num_envs, seed=seed, **kwargs)
        obs, _ = self.pool.reset()
        return np.asarray(obs, np.float32)

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[int, np.ndarray]]:
        assert self.pool is not None, "reset first"
        obs, rewards, terminated, truncated, _ = self.pool.step(np.asarray(actions, np.float64))
        obs = np.asarray(obs, np.float32)
        terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
        final_obs: dict[int, np.ndarray] = {}
        ended = np.flatnonzero(terminated | truncated)
        if len(ended):
            for i in ended:
                final_obs[int(i)] = obs[i].copy()
            reset_obs, info = self.pool.reset(ended.astype(np.int32))
            obs[np.asarray(info["env_id"])] = reset_obs
        return obs, np.asarray(rewards, np.float64), terminated, truncated, final_obs

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool = None


def make_sampler(
    sampler: str, env_id: str, num_envs: int, env_kwargs: Mapping[str, Any] | None = None
) -> EnvColumns | EnvPoolColumns:
    """The training environments: ``"gymnasium"`` (``EnvColumns``) or ``"envpool"`` (no ``env_kwargs``)."""
    return EnvPoolColumns(env_id, num_envs) if sampler == "envpool" else EnvColumns(env_id, num_envs, env_kwargs)
