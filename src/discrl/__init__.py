"""discrl: DISC, PPO and PPO-AMBER for continuous control (Han & Sung, ICML 2019), and peers of Table 2.

The names below load on first use (PEP 562), so that the command line and ``import discrl.analysis.report``
do not import torch until something trains.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from discrl.version import __version__

if TYPE_CHECKING:
    from discrl.algorithms import DISCSettings, PPOAMBERSettings, PPOSettings
    from discrl.algorithms.acktr import ACKTRSettings
    from discrl.algorithms.sql import SQLSettings
    from discrl.algorithms.trust_pcl import TrustPCLSettings
    from discrl.common.config import Settings, SettingsError
    from discrl.peers.acktr import ACKTR
    from discrl.peers.sql import SQL
    from discrl.peers.trust_pcl import TrustPCL
    from discrl.training.callbacks import Callback
    from discrl.training.checkpoint import CheckpointError
    from discrl.training.envs import EnvFailure
    from discrl.training.trainer import DISC, PPO, PPOAMBER, Trainer, TrainingDiverged

_WHERE = {
    "DISC": "training.trainer", "PPO": "training.trainer", "PPOAMBER": "training.trainer",
    "Trainer": "training.trainer", "TrainingDiverged": "training.trainer", "Callback": "training.callbacks",
    "Settings": "common.config", "SettingsError": "common.config", "DISCSettings": "algorithms",
    "PPOSettings": "algorithms", "PPOAMBERSettings": "algorithms", "EnvFailure": "training.envs",
    "CheckpointError": "training.checkpoint",
    "ACKTR": "peers.acktr", "ACKTRSettings": "algorithms.acktr", "TrustPCL": "peers.trust_pcl",
    "TrustPCLSettings": "algorithms.trust_pcl", "SQL": "peers.sql", "SQLSettings": "algorithms.sql",
}

__all__ = [
    "DISC",
    "PPO",
    "PPOAMBER",
    "ACKTR",
    "TrustPCL",
    "SQL",
    "Trainer",
    "Callback",
    "Settings",
    "DISCSettings",
    "PPOSettings",
    "PPOAMBERSettings",
    "ACKTRSettings",
    "TrustPCLSettings",
    "SQLSettings",
    "SettingsError",
    "TrainingDiverged",
    "EnvFailure",
    "CheckpointError",
    "__version__",
]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f"discrl.{_WHERE[name]}"), name)
        globals()[name] = value  # later lookups do not come here
        return value
    raise AttributeError(f"module 'discrl' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The public names and the module's own dunders, not the helpers this file imports."""
    return sorted(set(__all__) | {name for name in globals() if name.startswith("__")})
