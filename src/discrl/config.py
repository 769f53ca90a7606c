"""Settings: the validated dataclass that every algorithm's settings extend, with SPEC section 2's defaults.

The algorithms (``discrl.algorithms``) differ only in the defaults of these switches (SPEC
section 1): ``replay_batches``, ``objective``, ``clip_eps``, ``estimator``, ``inclusion``,
``batch_eps`` and ``penalty``. Every ablation of the paper is a change of fields.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import numbers
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

__all__ = ["Settings", "SettingsDict", "SettingsError", "parse_overrides", "LEARNING_NEUTRAL", "differing_settings",
           "typed_setting"]

# Settings that do not change what is learned: runs that differ only in these are the same experiment.
# (Not matmul_precision or sampler: bfloat16 products and EnvPool's own MuJoCo change the numbers.)
LEARNING_NEUTRAL = frozenset({"seed", "torch_threads", "device", "eval_async", "eval_yield_threads",
                              "checkpoint_interval"})


def differing_settings(
    values: dict[str, Any], reference: dict[str, Any], ignore: frozenset[str] = frozenset()
) -> list[str]:
    """The settings (sorted) in which ``values`` differ from ``reference``, ``LEARNING_NEUTRAL`` and ``ignore``
    aside; a setting that ``values`` lacks (a run from before it existed) counts as the reference's."""
    skip = LEARNING_NEUTRAL | ignore
    return sorted(k for k, v in reference.items() if k not in skip and values.get(k, v) != v)


class SettingsError(ValueError):
    """A setting is unknown or out of its allowed range; the message names the field."""


_CHOICES: dict[str, tuple[str, ...]] = {
    "estimator": ("gae", "gae_v"),
    "objective": ("joint_clip", "dim_clip"),
    "penalty": ("is", "kl", "none"),
    "inclusion": ("joint", "dim"),
    "minibatch_sampling": ("replacement", "shuffle"),
    "sampler": ("gymnasium", "envpool"),
    "matmul_precision": ("highest", "high", "medium"),
}

# field -> (low, high, low inclusive, high inclusive); None means unbounded
_RANGES: dict[str, tuple[float | None, float | None, bool, bool]] = {
    "n_steps": (1, None, True, True),
    "num_envs": (1, None, True, True),
    "epochs": (1, None, True, True),
    "grad_steps": (1, None, True, True),
    "minibatch_size": (1, None, True, True),
    "replay_batches": (1, None, True, True),
    "clip_eps": (0.0, 1.0, False, False),
    "batch_eps": (0.0, None, True, True),
    "j_targ": (0.0, None, False, True),
    "gamma": (0.0, 1.0, True, True),
    "lam": (0.0, 1.0, True, True),
    "lr": (0.0, None, False, True),
    "lr_min": (0.0, None, True, True),
    "max_grad_norm": (0.0, None, True, True),
    "eval_interval": (0, None, True, True),
    "eval_episodes": (1, None, True, True),
    "eval_max_steps": (1, None, True, True),
    "alpha_is_init": (0.0, None, False, True),
    "alpha_is_min": (0.0, None, False, True),
    "alpha_is_max": (0.0, None, False, True),
    "vf_coef": (0.0, None, True, True),
    "adam_eps": (0.0, None, False, True),
    "hidden_size": (1, None, True, True),
    "hidden_layers": (1, None, True, True),
    "obs_clip": (0.0, None, False, True),
    "reward_clip": (0.0, None, False, True),
    "checkpoint_interval": (0, None, True, True),
    "torch_threads": (0, None, True, True),
    "seed": (0, None, True, True),  # NumPy's generators take no negative seed
}


_TYPES: dict[str, type] = {"int": int, "float": float, "bool": bool, "str": str, "dict[str, Any]": dict}


def typed_setting(name: str, value: Any, expected: type) -> Any:
    """``value`` as a setting of type ``expected``: NumPy's numbers become Python's, an int is taken where
    a float is expected; anything else of another type raises ``SettingsError`` naming the field."""
    is_bool = isinstance(value, bool) or getattr(getattr(value, "dtype", None), "kind", None) == "b"
    if expected is bool and is_bool:
        return bool(value)
    if expected is int and isinstance(value, numbers.Integral) and not is_bool:
        return int(value)
    if expected is float and isinstance(value, numbers.Real) and not is_bool:
        return float(value)
    if expected not in (bool, int, float) and isinstance(value, expected):
        return value
    if expected is dict and value is None:  # env_kwargs=None, as gymnasium.make's callers write it
        return {}
    raise SettingsError(f"{name}: expected {expected.__name__}, got {value!r}")


