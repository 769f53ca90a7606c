"""The networks of the native peers (ACKTR, Trust-PCL, SQL): MLPs with the "normc" initialisation of OpenAI
Baselines and the pcl_rl code, and a Gaussian policy with a state-independent log standard deviation."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from discrl.math.numpy_actor import NumpyActor
from discrl.math.policy import numpy_layers

__all__ = ["normc_mlp", "mlp_per_state", "GaussianPolicy", "gaussian_log_prob", "gaussian_kl"]

ACTIVATIONS = {"tanh": nn.Tanh, "elu": nn.ELU, "relu": nn.ReLU}


def normc_mlp(in_dim: int, out_dim: int, hidden: int, layers: int, activation: str = "tanh",
              out_std: float = 1.0) -> nn.Sequential:
    """``layers`` hidden layers, then a linear head; each unit's weights a Gaussian draw scaled to norm 1
    (the head's to ``out_std``), biases 0."""
    modules: list[nn.Module] = []
    dims = [in_dim] + [hidden] * layers + [out_dim]
    for i in range(len(dims) - 1):
        linear = nn.Linear(dims[i], dims[i + 1])
        with torch.no_grad():
            w = torch.randn_like(linear.weight)
            linear.weight.copy_(w * (out_std if i == len(dims) - 2 else 1.0) / w.norm(dim=1, keepdim=True))
            linear.bias.zero_()
        modules.append(linear)
        if i < len(dims) - 2:
            modules.append(ACTIVATIONS[activation]())
    return nn.Sequential(*modules)


def mlp_per_state(net: nn.Sequential, states: Tensor, inputs: Tensor) -> Tensor:
    """``net(cat([states[:, None].expand(-1, K, -1), inputs], -1))`` for ``inputs`` ``[B, K, d]``, with the first
    layer's state half ``W_s s + b`` computed once per state and broadcast over the ``K`` inputs, not ``K`` times:
    SQL's networks take 16 actions or latents per state, and on Humanoid-v5 (348 of 365 inputs) that half is
    most of their work. ``net`` starts with an ``nn.Linear`` over ``states``' and ``inputs``' widths."""
    first, width = net[0], states.shape[-1]
    assert isinstance(first, nn.Linear) and first.in_features == width + inputs.shape[-1]
    h = nn.functional.linear(states, first.weight[:, :width], first.bias)[:, None] + nn.functional.linear(
        inputs, first.weight[:, width:])
    for layer in list(net)[1:]:
        h = layer(h)
    return h


def gaussian_log_prob(actions: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
    """``log N(a; mean, diag(exp(log_std))^2)`` summed over the action's dimensions."""
    z = (actions - mean) * torch.exp(-log_std)
    return (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_kl(mean_p: Tensor, log_std_p: Tensor, mean_q: Tensor, log_std_q: Tensor) -> Tensor:
    """``KL(p || q)`` of diagonal Gaussians, per sample:
    ``sum_d log(s_q / s_p) + (s_p^2 + (m_p - m_q)^2) / (2 s_q^2) - 1/2``."""
    var_p, var_q = torch.exp(2 * log_std_p), torch.exp(2 * log_std_q)
    return (log_std_q - log_std_p + (var_p + (mean_p - mean_q) ** 2) / (2 * var_q) - 0.5).sum(-1)


class GaussianPolicy(nn.Module):
    """``N(mean(s), diag(exp(log_std))^2)``: a tanh MLP mean (normc init, head at 0.1) and a state-independent
    ``log_std`` starting at ``log_std_init``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 64, layers: int = 2,
                 log_std_init: float = 0.0) -> None:
        super().__init__()
        self.mean_net = normc_mlp(obs_dim, act_dim, hidden, layers, "tanh", out_std=0.1)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def mean(self, obs: Tensor) -> Tensor:
        return self.mean_net(obs)

    def log_prob(self, obs: Tensor, actions: Tensor) -> Tensor:
        return gaussian_log_prob(actions, self.mean(obs), self.log_std)

    def numpy_actor(self) -> NumpyActor:
        """A NumPy copy of the mean network and the log std, which samples and evaluates (DISC's ``collect``)."""
        return NumpyActor(*numpy_layers(self.mean_net), self.log_std.detach().cpu().numpy().copy())
