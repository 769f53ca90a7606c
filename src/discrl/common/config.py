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
from typing import Any, ClassVar, Literal, get_args, get_origin, get_type_hints

__all__ = ["Settings", "SettingsDict", "SettingsError", "parse_overrides", "LEARNING_NEUTRAL", "differing_settings",
           "typed_setting", "setting", "field_kind", "describe_settings", "describe_range", "SETTING_FIELDS",
           "Estimator", "Objective",
           "Penalty", "Inclusion", "MinibatchSampling", "Sampler", "MatmulPrecision", "Precision"]

# Settings that do not change what is learned: runs that differ only in these are the same experiment.
# (Not matmul_precision, precision or sampler: bfloat16 products and EnvPool's own MuJoCo change the numbers.)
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


# The choices of the switches and options: a new choice is a new member here and a branch where it is read.
Estimator = Literal["gae", "gae_v"]
Objective = Literal["joint_clip", "dim_clip"]
Penalty = Literal["is", "kl", "none"]
Inclusion = Literal["joint", "dim"]
MinibatchSampling = Literal["replacement", "shuffle"]
Sampler = Literal["gymnasium", "envpool"]
MatmulPrecision = Literal["highest", "high", "medium"]
Precision = Literal["fp32", "bf16"]

# A range: (low, high, low inclusive, high inclusive); None means unbounded.
Range = tuple[float | None, float | None, bool, bool]
AT_LEAST_1: Range = (1, None, True, True)
AT_LEAST_0: Range = (0, None, True, True)
POSITIVE: Range = (0.0, None, False, True)
UNIT: Range = (0.0, 1.0, True, True)


def setting(default: Any = dataclasses.MISSING, doc: str = "", symbol: str = "", range: Range | None = None,
            factory: Any = dataclasses.MISSING) -> Any:
    """A settings field with what it means (``doc``), the paper's symbol and equation (``symbol``) and the values it
    takes (``range``; a ``Literal`` type says the choices): read by ``validate``, ``discrl settings`` and the docs."""
    metadata = {"doc": doc, "symbol": symbol, "range": range}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=metadata)
    return field(default=default, metadata=metadata)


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


