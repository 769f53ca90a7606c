"""The policies as NumPy matrix products, without torch: DISC's (and the native peers') mean network, which
samples the environments and runs the background evaluator's episodes, and SQL's sampling network; the
evaluator's process then starts without importing torch."""

from __future__ import annotations

import numpy as np

from discrl.math.normalization import normalize_array

__all__ = ["NumpyActor", "FrozenSampler"]


class NumpyActor:
    """The mean network as NumPy matrix products: one observation costs a few microseconds."""

    def __init__(self, weights: list[np.ndarray], biases: list[np.ndarray], log_std: np.ndarray) -> None:
        self.weights = weights
        self.biases = biases
        self.log_std = log_std.astype(np.float32)
        self.std = np.exp(self.log_std)

    def mean(self, obs: np.ndarray) -> np.ndarray:
        h = obs
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w + b
            if i < last:
                h = np.tanh(h)
        return h


class FrozenSampler:
    """The sampling network's NumPy copy, ``a = tanh(f(s, xi))`` mapped onto the task's bounds (``xi = 0``: the
    deterministic policy), on the frozen observation statistics; picklable, and without torch, so that SQL's
    background evaluator starts without it."""

    def __init__(self, weights: list[np.ndarray], biases: list[np.ndarray], low: np.ndarray, high: np.ndarray,
                 mean: np.ndarray, inv_std: np.ndarray, clip: float) -> None:
        self.weights, self.biases = weights, biases
        self.low, self.high, self.mean, self.inv_std, self.clip = low, high, mean, inv_std, clip

    def squashed(self, obs: np.ndarray, latent: np.ndarray) -> np.ndarray:
        h = np.concatenate([normalize_array(obs, self.mean, self.inv_std, self.clip), latent], axis=-1)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            h = h @ w + b
            h = np.maximum(h, 0.0) if i < len(self.weights) - 1 else np.tanh(h)
        return h

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        a = self.squashed(obs, np.zeros((*obs.shape[:-1], len(self.low)), np.float32))
        return self.low + (a + 1.0) * 0.5 * (self.high - self.low)
