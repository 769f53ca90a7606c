"""A Stable-Baselines3 model's state as data, no pickle: its parameters and optimisers (``get_parameters``),
the variables beside them (SAC's log entropy coefficient), its counters, its action noise, VecNormalize's
statistics, and an off-policy replay buffer's filled rows; each with the counterpart that puts it back."""

from __future__ import annotations

from typing import Any

import numpy as np

from discrl.common.config import SettingsError

__all__ = ["replay_state", "load_replay_state", "sb3_state", "load_sb3_state", "vec_normalize_state",
           "load_vec_normalize_state"]


_BUFFER_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def replay_state(buffer: Any) -> dict[str, Any]:
    """An SB3 replay buffer's filled rows only (SB3's own save writes every preallocated row), as tensors
    that share the buffer's memory: ``torch.save`` writes a tensor's bytes as they are, a NumPy array
    through pickle, copied several times over and half again as large."""
    import torch

    rows = buffer.buffer_size if buffer.full else buffer.pos
    # with optimize_memory_usage, the last transition's next observation is the observation row after it
    ahead = {"observations": 1} if getattr(buffer, "optimize_memory_usage", False) and not buffer.full else {}
    arrays = {name: torch.from_numpy(getattr(buffer, name)[: rows + ahead.get(name, 0)]) for name in _BUFFER_ARRAYS
              if isinstance(getattr(buffer, name, None), np.ndarray)}
    return {"pos": int(buffer.pos), "full": bool(buffer.full), "buffer_size": int(buffer.buffer_size),
            "arrays": arrays}


def load_replay_state(buffer: Any, state: dict[str, Any]) -> None:
    if int(state["buffer_size"]) != buffer.buffer_size:
        raise SettingsError(f"the checkpoint's replay buffer holds {state['buffer_size']} rows, the model's "
                            f"{buffer.buffer_size}")
    for name, rows in state["arrays"].items():  # tensors, or NumPy arrays in checkpoints of an older format
        getattr(buffer, name)[: len(rows)] = np.asarray(rows)
    buffer.pos, buffer.full = int(state["pos"]), bool(state["full"])


# SB3's counters that training moves on (the rest of an SB3 model is rebuilt from its settings)
_SB3_COUNTERS = ("num_timesteps", "_n_updates", "_episode_num", "_current_progress_remaining")


def sb3_state(model: Any) -> dict[str, Any]:
    """What SB3's ``save`` keeps of a model that training changes, as tensors, arrays and numbers."""
    _, variables = model._get_torch_save_params()
    noise = getattr(model, "action_noise", None)
    return {"parameters": model.get_parameters(),
            "variables": {name: _attribute(model, name).detach().clone() for name in variables},
            "counters": {name: getattr(model, name) for name in _SB3_COUNTERS},
            "noise": {k: v.copy() for k, v in vars(noise).items() if isinstance(v, np.ndarray)} if noise else None}


def load_sb3_state(model: Any, state: dict[str, Any]) -> None:
    """The counterpart of ``sb3_state`` on a model built with the same settings."""
    import torch

    model.set_parameters(state["parameters"], exact_match=True, device=model.device)
    with torch.no_grad():
        for name, value in state["variables"].items():
            _attribute(model, name).copy_(value)
    for name, value in state["counters"].items():
        if name in _SB3_COUNTERS:
            setattr(model, name, type(getattr(model, name))(value))
    noise = getattr(model, "action_noise", None)
    for name, value in (state["noise"] or {}).items():
        if noise is not None and isinstance(getattr(noise, name, None), np.ndarray):
            getattr(noise, name)[...] = value


def _attribute(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


def vec_normalize_state(norm: Any) -> dict[str, Any]:
    """VecNormalize's running statistics and discounted returns (its settings come from the hyperparameters)."""
    return {"obs_rms": {k: np.array(getattr(norm.obs_rms, k)) for k in ("mean", "var", "count")},
            "ret_rms": {k: np.array(getattr(norm.ret_rms, k)) for k in ("mean", "var", "count")},
            "returns": np.array(norm.returns)}


def load_vec_normalize_state(norm: Any, state: dict[str, Any]) -> None:
    for name in ("obs_rms", "ret_rms"):
        stats = getattr(norm, name)
        stats.mean, stats.var = np.array(state[name]["mean"]), np.array(state[name]["var"])
        stats.count = float(state[name]["count"])
    norm.returns = np.array(state["returns"])