def describe_range(limits: Range) -> str:
    """``[1, inf)``, ``(0.0, 1.0)``: a range as mathematics writes it."""
    low, high, low_inc, high_inc = limits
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
    n_steps: int = setting(2048, "environment steps per environment per iteration", "N (with num_envs = 1)",
                           AT_LEAST_1)
    num_envs: int = setting(1, "training environments, stepped in turn; a batch is n_steps x num_envs steps",
                            range=AT_LEAST_1)
    sampler: Sampler = setting("gymnasium", "who steps the training environments: Gymnasium, or EnvPool's C++ "
                                            "thread pool (its own MuJoCo build: other numbers)")
    env_kwargs: dict[str, Any] = setting(doc="gymnasium.make(env_id, **env_kwargs), JSON values", factory=dict)
    # update
    epochs: int = setting(10, "passes over the prepared store per iteration", range=AT_LEAST_1)
    grad_steps: int = setting(32, "gradient steps per epoch (SPEC step 4)", range=AT_LEAST_1)
    minibatch_size: int = setting(64, "on-policy samples per minibatch; as many more per included old batch",
                                  "M / n_incl", AT_LEAST_1)
    minibatch_sampling: MinibatchSampling = setting(
        "replacement", "minibatch rows drawn with replacement (the reference), or the usual shuffled split of "
                       "the batch (one batch only)")
    replay_batches: int = setting(1, "the newest batches kept for reuse, the current one included", "L",
                                  AT_LEAST_1)
    clip_eps: float = setting(0.2, "the policy clip, jointly or per dimension; the value loss's clip too",
                              "epsilon, eq. (1) and (2)", (0.0, 1.0, False, False))
    batch_eps: float = setting(0.1, "how far an old batch's IS weights may stray from 1 and still be reused; 0: "
                                    "the current batch only", "epsilon_b, eq. (4) and (5)", AT_LEAST_0)
    inclusion: Inclusion = setting("joint", "the statistic an old batch must keep within batch_eps: the joint "
                                            "ratio's (PPO-AMBER) or each dimension's (DISC)", "eq. (4) / eq. (5)")
    estimator: Estimator = setting("gae", "the advantage estimator: GAE, or GAE-V (V-trace's truncated IS "
                                          "weights, for reused batches)", "eq. (7) for gae_v")
    objective: Objective = setting("joint_clip", "the policy loss: the joint ratio clipped (PPO), or each "
                                                 "dimension's (DISC)", "eq. (1) / eq. (2)")
    penalty: Penalty = setting("none", "the loss added with weight alpha_IS: J_IS (DISC), J_KL (Fig. 6c's "
                                       "ablation) or none", "alpha_IS J_IS, eq. (2)")
    j_targ: float = setting(0.001, "the target of the penalty's mean over an iteration's steps", "J_target, eq. (3)",
                            POSITIVE)
    alpha_is_init: float = setting(1.0, "the penalty's weight at the start", "alpha_IS", POSITIVE)
    alpha_is_min: float = setting(2.0**-10, "the least weight eq. (3) may give it", "alpha_IS", POSITIVE)
    alpha_is_max: float = setting(64.0, "the greatest weight eq. (3) may give it", "alpha_IS", POSITIVE)
    self_normalize: bool = setting(True, "DISC's loss divides by the sum of its clipped ratios' weights rather "
                                         "than by the sample count", "eq. (2)")
    vf_coef: float = setting(0.5, "the value loss's weight in the total loss", range=AT_LEAST_0)
    gamma: float = setting(0.99, "the discount", "gamma, eq. (6)-(7)", UNIT)
    lam: float = setting(0.95, "the advantage estimator's trace decay", "lambda, eq. (6)-(7)", UNIT)
    lr: float = setting(3e-4, "Adam's learning rate at the start, annealed linearly over the schedule", "",
                        POSITIVE)
    lr_min: float = setting(1e-4, "the learning rate's floor: lr_k = max(lr_min, lr (1 - k / K))", "",
                            AT_LEAST_0)
    adam_eps: float = setting(1e-5, "Adam's epsilon", range=POSITIVE)
    max_grad_norm: float = setting(0.0, "clip the gradient's norm to this; 0 disables it (the reference)",
                                   range=AT_LEAST_0)
    # what the reference did differently (ours by default)
    timeout_as_terminal: bool = setting(False, "a time limit's truncation counts as termination (the reference); "
                                               "else V bootstraps the truncated step")
    clip_actions: bool = setting(True, "the environment gets the sample clipped to the action bounds; false: the "
                                       "raw Gaussian sample (the reference); the raw one is stored either way")
    always_use_current: bool = setting(True, "the current batch always trains; false: it faces the inclusion "
                                             "rule too (the reference)")
    # networks
    hidden_size: int = setting(64, "units per hidden layer of the policy and of the value network",
                               range=AT_LEAST_1)
    hidden_layers: int = setting(2, "hidden tanh layers of each network", range=AT_LEAST_1)
    # normalisation
    normalize_obs: bool = setting(True, "observations standardised by running statistics, updated every step")
    normalize_reward: bool = setting(True, "rewards divided by the running std of the discounted return")
    obs_clip: float = setting(10.0, "normalised observations clipped to +-obs_clip", range=POSITIVE)
    reward_clip: float = setting(10.0, "scaled rewards clipped to +-reward_clip", range=POSITIVE)
    # evaluation and bookkeeping
    eval_interval: int = setting(1, "iterations between evaluations; 0 turns evaluation off", range=AT_LEAST_0)
    eval_episodes: int = setting(10, "deterministic episodes per evaluation (the paper's 10)", range=AT_LEAST_1)
    eval_max_steps: int = setting(20480, "environment steps per evaluation, shared: eval_max_steps // "
                                         "eval_episodes at most per episode", range=AT_LEAST_1)
    eval_async: bool = setting(True, "evaluate in a child process while training goes on (the same results)")
    eval_yield_threads: bool = setting(
        False, "while a background evaluation runs, a multi-threaded update drops to one thread so the evaluator "
               "keeps its core: faster when evaluations outlast sampling, but the thread count (so the "
               "floating-point trajectory) then depends on timing: not bit-reproducible")
    checkpoint_interval: int = setting(50, "iterations between checkpoints in a run folder; 0: only at the end",
                                       range=AT_LEAST_0)
    device: str = setting("cpu", "torch device of the update: cpu, cuda or cuda:N (sampling stays on the CPU)")
    torch_threads: int = setting(0, "torch threads; 0: automatic, one for minibatches under 1,024 samples, all "
                                    "cores above", range=AT_LEAST_0)
    matmul_precision: MatmulPrecision = setting(
        "highest", "torch.set_float32_matmul_precision during recomputation and update: medium lets CPUs with "
                   "AMX multiply in bfloat16 and high recent GPUs in TF32: faster for large minibatches, not "
                   "bit-faithful")
    precision: Precision = setting(
        "fp32", "the policy and value networks' compute during recomputation and update: bf16 autocasts their "
                "forward and backward to bfloat16 (log-probabilities, ratios, losses and Adam stay float32); "
                "faster on CPUs with avx512_bf16 or amx_bf16 and on GPUs, not bit-faithful")
    seed: int = setting(0, "seeds torch, NumPy, the environments and the evaluation starts", range=AT_LEAST_0)

    algo: ClassVar[str] = "base"  # the name in the command line, config.json and checkpoints
    label: ClassVar[str] = "base"  # the name in figures and tables

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Check types, choices and ranges; raise ``SettingsError`` naming the field."""
        for f in fields(self):
            expected, choices = field_kind(type(self), f.name)
            value = typed_setting(f.name, getattr(self, f.name), expected)
            setattr(self, f.name, value)
            if choices and value not in choices:
                raise SettingsError(f"{f.name}: must be one of {', '.join(choices)}; got {value!r}")
            limits = SETTING_FIELDS[f.name].metadata.get("range") if f.name in SETTING_FIELDS else None
            if limits is not None:
                low, high, low_inc, high_inc = limits
                bad_low = low is not None and (value < low or (value == low and not low_inc))
                bad_high = high is not None and (value > high or (value == high and not high_inc))
                if bad_low or bad_high:
                    raise SettingsError(f"{f.name}: must be in {describe_range(limits)}; got {value!r}")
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



SETTING_FIELDS = {f.name: f for f in fields(Settings)}  # the documented declarations (a subclass's defaults aside)
_HINTS: dict[type, dict[str, Any]] = {}


def field_kind(cls: type, name: str) -> tuple[type, tuple[str, ...]]:
    """A setting's Python type and, for a choice, its allowed values (from its ``Literal``): as ``Settings``
    declares it, whatever type a subclass's default repeats."""
    owner = Settings if name in SETTING_FIELDS and issubclass(cls, Settings) else cls
    if owner not in _HINTS:
        _HINTS[owner] = get_type_hints(owner)
    hint = _HINTS[owner][name]
    if get_origin(hint) is Literal:
        return str, tuple(get_args(hint))
    return (get_origin(hint) or hint), ()


