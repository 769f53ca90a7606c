"""A model from its checkpoint: ``load`` and ``from_state_dict``, one way for every trainer.

``Trainer``, ``PeerTrainer`` and the native peers (``NativeTrainer``) take it as a base class. The checkpoint
names its algorithm; the registry (``discrl.algorithms.trainer_class``) names the class that trains it. A class
loads the checkpoints of its own algorithm and of its subclasses'; ``Trainer`` (``loads_any_algorithm``) loads
every algorithm's, building the class the registry names (its subclasses, ``DISC`` and friends, do not).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar, TypeVar

import gymnasium as gym

from discrl.algorithms import settings_class, trainer_class
from discrl.training.env_objects import is_env_object_id
from discrl.training.envs import EnvError
from discrl.training.folder_checks import checkpoint_at

__all__ = ["Loadable"]

M = TypeVar("M", bound="Loadable")

# what every model's checkpoint holds (its weights and state are the algorithm's own ``load_state_dict``'s)
MODEL_KEYS = ("algo", "env_id", "settings", "num_timesteps")


class Loadable:
    """``load`` a file or a run folder's newest checkpoint; ``from_state_dict`` a checkpoint read already."""

    # set by a class itself, not inherited: Trainer loads whatever the registry names, DISC only DISC's
    loads_any_algorithm: ClassVar[bool] = False
    iteration: int
    num_timesteps: int
    _resume_at: tuple[int, int] | None

    def load_state_dict(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    @classmethod
    def load(cls: type[M], path: str | Path, device: str | None = None, run_dir: str | Path | None = None,
             trusted: bool = False, env: Any = None) -> M:
        """Rebuild a model from ``save``, or from a run folder's newest checkpoint; ``DISC.load`` and friends
        check the algorithm. It builds the task it was trained on: a task of the user's must be registered, and
        one trained from an environment object or factory needs it again, ``env=``.
        ``trusted``: the file may hold pickles (a checkpoint of a discrl before format 4), which can run code."""
        source, state = checkpoint_at(Path(path), trusted)
        return cls.from_state_dict(state, device, run_dir, source=source, env=env)

    @classmethod
    def from_state_dict(cls: type[M], state: dict[str, Any], device: str | None = None,
                        run_dir: str | Path | None = None, source: str | Path = "the checkpoint",
                        env: Any = None) -> M:
        """``load`` from a checkpoint's dictionary (``discrl.training.checkpoint.read_checkpoint``).

        ``ValueError`` for a dictionary that is no model's, or another algorithm's than this class trains;
        ``EnvError`` where the task cannot be built again. With ``run_dir``, the folder's rows past the
        checkpoint are cut when it opens."""
        missing = [key for key in MODEL_KEYS if key not in state]
        if missing:
            raise ValueError(f"{source} holds no discrl model (no {', '.join(map(repr, missing))})")
        algo = state["algo"]
        built = trainer_class(algo)
        if not (vars(cls).get("loads_any_algorithm", False) or issubclass(built, cls)):
            raise ValueError(f"{source} holds a {algo} model, which {built.__name__} trains, not {cls.__name__}")
        values = dict(state["settings"], **({"device": device} if device is not None else {}))
        if env is None and is_env_object_id(state["env_id"]) and state["env_id"] not in gym.registry:
            raise EnvError(f"{source} was trained on an environment object or factory ({state['env_id']}), which "
                           f"this process has not: give it again, load(..., env=...)")
        try:
            model = built(state["env_id"] if env is None else env, settings=settings_class(algo).from_dict(values),
                          run_dir=run_dir)
        except EnvError as exc:  # the model's shapes and evaluations come from the task: it is built here too
            raise EnvError(f"the model was trained on {state['env_id']!r}, which loading builds (register a task of "
                           f"your own first, e.g. by importing the module that registers it): {exc}") from None
        model.load_state_dict(state)
        if run_dir is not None:
            model._resume_at = (model.iteration, model.num_timesteps)
        return model
