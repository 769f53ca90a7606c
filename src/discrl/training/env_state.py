"""A task's state as plain data, to go on exactly after a resume: MuJoCo's simulator as arrays (no pickle),
the environment's RNG and its wrappers' counters; and why a task that is not MuJoCo's cannot be saved."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["env_state", "restore_env_state", "mjdata_state", "restore_mjdata_state", "unsaveable_reason"]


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
    (``discrl.training.checkpoint.read_checkpoint(trusted=True)``), since a pickle can run code."""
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