def _describe_range(name: str) -> str:
    low, high, low_inc, high_inc = _RANGES[name]
    left = "(-inf" if low is None else ("[" if low_inc else "(") + f"{low}"
    right = "inf)" if high is None else f"{high}" + ("]" if high_inc else ")")
    return f"{left}, {right}"


# Stable-Baselines3's names of our settings, for the hint when one is given by its SB3 name.
SB3_NAMES = {"learning_rate": "did you mean lr?", "n_epochs": "did you mean epochs?",
             "batch_size": "did you mean minibatch_size?", "gae_lambda": "did you mean lam?",
             "clip_range": "did you mean clip_eps?", "n_envs": "did you mean num_envs?",
             "policy_kwargs": "the network is hidden_size and hidden_layers",
             "ent_coef": "the paper's algorithms have no entropy bonus"}


class SettingsDict:
    """``to_dict``, ``replace`` and ``from_dict`` of a settings dataclass, refusing unknown names."""

    algo: ClassVar[str] = "base"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    def replace(self, **changes: Any) -> Any:
        type(self).refuse_unknown(changes)
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> Any:
        cls.refuse_unknown(values)
        return cls(**values)

    @classmethod
    def refuse_unknown(cls, names: Any) -> None:
        """``SettingsError`` for the first name that is no setting, with the one meant where that is clear:
        Stable-Baselines3's name of a setting, or a near spelling."""
        known = [f.name for f in fields(cls)]  # type: ignore[arg-type]
        unknown = sorted(set(names) - set(known))
        if not unknown:
            return
        name, near = unknown[0], difflib.get_close_matches(unknown[0], known, n=1)
        if "hyperparams" in known and not near:  # a peer: SB3's own arguments
            hint = f"; an argument of Stable-Baselines3's goes in hyperparams, e.g. hyperparams={{\"{name}\": ...}}"
        else:
            meant = (None if "hyperparams" in known else SB3_NAMES.get(name)) or (
                f"did you mean {near[0]}?" if near else None)
            hint = f" ({meant})" if meant else ""
        raise SettingsError(f"{name}: unknown setting for {cls.algo}{hint}")