def describe_settings(cls: type) -> list[dict[str, str]]:
    """Each setting of a settings class, as ``discrl settings`` and the docs show it: its name, default, the
    values it takes, the paper's symbol and what it means (read from the declarations)."""
    defaults = cls().to_dict()
    rows = []
    for f in fields(cls):
        declared = SETTING_FIELDS.get(f.name) if issubclass(cls, Settings) else None
        meta = (declared or f).metadata
        kind, choices = field_kind(cls, f.name)
        limits = meta.get("range")
        values = ", ".join(choices) if choices else describe_range(limits) if limits else kind.__name__
        rows.append({"setting": f.name, "default": json.dumps(defaults[f.name]), "values": values,
                     "symbol": meta.get("symbol", ""), "meaning": meta.get("doc", "")})
    return rows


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
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise SettingsError(f"--set {item!r}: expected key=value")
        settings_cls.refuse_unknown([key])
        kind = field_kind(settings_cls, key)[0]
        value = _parse_value(raw)
        if kind is str:
            value = raw.strip()
        if kind is bool and raw.strip() in ("0", "1"):  # a switch written as a number
            value = raw.strip() == "1"
        if kind is dict and not isinstance(value, dict):
            raise SettingsError(f"{key}: expected a JSON object such as '{{\"max_episode_steps\": 500}}'; got {raw!r}")
        out[key] = value
    return out
