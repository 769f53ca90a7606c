"""The settings every peer written in discrl's own PyTorch shares (ACKTR, Trust-PCL, SQL): the protocol.

A row of metrics.csv and an evaluation of 10 deterministic episodes every ``n_steps`` environment
steps, checkpoints every 50 rows, as for DISC; each algorithm's own hyperparameters are its
subclass's fields, with the authors' MuJoCo values as defaults. Validation reads each field's type
and ``range``, so a bad value is refused in one line naming the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from typing import Any, ClassVar, get_type_hints

from discrl.common.config import (
    AT_LEAST_0,
    AT_LEAST_1,
    SettingsDict,
    SettingsError,
    describe_range,
    setting,
    typed_setting,
)

__all__ = ["NativeSettings"]

_TYPES = {"int": int, "float": float, "bool": bool, "str": str, "dict[str, Any]": dict}


@dataclass
class NativeSettings(SettingsDict):
    """The protocol's settings of a native peer; a subclass adds its algorithm's."""

    env_kwargs: dict[str, Any] = setting(doc="gymnasium.make(env_id, **env_kwargs), JSON values", factory=dict)
    n_steps: int = setting(2048, "environment steps per metrics row (and per evaluation, with eval_interval 1)",
                           range=(2, None, True, True))
    eval_interval: int = setting(1, "rows between evaluations; 0 turns evaluation off", range=AT_LEAST_0)
    eval_episodes: int = setting(10, "deterministic episodes per evaluation (the paper's 10)", range=AT_LEAST_1)
    eval_max_steps: int = setting(20480, "environment steps per evaluation, shared among its episodes",
                                  range=AT_LEAST_1)
    eval_async: bool = setting(True, "evaluate in a child process while training goes on (the same results)")
    checkpoint_interval: int = setting(50, "rows between checkpoints in a run folder; 0: only at the end",
                                       range=AT_LEAST_0)
    device: str = setting("cpu", "torch device of the networks")
    torch_threads: int = setting(1, "torch threads", range=AT_LEAST_0)
    seed: int = setting(0, "seeds torch, NumPy, the environments and the evaluation starts", range=AT_LEAST_0)

    algo: ClassVar[str] = "native"
    label: ClassVar[str] = "native"
    paper_column: ClassVar[str] = ""  # its column in the paper's Table 2
    off_policy: ClassVar[bool] = False
    num_envs: ClassVar[int] = 1  # one training environment; rows count its steps
    sampler: ClassVar[str] = "gymnasium"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Types and ranges of every field, then ``check`` (a subclass's relations between fields)."""
        hints = get_type_hints(type(self))
        for f in fields(self):
            expected = _TYPES.get(str(f.type), hints[f.name])
            value = typed_setting(f.name, getattr(self, f.name), expected)
            setattr(self, f.name, value)
            limits = f.metadata.get("range")
            if limits is not None:
                low, high, low_inc, high_inc = limits
                if (low is not None and (value < low or (value == low and not low_inc))) or (
                        high is not None and (value > high or (value == high and not high_inc))):
                    raise SettingsError(f"{f.name}: must be in {describe_range(limits)}; got {value!r}")
        if self.eval_max_steps < self.eval_episodes:
            raise SettingsError(f"eval_max_steps: must be at least eval_episodes ({self.eval_episodes}): it is "
                                f"shared among the episodes; got {self.eval_max_steps}")
        if self.device != "cpu" and not self.device.startswith("cuda"):
            raise SettingsError(f"device: must be 'cpu' or 'cuda[:N]'; got {self.device!r}")
        try:
            as_json = json.loads(json.dumps(self.env_kwargs, allow_nan=False))
        except (TypeError, ValueError):
            as_json = None
        if as_json != self.env_kwargs:
            raise SettingsError(f"env_kwargs: must read back from JSON unchanged; got {self.env_kwargs!r}")
        self.env_kwargs = as_json
        self.check()

    def check(self) -> None:
        """A subclass's checks between fields; ``SettingsError`` naming the field."""
