"""``discrl tune --param``: the search space, read from the command line and checked against the settings.

A parameter is a setting of the algorithm and one of ``NAME=LOW:HIGH`` (a float, uniform),
``NAME=LOW:HIGH:log`` (a float, log-uniform), ``NAME=LOW:HIGH:int`` (a whole number; ``:int:log`` too)
or ``NAME=a,b,c`` (a choice). Every value it can take must lie in the setting's own range (the
metadata of ``setting()``) and, with the other settings as ``--set`` makes them, build valid settings.
The space is stored in the study, so that a study is only continued with the space it was started with.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

from discrl.common.config import SETTING_FIELDS, SettingsError, describe_range, field_kind, parse_overrides

__all__ = ["Param", "TuneSpec", "OBJECTIVES", "parse_param", "check_space", "distributions", "space_to_attr",
           "TuneInputError"]


class TuneInputError(ValueError):
    """A parameter, range or study that ``discrl tune`` refuses; the message says which and why."""


@dataclass(frozen=True)
class Param:
    """One dimension of the search space: ``kind`` is ``float``, ``int`` or ``choice``."""

    name: str
    kind: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple[Any, ...] = ()

    def describe(self) -> str:
        if self.kind == "choice":
            return f"{self.name} in {{{', '.join(map(str, self.choices))}}}"
        flags = (" log" if self.log else "") + (" int" if self.kind == "int" else "")
        return f"{self.name} in [{self.low:g}, {self.high:g}]{flags}"


OBJECTIVES = ("max-average", "final")  # the best evaluation of a run (the paper's measure), or its last one


@dataclass(frozen=True)
class TuneSpec:
    """What every trial of a study shares, kept in the study beside its space: a study is continued only
    with the same."""

    algo: str
    env_id: str
    timesteps: int
    seeds: tuple[int, ...]
    objective: str
    overrides: tuple[str, ...]  # --set, for every trial

    def to_attr(self) -> dict[str, Any]:
        return {**asdict(self), "seeds": list(self.seeds), "overrides": list(self.overrides)}

    @classmethod
    def from_attr(cls, attr: dict[str, Any]) -> TuneSpec:
        return cls(attr["algo"], attr["env_id"], int(attr["timesteps"]), tuple(attr["seeds"]), attr["objective"],
                   tuple(attr["overrides"]))

    def settings(self, params: dict[str, Any], seed: int, threads: int) -> Any:
        """The settings of one run of a trial: ``--set``, the trial's parameters, the seed and the threads."""
        from discrl.algorithms import settings_class

        cls = settings_class(self.algo)
        values = {**parse_overrides(list(self.overrides), cls), **params, "seed": seed}
        if threads:
            values["torch_threads"] = threads
        return cls(**values)


