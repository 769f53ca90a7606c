"""What the rest of a run uses of a model, as a ``Protocol``: the observers, the callbacks, the command line
and ``Trainer.load`` rely on these names only, so that ``Trainer`` and ``PeerTrainer`` both fit and nothing
below the trainer imports it."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np

__all__ = ["Model"]


class Model(Protocol):
    """A trained or training model: ``Trainer`` (DISC, PPO, PPO-AMBER) or ``PeerTrainer`` (an SB3 peer)."""

    settings: Any  # its algorithm's settings dataclass
    env_id: str
    iteration: int
    num_timesteps: int
    target_timesteps: int  # where the current learn() stops
    schedule_timesteps: int  # the learning-rate schedule's length
    run_dir: Path | None

    def learn(self, total_timesteps: int, callback: Any = None, progress_bar: bool = False,
              reset_num_timesteps: bool = True, schedule_timesteps: int | None = None) -> Any: ...

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]: ...

    def evaluate(self, episodes: int | None = None, video_folder: str | Path | None = None,
                 seed: int | None = None) -> tuple[float, list[float], int]: ...

    def run_config(self) -> dict[str, Any]: ...

    def save(self, path: str | Path, include_replay: bool = False, previous: str | Path | None = None,
             packed: bool = False) -> None: ...

    def request_stop(self) -> None: ...

    def close(self) -> None: ...
