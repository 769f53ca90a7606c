"""Saving and loading a trainer: weights, optimiser, normalisation, alpha_IS, counters, RNG states."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from discrl.config import SETTINGS_BY_ALGO

if TYPE_CHECKING:
    from discrl.trainer import Trainer

__all__ = ["save_trainer", "load_trainer", "read_checkpoint", "FORMAT_VERSION"]

FORMAT_VERSION = 1


def save_trainer(model: Trainer, path: Path, include_replay: bool) -> None:
    """Write atomically (temporary file, then rename), so a crash never leaves half a checkpoint."""
    state: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "algo": model.settings.algo,
        "env_id": model.env_id,
        "settings": model.settings.to_dict(),
        "policy": model.policy.state_dict(),
        "optimizer": model.optimizer.state_dict(),
        "obs_norm": model.obs_norm.state_dict(),
        "reward_scaler": model.reward_scaler.state_dict(),
        "alpha_is": model.alpha_is,
        "iteration": model.iteration,
        "num_timesteps": model.num_timesteps,
        "target_timesteps": model.target_timesteps,
        "schedule_timesteps": model.schedule_timesteps,
        "eval_count": model._eval_count,
        "wall_time": model._wall_offset,
        "torch_rng": torch.get_rng_state(),
        "cuda_rng": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None,
        "numpy_rng": model.np_rng.bit_generator.state,
        "replay": model.store.state_dict() if include_replay else None,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException:  # a full disk, an interrupt: the old checkpoint stays, no half-written file beside it
        tmp.unlink(missing_ok=True)
        raise


def read_checkpoint(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return torch.load(path, map_location="cpu", weights_only=False)


def load_trainer(cls: type[Trainer], path: Path, device: str | None, run_dir: str | Path | None) -> Trainer:
    state = read_checkpoint(path)
    algo = state["algo"]
    from discrl.trainer import ALGORITHMS, Trainer

    if cls is Trainer:
        cls = ALGORITHMS[algo]
    elif cls.settings_cls.algo != algo:
        raise ValueError(f"{path} holds a {algo} model, not {cls.settings_cls.algo}")
    values = dict(state["settings"])
    if device is not None:
        values["device"] = device
    settings = SETTINGS_BY_ALGO[algo].from_dict(values)
    model = cls(state["env_id"], settings=settings, run_dir=run_dir)
    model.policy.load_state_dict(state["policy"])
    model.optimizer.load_state_dict(state["optimizer"])
    model.obs_norm.load_state_dict(state["obs_norm"])
    model.reward_scaler.load_state_dict(state["reward_scaler"])
    model.alpha_is = float(state["alpha_is"])
    model.iteration = int(state["iteration"])
    model.num_timesteps = int(state["num_timesteps"])
    model.target_timesteps = int(state["target_timesteps"])
    model.schedule_timesteps = int(state.get("schedule_timesteps", model.target_timesteps))
    model._eval_count = int(state["eval_count"])
    model._wall_offset = float(state.get("wall_time", 0.0))
    torch.set_rng_state(state["torch_rng"])
    if state["cuda_rng"] is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda_rng"])
    model.np_rng = np.random.default_rng()
    model.np_rng.bit_generator.state = state["numpy_rng"]
    if state["replay"] is not None:
        model.store.load_state_dict(state["replay"], model.device)
        model.store.cut_after_current()
    if run_dir is not None:
        model._resumed_at = (model.iteration, model.num_timesteps)
    return model
