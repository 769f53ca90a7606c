"""discrl: DISC, PPO and PPO-AMBER for continuous control (Han & Sung, ICML 2019)."""

from discrl.algorithms import DISCSettings, PPOAMBERSettings, PPOSettings  # noqa: E402
from discrl.callbacks import Callback  # noqa: E402
from discrl.checkpoint import CheckpointError  # noqa: E402
from discrl.config import Settings, SettingsError  # noqa: E402
from discrl.envs import EnvFailure  # noqa: E402
from discrl.trainer import DISC, PPO, PPOAMBER, Trainer, TrainingDiverged  # noqa: E402
from discrl.version import __version__

__all__ = [
    "DISC",
    "PPO",
    "PPOAMBER",
    "Trainer",
    "Callback",
    "Settings",
    "DISCSettings",
    "PPOSettings",
    "PPOAMBERSettings",
    "SettingsError",
    "TrainingDiverged",
    "EnvFailure",
    "CheckpointError",
    "__version__",
]
