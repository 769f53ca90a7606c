"""``--config FILE`` for ``train`` and ``sweep``: a run's options kept in a file beside the code, under the
command line's (an option given on the command line wins; its ``--set`` items come after the file's settings).

A TOML file has the top-level keys ``algo``, ``env``, ``seed``, ``timesteps``, ``stop_after``, ``threads``,
``out`` and ``track`` (a tracker's name or a list of them; a sweep's also ``seeds``, ``jobs``, ``backend``,
``address``, ``retries``; its ``algo`` and ``env`` may be lists), and a ``[settings]`` table with the names
of ``--set``. A run's own config.json is read too, so a run can be made again from its folder.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from discrl.cli.common import UsageError, non_negative, non_negative_steps, positive_steps

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

__all__ = ["read_config", "apply_config", "TRAIN_KEYS", "SWEEP_KEYS"]

TRAIN_KEYS = ("algo", "env", "seed", "timesteps", "stop_after", "threads", "out", "track", "settings")
SWEEP_KEYS = (*TRAIN_KEYS, "seeds", "jobs", "backend", "address", "retries")
_RUN_CONFIG_KEYS = {"algo", "env_id", "settings", "schedule_timesteps", "target_timesteps", "versions"}


def _from_run_config(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """A run folder's config.json as the keys of a config file: the same run again."""
    unknown = sorted(set(data) - _RUN_CONFIG_KEYS)
    if unknown or "algo" not in data or "env_id" not in data:
        raise UsageError(f"--config {path}: not a discrl run's config.json (unknown keys {unknown}, or no algo or "
                         f"env_id)")
    settings = dict(data.get("settings") or {})
    out: dict[str, Any] = {"algo": data["algo"], "env": data["env_id"], "settings": settings}
    if "seed" in settings:
        out["seed"] = settings.pop("seed")
    threads = settings.pop("torch_threads", 0)  # 0: automatic, as when --threads is not given
    if threads:
        out["threads"] = threads
    schedule, target = data.get("schedule_timesteps"), data.get("target_timesteps")
    if schedule:
        out["timesteps"] = schedule
        if target and target < schedule:
            out["stop_after"] = target
    return out


def read_config(path: Path, keys: tuple[str, ...]) -> dict[str, Any]:
    """The options of a TOML file or a run's config.json; one ``UsageError`` for a file that cannot be read,
    bad syntax, or a key that is none of ``keys``."""
    try:
        text = path.read_text()
    except OSError as exc:
        raise UsageError(f"--config {path}: {exc.strerror or exc}") from None
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"--config {path}: {exc}") from None
    if not isinstance(data, dict):
        raise UsageError(f"--config {path}: expected a table of options")
    if path.suffix == ".json":
        data = _from_run_config(data, path)
    unknown = sorted(set(data) - set(keys))
    if unknown:
        raise UsageError(f"--config {path}: unknown key {unknown[0]!r} (known: {', '.join(keys)})")
    if not isinstance(data.get("settings", {}), dict):
        raise UsageError(f"--config {path}: settings must be a table ([settings])")
    return data


def _checked(path: Path, key: str, value: Any) -> Any:
    """A file's value as the command line's option would read it: steps as 1M or 300k, whole numbers."""
    readers = {"timesteps": positive_steps, "stop_after": non_negative_steps, "seed": non_negative,
               "jobs": non_negative, "threads": non_negative, "retries": non_negative}
    try:
        if key in readers:
            if isinstance(value, bool) or not isinstance(value, (int, float, str)):
                raise argparse.ArgumentTypeError(f"expected a number, got {value!r}")
            return readers[key](str(value))
        if key == "seeds":
            return [non_negative(str(v)) for v in (value if isinstance(value, list) else [value])]
        if key == "track":
            names = value if isinstance(value, list) else [value]
            unknown = [v for v in names if v not in ("mlflow", "wandb")]
            if unknown:
                raise argparse.ArgumentTypeError(f"unknown tracker {unknown[0]!r} (known: mlflow, wandb)")
            return [str(v) for v in names]
        if key == "algo":
            from discrl.algorithms import ALGORITHMS

            unknown = [v for v in (value if isinstance(value, list) else [value]) if v not in ALGORITHMS]
            if unknown:
                raise argparse.ArgumentTypeError(f"unknown algorithm {unknown[0]!r} (known: {', '.join(ALGORITHMS)})")
        if key in ("algo", "env") and isinstance(value, list):
            return [str(v) for v in value]
        if not isinstance(value, str):
            raise argparse.ArgumentTypeError(f"expected text, got {value!r}")
        return value
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"--config {path}: {key}: {exc}") from None


def _setting_item(key: str, value: Any) -> str:
    return f"{key}={value if isinstance(value, str) else json.dumps(value)}"


def apply_config(args: argparse.Namespace, sweep: bool) -> None:
    """Fill the options the command line left unsaid from ``args.config``; the file's settings go before the
    command line's ``--set`` items, so that those win."""
    if not getattr(args, "config", None):
        return
    path = Path(args.config)
    data = read_config(path, SWEEP_KEYS if sweep else TRAIN_KEYS)
    settings = data.pop("settings", {})
    for key, value in data.items():
        value = _checked(path, key, value)
        name = "seeds" if sweep and key == "seed" else key
        if sweep and name == "seeds" and not isinstance(value, list):
            value = [value]
        if not sweep and key in ("algo", "env") and isinstance(value, list):
            raise UsageError(f"--config {path}: {key}: train takes one, not a list")
        if sweep and key in ("algo", "env") and not isinstance(value, list):
            value = [value]
        if getattr(args, name, None) in (None, 0) or (name == "set" and not args.set):
            setattr(args, name, value)
    args.set = [_setting_item(k, v) for k, v in settings.items()] + list(args.set or [])
