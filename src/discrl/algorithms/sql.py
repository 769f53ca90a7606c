"""Soft Q-learning's settings (Haarnoja et al., 2017): the authors' MuJoCo values as defaults.

From ``haarnoja/softqlearning`` ``examples/mujoco_all_sql.py`` (its ``SHARED_PARAMS`` and
``ENV_PARAMS``): Adam at 3e-4 for the soft Q-function and the sampling network, gamma 0.99, 128-unit
networks with 2 hidden layers, minibatches of 128 from a replay of 1M transitions, one update per
environment step once 1,000 are stored, 16 particles for SVGD (half fixed, half updated), 16
uniform actions for the soft value, the target Q-function copied every 1,000 updates, and a reward
scale per task (Hopper 30, HalfCheetah 30, Walker2d 10, Ant 300, Humanoid 100).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from discrl.algorithms.native import NativeSettings
from discrl.common.config import AT_LEAST_0, AT_LEAST_1, POSITIVE, UNIT, SettingsError, setting

__all__ = ["SQLSettings", "REWARD_SCALES", "reward_scale"]

# examples/mujoco_all_sql.py's reward_scale by task (its -v2 and rllab tasks; ours are the -v5 ones)
REWARD_SCALES = {"Hopper": 30.0, "HalfCheetah": 30.0, "Walker2d": 10.0, "Ant": 300.0, "Humanoid": 100.0,
                 "Swimmer": 30.0}


def reward_scale(scale: float, env_id: str) -> float:
    """``scale``, or for 0 the authors' scale of the task (1 for a task they did not run)."""
    return scale or REWARD_SCALES.get(env_id.split(":")[-1].split("-")[0], 1.0)


@dataclass
class SQLSettings(NativeSettings):
    """Soft Q-learning: a soft Q-function and an amortised SVGD sampling network, from a replay."""

    gamma: float = setting(0.99, "the discount", "gamma", UNIT)
    reward_scale: float = setting(0.0, "rewards are multiplied by this (the inverse temperature); 0: the "
                                       "authors' value for the task (Hopper 30, Walker2d 10, ...), 1 elsewhere",
                                  range=AT_LEAST_0)
    qf_lr: float = setting(3e-4, "Adam's learning rate for the soft Q-function", range=POSITIVE)
    policy_lr: float = setting(3e-4, "Adam's learning rate for the sampling network", range=POSITIVE)
    hidden_size: int = setting(128, "units per hidden layer of both networks", range=AT_LEAST_1)
    batch_size: int = setting(128, "transitions per update", range=AT_LEAST_1)
    buffer_size: int = setting(1_000_000, "transitions the replay holds", range=AT_LEAST_1)
    learning_starts: int = setting(1000, "transitions stored before the first update", range=AT_LEAST_1)
    train_repeat: int = setting(1, "updates per environment step", range=AT_LEAST_1)
    kernel_particles: int = setting(16, "actions sampled per state for SVGD", range=(2, None, True, True))
    kernel_update_ratio: float = setting(0.5, "the share of the SVGD particles that are updated; the rest are "
                                              "fixed", range=(0.0, 1.0, False, False))
    value_particles: int = setting(16, "uniform actions per state for the soft value", range=AT_LEAST_1)
    target_update_interval: int = setting(1000, "updates between copies of the Q-function into its target",
                                          range=AT_LEAST_1)
    normalize_obs: bool = setting(False, "standardise observations by running statistics (the authors' code "
                                         "does not)")
    obs_clip: float = setting(10.0, "standardised observations clipped to +-obs_clip", range=POSITIVE)

    algo: ClassVar[str] = "sql"
    label: ClassVar[str] = "SQL (discrl)"
    paper_column: ClassVar[str] = "SQL"
    off_policy: ClassVar[bool] = True
    trainer: ClassVar[str] = "discrl.peers.sql:SQL"

    def check(self) -> None:
        updated = int(self.kernel_particles * self.kernel_update_ratio)
        if not 0 < updated < self.kernel_particles:
            raise SettingsError(f"kernel_update_ratio: must leave both fixed and updated particles of the "
                                f"{self.kernel_particles}; got {self.kernel_update_ratio}")
        if self.learning_starts < self.batch_size:
            raise SettingsError(f"learning_starts: must be at least batch_size ({self.batch_size}); got "
                                f"{self.learning_starts}")