@dataclass
class Settings(SettingsDict):
    """Settings shared by all three algorithms (defaults of the paper's reference runs)."""

    # sampling
    n_steps: int = 2048  # steps per environment per iteration (N when num_envs = 1)
    num_envs: int = 1
    sampler: str = "gymnasium"  # "envpool": EnvPool's C++ thread pool steps the num_envs environments
    env_kwargs: dict[str, Any] = field(default_factory=dict)  # gymnasium.make(env_id, **env_kwargs), JSON values
    # update
    epochs: int = 10
    grad_steps: int = 32  # gradient steps per epoch
    minibatch_size: int = 64  # on-policy part of a minibatch; as many more per included old batch
    minibatch_sampling: str = "replacement"  # "shuffle": the usual split (only with one batch)
    replay_batches: int = 1  # L, the current batch included
    clip_eps: float = 0.2
    batch_eps: float = 0.1  # epsilon_b; 0 means only the current batch is used
    inclusion: str = "joint"  # "joint" = eq. (4), "dim" = eq. (5)
    estimator: str = "gae"
    objective: str = "joint_clip"
    penalty: str = "none"
    j_targ: float = 0.001
    alpha_is_init: float = 1.0
    alpha_is_min: float = 2.0**-10
    alpha_is_max: float = 64.0
    self_normalize: bool = True
    vf_coef: float = 0.5
    gamma: float = 0.99
    lam: float = 0.95
    lr: float = 3e-4
    lr_min: float = 1e-4
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.0  # 0 disables gradient-norm clipping (the reference)
    # what the reference did differently (ours by default)
    timeout_as_terminal: bool = False  # True: truncation is termination (the reference)
    clip_actions: bool = True  # False: the environment gets the raw Gaussian sample (the reference)
    always_use_current: bool = True  # False: the current batch also faces the inclusion rule
    # networks
    hidden_size: int = 64
    hidden_layers: int = 2
    # normalisation
    normalize_obs: bool = True
    normalize_reward: bool = True
    obs_clip: float = 10.0
    reward_clip: float = 10.0
    # evaluation and bookkeeping
    eval_interval: int = 1  # iterations between evaluations; 0 turns evaluation off
    eval_episodes: int = 10
    eval_max_steps: int = 20480  # eval_max_steps // eval_episodes steps at most per episode
    eval_async: bool = True  # evaluate in a child process while training goes on (same results)
    # True: while a background evaluation runs, a multi-threaded update drops to one thread so the
    # evaluator keeps its core; faster when evaluations outlast sampling, but the thread count (and
    # so the floating-point trajectory) then depends on timing: runs are not bit-reproducible
    eval_yield_threads: bool = False
    checkpoint_interval: int = 50  # iterations between checkpoints in a run folder; 0: only at the end
    device: str = "cpu"
    torch_threads: int = 0  # 0: automatic, one thread for minibatches under 1,024 samples, all cores above
    # torch.set_float32_matmul_precision during recomputation and update; "medium" lets CPUs with AMX
    # multiply in bfloat16 and "high" recent GPUs in TF32: faster for large minibatches, not bit-faithful
    matmul_precision: str = "highest"
    seed: int = 0

    algo: ClassVar[str] = "base"  # the name in the command line, config.json and checkpoints
    label: ClassVar[str] = "base"  # the name in figures and tables

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check types and ranges; raise ``SettingsError`` naming the field."""
        for f in fields(self):
            expected = f.type if isinstance(f.type, type) else _TYPES[f.type]
            value = typed_setting(f.name, getattr(self, f.name), expected)
            setattr(self, f.name, value)
            if f.name in _CHOICES and value not in _CHOICES[f.name]:
                raise SettingsError(f"{f.name}: must be one of {', '.join(_CHOICES[f.name])}; got {value!r}")
            if f.name in _RANGES:
                low, high, low_inc, high_inc = _RANGES[f.name]
                bad_low = low is not None and (value < low or (value == low and not low_inc))
                bad_high = high is not None and (value > high or (value == high and not high_inc))
                if bad_low or bad_high:
                    raise SettingsError(f"{f.name}: must be in {_describe_range(f.name)}; got {value!r}")
        if self.n_steps * self.num_envs < 2:
            raise SettingsError("n_steps: n_steps * num_envs must be at least 2 (a batch's statistics need two "
                                "samples)")
        if self.eval_max_steps < self.eval_episodes:
            raise SettingsError(f"eval_max_steps: must be at least eval_episodes ({self.eval_episodes}): it is "
                                f"shared among the episodes; got {self.eval_max_steps}")
        if self.lr_min > self.lr:
            raise SettingsError(f"lr_min: must not exceed lr ({self.lr}); got {self.lr_min!r}")
        if not self.alpha_is_min <= self.alpha_is_init <= self.alpha_is_max:
            raise SettingsError("alpha_is_init: must lie in [alpha_is_min, alpha_is_max]")
        if self.device != "cpu" and not self.device.startswith("cuda"):
            raise SettingsError(f"device: must be 'cpu' or 'cuda[:N]'; got {self.device!r}")
        if self.minibatch_sampling == "shuffle" and self.replay_batches != 1:
            raise SettingsError("minibatch_sampling: 'shuffle' needs replay_batches = 1")
        try:  # written to config.json and the checkpoint: both must give back the same keyword arguments
            as_json = json.loads(json.dumps(self.env_kwargs, allow_nan=False))
        except (TypeError, ValueError):
            as_json = None
        if as_json != self.env_kwargs:
            message = (f"env_kwargs: must read back from JSON unchanged (string keys; numbers, strings, lists, "
                       f"objects; no tuples or NaN); got {self.env_kwargs!r}")
            raise SettingsError(message)
        self.env_kwargs = as_json  # a copy: changing the caller's dict later does not change the run
        if self.env_kwargs and self.sampler == "envpool":
            raise SettingsError("env_kwargs: sampler 'envpool' takes none (EnvPool's options differ from Gymnasium's)")



def _parse_value(raw: str) -> Any:
    lowered = raw.strip().lower()
    if lowered in ("true", "yes", "on"):
        return True
    if lowered in ("false", "no", "off"):
        return False
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def parse_overrides(items: list[str], settings_cls: type[Settings]) -> dict[str, Any]:
    """Turn ``["key=value", ...]`` into typed keyword arguments for ``settings_cls``; a key given again
    overrides the earlier value, so a script can add to a base list."""
    types = {f.name: f.type for f in fields(settings_cls)}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SettingsError(f"--set {item!r}: expected key=value")
        settings_cls.refuse_unknown([key])
        value = _parse_value(raw)
        if types[key] in ("str", str):
            value = raw.strip()
        if types[key] in ("bool", bool) and raw.strip() in ("0", "1"):  # a switch written as a number
            value = raw.strip() == "1"
        if types[key] in ("dict[str, Any]", dict) and not isinstance(value, dict):
            raise SettingsError(f"{key}: expected a JSON object such as '{{\"max_episode_steps\": 500}}'; got {raw!r}")
        out[key] = value
    return out
