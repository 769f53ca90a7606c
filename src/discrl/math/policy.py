"""Gaussian MLP policy and separate MLP value function (SPEC section 2)."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor, nn

from discrl.math.numpy_actor import NumpyActor

__all__ = ["ActorCritic", "NumpyActor", "mlp", "numpy_layers"]


def numpy_layers(net: nn.Sequential) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The linear layers of ``net`` as NumPy copies: each weight transposed (``h @ w + b``) and each bias."""
    linears = [m for m in net if isinstance(m, nn.Linear)]
    return ([m.weight.detach().cpu().numpy().T.copy() for m in linears],
            [m.bias.detach().cpu().numpy().copy() for m in linears])


def mlp(in_dim: int, out_dim: int, hidden: int, layers: int, out_gain: float) -> nn.Sequential:
    """``layers`` tanh hidden layers, then a linear head; orthogonal init, zero biases."""
    modules: list[nn.Module] = []
    dim = in_dim
    for _ in range(layers):
        linear = nn.Linear(dim, hidden)
        nn.init.orthogonal_(linear.weight, gain=math.sqrt(2.0))
        nn.init.zeros_(linear.bias)
        modules += [linear, nn.Tanh()]
        dim = hidden
    head = nn.Linear(dim, out_dim)
    nn.init.orthogonal_(head.weight, gain=out_gain)
    nn.init.zeros_(head.bias)
    modules.append(head)
    return nn.Sequential(*modules)


class ActorCritic(nn.Module):
    """Policy ``N(mean(s), diag(exp(log_std))^2)`` with a state-independent ``log_std`` and a value net."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 64, layers: int = 2) -> None:
        super().__init__()
        self.mean_net = mlp(obs_dim, act_dim, hidden, layers, out_gain=0.01)
        self.log_std = nn.Parameter(torch.zeros(act_dim))
        self.value_net = mlp(obs_dim, 1, hidden, layers, out_gain=1.0)

    def mean(self, obs: Tensor) -> Tensor:
        return self.mean_net(obs)

    def value(self, obs: Tensor) -> Tensor:
        return self.value_net(obs).squeeze(-1)

    def numpy_actor(self) -> NumpyActor:
        """A frozen NumPy copy of the mean network, for sampling without torch overhead."""
        return NumpyActor(*numpy_layers(self.mean_net), self.log_std.detach().cpu().numpy().copy())
