"""The algorithm definitions: what makes PPO, PPO-AMBER and DISC (``onpolicy``: their settings and the four
switches that pick their math), the Stable-Baselines3 peers' settings (``sb3``), and the one registry of
names (``registry``). Below the trainer: nothing here imports a phase or a trainer."""

from discrl.algorithms.onpolicy import (
    DISCSettings,
    PPOAMBERSettings,
    PPOSettings,
    adapt_alpha,
    advantages,
    clips_per_dimension,
    includes_batch,
    inclusion_stat,
    next_alpha,
    penalties,
    penalty_name,
    policy_loss,
    trains_on_current,
)
from discrl.algorithms.registry import ALGORITHMS, settings_class, trainer_class

__all__ = [
    "PPOSettings", "PPOAMBERSettings", "DISCSettings", "ALGORITHMS", "settings_class", "trainer_class",
    "advantages", "inclusion_stat", "includes_batch", "trains_on_current", "policy_loss", "clips_per_dimension",
    "penalties", "penalty_name", "next_alpha", "adapt_alpha",
]
