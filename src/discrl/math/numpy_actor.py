"""The policy's mean network as NumPy matrix products, without torch: what samples the environments and
what the background evaluator's process runs, which then starts without importing torch."""

from __future__ import annotations

import numpy as np

__all__ = ["NumpyActor"]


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
