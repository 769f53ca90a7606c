"""The one registry of algorithm names: each name's settings class, and the class that trains it.

A settings class names its trainer as an entry point, ``"module:Class"`` (its ``trainer``), loaded on
first use, as Gymnasium's registry names an environment's class: so the definitions never import the
trainers (which import them), and the peers' trainer, with Stable-Baselines3 behind it, loads only for
a peer.
"""

from __future__ import annotations

import importlib
from typing import Any

from discrl.algorithms.acktr import ACKTRSettings
from discrl.algorithms.onpolicy import DISCSettings, PPOAMBERSettings, PPOSettings
from discrl.algorithms.sb3 import PEERS
from discrl.algorithms.sql import SQLSettings
from discrl.algorithms.trust_pcl import TrustPCLSettings
from discrl.common.config import SettingsDict

__all__ = ["ALGORITHMS", "settings_class", "trainer_class", "DEFAULT_TRAINER"]

DEFAULT_TRAINER = "discrl.training.trainer:Trainer"  # a variant's: the shared trainer with its settings

ALGORITHMS: dict[str, type[SettingsDict]] = {cls.algo: cls for cls in (DISCSettings, PPOSettings, PPOAMBERSettings)}
ALGORITHMS.update(PEERS)  # Stable-Baselines3's, run under the same protocol (discrl.peers)
# written in discrl's PyTorch, under the same protocol (discrl.peers)
ALGORITHMS.update({cls.algo: cls for cls in (ACKTRSettings, TrustPCLSettings, SQLSettings)})


def settings_class(algo: str) -> type[Any]:
    """The settings class of an algorithm name (``KeyError`` names the known ones)."""
    try:
        return ALGORITHMS[algo]
    except KeyError:
        raise KeyError(f"unknown algorithm {algo!r}; known: {', '.join(ALGORITHMS)}") from None


def trainer_class(algo: str) -> type[Any]:
    """The class that trains ``algo``: the entry point its settings class names itself (``DISC``, ``PPO``,
    ``PPOAMBER``, ``PeerTrainer``), or ``Trainer`` for a variant that names none of its own (a subclass of
    ``DISCSettings`` is not DISC's to train: ``DISC`` takes DISC's settings only)."""
    cls = settings_class(algo)
    module, _, name = vars(cls).get("trainer", DEFAULT_TRAINER).partition(":")
    return getattr(importlib.import_module(module), name)