def _number(text: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TuneInputError(f"--param {spec}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise TuneInputError(f"--param {spec}: {text!r} is not a finite number")
    return value


def _range(name: str, spec: str, parts: list[str]) -> Param:
    flags = set(parts[2:])
    unknown = flags - {"log", "int"}
    if unknown or len(parts[2:]) != len(flags):
        raise TuneInputError(f"--param {spec}: after LOW:HIGH come only :log and :int (got {':'.join(parts[2:])})")
    low, high = _number(parts[0], spec), _number(parts[1], spec)
    kind = "int" if "int" in flags else "float"
    if kind == "int" and (low != round(low) or high != round(high)):
        raise TuneInputError(f"--param {spec}: an :int range takes whole numbers")
    if not low < high:
        raise TuneInputError(f"--param {spec}: LOW must be less than HIGH")
    if "log" in flags and low <= 0:
        raise TuneInputError(f"--param {spec}: a :log range must lie above 0")
    return Param(name, kind, low, high, "log" in flags)


def parse_param(spec: str) -> Param:
    """``NAME=LOW:HIGH[:log]``, ``NAME=LOW:HIGH:int`` or ``NAME=a,b,c`` as a ``Param`` (not yet checked
    against a settings class)."""
    name, sep, value = spec.partition("=")
    name = name.strip()
    if not sep or not name:
        raise TuneInputError(f"--param {spec!r}: expected NAME=LOW:HIGH[:log], NAME=LOW:HIGH:int or NAME=a,b,c")
    if ":" in value and "," not in value and "{" not in value:
        return _range(name, spec, value.split(":"))
    choices = tuple(c.strip() for c in value.split(",") if c.strip())
    if not choices:
        raise TuneInputError(f"--param {spec}: an empty list of choices")
    if len(set(choices)) != len(choices):
        raise TuneInputError(f"--param {spec}: a choice given twice")
    return Param(name, "choice", choices=choices)


def _typed_choices(param: Param, cls: type) -> Param:
    """The choices as the setting's values (numbers, switches, names), as ``--set`` would read each."""
    try:
        values = tuple(parse_overrides([f"{param.name}={c}"], cls)[param.name] for c in param.choices)
    except SettingsError as exc:
        raise TuneInputError(f"--param {param.name}: {exc}") from None
    if any(not isinstance(v, (bool, int, float, str)) for v in values):
        raise TuneInputError(f"--param {param.name}: choices must be numbers, switches or names")
    return Param(param.name, "choice", choices=values)


def _check_own_range(param: Param, cls: type) -> Param:
    """The kind of the setting and the range its metadata gives, for every value the parameter takes."""
    kind, names = field_kind(cls, param.name)
    if param.kind == "choice":
        return _typed_choices(param, cls)
    if kind not in (int, float):
        what = f"one of {', '.join(names)}" if names else kind.__name__
        raise TuneInputError(f"--param {param.name}: the setting is {what}, not a number: give NAME=a,b,c")
    if kind is int and param.kind != "int":
        raise TuneInputError(f"--param {param.name}: a whole-number setting: give {param.name}=LOW:HIGH:int")
    declared = SETTING_FIELDS.get(param.name)
    limits = declared.metadata.get("range") if declared is not None else None
    if limits is not None:
        low, high, low_inc, high_inc = limits
        assert param.low is not None and param.high is not None
        below = low is not None and (param.low < low or (param.low == low and not low_inc))
        above = high is not None and (param.high > high or (param.high == high and not high_inc))
        if below or above:
            raise TuneInputError(f"--param {param.name}={param.low:g}:{param.high:g}: outside the setting's range "
                                 f"{describe_range(limits)}")
    return param


def check_space(params: list[Param], cls: type, overrides: list[str]) -> list[Param]:
    """Each parameter checked against the settings class ``cls`` and the ``--set`` items: a known setting,
    not given twice nor by ``--set``, in the setting's range, and each end (each choice) valid settings."""
    try:
        fixed = parse_overrides(overrides, cls)
    except SettingsError as exc:
        raise TuneInputError(f"--set: {exc}") from None
    checked: list[Param] = []
    for param in params:
        try:
            cls.refuse_unknown([param.name])
        except SettingsError as exc:
            raise TuneInputError(f"--param {param.name}: {exc}") from None
        if param.name in ("seed", "torch_threads"):
            flag = "--seeds" if param.name == "seed" else "--threads"
            raise TuneInputError(f"--param {param.name}: give it as {flag}")
        if param.name in fixed or any(p.name == param.name for p in checked):
            raise TuneInputError(f"--param {param.name}: given twice (or by --set as well)")
        param = _check_own_range(param, cls)
        for value in param.choices or (param.low, param.high):
            value = int(value) if param.kind == "int" else value
            try:
                cls(**{**fixed, param.name: value})
            except SettingsError as exc:
                raise TuneInputError(f"--param {param.name}={value}: {exc} (change the others with --set)") from None
        checked.append(param)
    if not checked:
        raise TuneInputError("tune needs at least one --param")
    return checked


def distributions(params: list[Param]) -> dict[str, Any]:
    """Optuna's distribution of each parameter."""
    import optuna

    out: dict[str, Any] = {}
    for p in params:
        if p.kind == "choice":
            out[p.name] = optuna.distributions.CategoricalDistribution(list(p.choices))
        elif p.kind == "int":
            out[p.name] = optuna.distributions.IntDistribution(int(p.low or 0), int(p.high or 0), log=p.log)
        else:
            out[p.name] = optuna.distributions.FloatDistribution(float(p.low or 0), float(p.high or 0), log=p.log)
    return out


def space_to_attr(params: list[Param]) -> list[dict[str, Any]]:
    """The space as JSON-ready records (sorted by name): what the study keeps in its user attributes."""
    return [{**asdict(p), "choices": list(p.choices)} for p in sorted(params, key=lambda p: p.name)]
