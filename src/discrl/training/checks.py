"""What a trainer refuses or warns of in what it is given: Stable-Baselines3's policy name or an environment
object where a task id belongs, an evaluation cap that cuts episodes, an action space without 0 inside it,
bfloat16 networks on a device that emulates bfloat16."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

from discrl.common.config import Settings, SettingsError
from discrl.common.precision import bf16_warning
from discrl.training.env_objects import as_env_id
from discrl.training.envs import episode_limit

__all__ = ["SB3_POLICY_NAMES", "warn_of_the_evaluation_cap", "warn_of_a_one_sided_action_space",
           "refuse_a_policy_name", "check_env_argument", "warn_of_emulated_bf16"]


def warn_of_the_evaluation_cap(env: str, s: Settings) -> None:
    """A warning where the protocol's cap on an evaluation episode (``eval_max_steps // eval_episodes``) cuts
    episodes that the task would let go on: below its time limit, or where it has none."""
    cap, limit = s.eval_max_steps // s.eval_episodes, episode_limit(env, s.env_kwargs)
    if not s.eval_interval or (limit is not None and cap >= limit):
        return
    below = f"below {env}'s time limit of {limit}" if limit is not None else f"and {env} has no time limit"
    warnings.warn(f"evaluation: eval_max_steps // eval_episodes = {cap} steps per episode, {below}; longer episodes "
                  f"are cut there and left out of the mean whenever an episode ends", stacklevel=3)


SB3_POLICY_NAMES = ("MlpPolicy", "CnnPolicy", "MultiInputPolicy")


def warn_of_a_one_sided_action_space(env: str, low: np.ndarray, high: np.ndarray) -> None:
    """A warning where an action dimension's bounds do not hold 0 inside them (e.g. [0, 1] or [-1, 0]): the Gaussian
    policy starts at mean 0, so at first half of that dimension's actions sit clipped on a bound."""
    sided = np.flatnonzero((low >= 0) | (high <= 0))
    if sided.size:
        d = int(sided[0])
        which = f"dimension {d}" if sided.size == 1 else f"{sided.size} dimensions, e.g. {d}"
        warnings.warn(f"{env}: action {which} bounded [{low[d]:g}, {high[d]:g}], without 0 inside it: the policy "
                      f"starts at mean 0, so half its first actions are clipped to a bound; rescale the actions "
                      f"to [-1, 1] (gymnasium.wrappers.RescaleAction where you register the task)", stacklevel=3)


def refuse_a_policy_name(model: str, env: Any, seed: Any) -> None:
    """Stable-Baselines3's policy name before the task is refused with what to give instead."""
    if isinstance(env, str) and env in SB3_POLICY_NAMES:
        raise SettingsError(f"the task comes first: {env!r} is Stable-Baselines3's policy argument, which discrl has "
                            f"not (the network is hidden_size and hidden_layers); e.g. "
                            f"{model}({seed if isinstance(seed, str) else 'Hopper-v5'!r}, seed=0)")


def check_env_argument(model: str, env: Any, seed: Any) -> str:
    """The id of the task ``env`` names: a Gymnasium id, or an environment object or a factory of one
    (registered under an id of its own, ``env_objects.as_env_id``); Stable-Baselines3's policy name before the
    task is refused with what to give instead, anything else with a ``TypeError``."""
    refuse_a_policy_name(model, env, seed)
    return as_env_id(env)


def warn_of_emulated_bf16(s: Settings, device: torch.device) -> None:
    """A warning where ``precision="bf16"`` runs on a device without native bfloat16 (emulated: slower than fp32)."""
    message = bf16_warning(s.precision, device)
    if message is not None:
        warnings.warn(message, stacklevel=3)
