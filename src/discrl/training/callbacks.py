"""Training callbacks in the spirit of Stable-Baselines3, called once per iteration."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from discrl.training.protocols import Model

__all__ = ["Callback", "FunctionCallback", "CallbackList", "as_callback", "CallbackLike"]


class Callback:
    """Override any hook. ``on_iteration`` returning ``False`` stops training."""

    def on_training_start(self, model: Model) -> None:
        pass

    def on_iteration(self, model: Model, metrics: dict[str, Any]) -> bool | None:
        return None

    def on_training_end(self, model: Model) -> None:
        pass


class FunctionCallback(Callback):
    """Wraps ``fn(model, metrics) -> bool | None`` as an ``on_iteration`` hook."""

    def __init__(self, fn: Callable[[Model, dict[str, Any]], bool | None]) -> None:
        self.fn = fn

    def on_iteration(self, model: Model, metrics: dict[str, Any]) -> bool | None:
        return self.fn(model, metrics)


class CallbackList(Callback):
    """Runs several callbacks in order; any ``False`` stops training."""

    def __init__(self, callbacks: list[Callback]) -> None:
        self.callbacks = callbacks

    def on_training_start(self, model: Model) -> None:
        for cb in self.callbacks:
            cb.on_training_start(model)

    def on_iteration(self, model: Model, metrics: dict[str, Any]) -> bool | None:
        results = [cb.on_iteration(model, metrics) for cb in self.callbacks]
        return False if any(r is False for r in results) else None

    def on_training_end(self, model: Model) -> None:
        for cb in self.callbacks:
            cb.on_training_end(model)


CallbackLike = Callback | Callable[..., Any] | list | None


def as_callback(callback: CallbackLike) -> Callback:
    """Accept ``None``, a ``Callback``, a function or a list of either."""
    if callback is None:
        return Callback()
    if isinstance(callback, Callback):
        return callback
    if isinstance(callback, list):
        return CallbackList([as_callback(c) for c in callback])
    if callable(callback):
        return FunctionCallback(callback)
    raise TypeError(f"callback must be a Callback, a function or a list, got {type(callback).__name__}")
