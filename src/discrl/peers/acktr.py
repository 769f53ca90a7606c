"""ACKTR (Wu et al., 2017) for continuous control, in discrl's PyTorch: K-FAC natural gradients with a
trust region for the Gaussian policy and for the value network (``discrl.math.kfac``).

Each row is one batch of ``n_steps`` = 2,500 steps. Advantages are GAE(gamma, lambda) from the value
network before it is fitted; the value network then takes ``vf_iters`` K-FAC steps on the squared
error to the lambda-returns (plus weight decay), its Fisher from the Gaussian likelihood
``v + N(0, 1)``; the policy takes one K-FAC step on ``-mean(A log pi(a|s))`` with standardised
advantages, its Fisher from ``-mean(log pi(a|s))`` at the sampled actions; then the step size is
divided by 1.5 if the KL from the old policy exceeds twice ``desired_kl`` and multiplied by 1.5 if it
falls below half of it, as ``baselines/acktr/acktr_cont.py`` does.
"""

from __future__ import annotations

from typing import Any, ClassVar

import torch

from discrl.algorithms.acktr import ACKTRSettings
from discrl.math.estimators import gae
from discrl.math.kfac import KFAC
from discrl.math.networks import GaussianPolicy, gaussian_kl, normc_mlp
from discrl.math.numpy_actor import NumpyActor
from discrl.math.replay import Batch
from discrl.peers.native import NativeTrainer

__all__ = ["ACKTR", "next_observations"]

MIN_LR, MAX_LR = 1e-8, 1.0  # the reference's bounds of the adapted step size


def next_observations(batch: Batch) -> torch.Tensor:
    """``s_{t+1}`` of each step of a one-environment batch ``[N, obs_dim]``: the next row, the observation
    after the batch for its last step, a truncated episode's final observation where it was cut."""
    obs = batch.obs[:, 0]
    nxt = torch.cat([obs[1:], batch.last_next_obs[:1]], dim=0).clone()
    if len(batch.trunc_index):
        nxt[batch.trunc_index] = batch.trunc_obs
    return nxt


class ACKTR(NativeTrainer):
    """ACKTR: ``ACKTR("Hopper-v5").learn(1_000_000)``; keyword arguments are ``ACKTRSettings``."""

    settings_cls: ClassVar[type[ACKTRSettings]] = ACKTRSettings
    stats_columns: ClassVar[tuple[str, ...]] = ("policy_loss", "value_loss", "kl", "pi_lr", "pi_trust_scale",
                                                "vf_trust_scale", "explained_variance", "std")
    settings: ACKTRSettings

    def _build(self) -> None:
        s = self.settings
        self.policy = GaussianPolicy(self.obs_dim, self.act_dim, s.hidden_size).to(self.device)
        self.value_net = normc_mlp(self.obs_dim, 1, s.hidden_size, 2, "elu", out_std=1.0).to(self.device)
        self.pi_kfac = KFAC(self.policy, s.momentum, s.pi_kl_clip, s.pi_damping, s.pi_stats_decay, s.inverse_every,
                            s.pi_cold_iter, s.weight_decay)
        self.vf_kfac = KFAC(self.value_net, s.momentum, s.vf_kl_clip, s.vf_damping, s.vf_stats_decay,
                            s.inverse_every, s.vf_cold_iter, s.weight_decay)
        self.pi_lr = s.pi_lr

    def _actor(self) -> NumpyActor:
        return self.policy.numpy_actor()

    def _train_row(self) -> tuple[dict[str, float], list[float]]:
        s = self.settings
        batch, returns = self._collect(s.n_steps)
        obs = self.obs_norm.normalize_torch(batch.obs[:, 0])
        with torch.no_grad():
            values = self.value_net(obs).squeeze(-1)
            next_values = self.value_net(self.obs_norm.normalize_torch(next_observations(batch))).squeeze(-1)
            next_values = next_values * (~batch.terminated[:, 0]).float()
        ends = batch.terminated[:, 0] | batch.truncated[:, 0]
        adv, targets = gae(batch.rewards[:, 0], values, next_values, ends, s.gamma, s.lam)
        explained = 1.0 - float((targets - values).var() / targets.var().clamp(min=1e-8))
        value_loss, vf_scale = self._fit_value(obs, targets)
        policy_loss, kl, pi_scale = self._update_policy(obs, batch.actions[:, 0], adv)
        stats = {"policy_loss": policy_loss, "value_loss": value_loss, "kl": kl, "pi_lr": self.pi_lr,
                 "pi_trust_scale": pi_scale, "vf_trust_scale": vf_scale, "explained_variance": explained,
                 "std": float(self.policy.log_std.detach().exp().mean())}
        if kl > 2 * s.desired_kl:  # the step size for the next batch
            self.pi_lr = max(MIN_LR, self.pi_lr / 1.5)
        elif kl < s.desired_kl / 2:
            self.pi_lr = min(MAX_LR, self.pi_lr * 1.5)
        return stats, returns

    def _fit_value(self, obs: torch.Tensor, targets: torch.Tensor) -> tuple[float, float]:
        """``vf_iters`` K-FAC steps on ``mean((V - target)^2) + weight_decay * |W|^2 / 2``; the last loss, scale."""
        s, loss, scale = self.settings, torch.zeros(()), 1.0
        weights = [m.weight for m in self.vf_kfac.layers]
        for _ in range(s.vf_iters):
            with self.vf_kfac.capture():
                v = self.value_net(obs).squeeze(-1)
            sampled = ((v - (v.detach() + torch.randn_like(v))) ** 2).mean()  # the Gaussian likelihood's Fisher
            self.vf_kfac.update_stats(sampled)
            loss = ((v - targets) ** 2).mean()
            self.value_net.zero_grad()
            (loss + s.weight_decay * sum((w * w).sum() for w in weights) / 2).backward()
            scale = self.vf_kfac.step(s.vf_lr)
        return float(loss.detach()), scale

    def _update_policy(self, obs: torch.Tensor, actions: torch.Tensor, adv: torch.Tensor) -> tuple[float, float, float]:
        """One K-FAC step on ``-mean(A log pi(a|s))``; the loss, the KL from the old policy, the scale."""
        adv = (adv - adv.mean()) / (adv.std(unbiased=False) + 1e-8)
        with torch.no_grad():
            old_mean, old_log_std = self.policy.mean(obs), self.policy.log_std.clone()
        with self.pi_kfac.capture():
            log_prob = self.policy.log_prob(obs, actions)
        self.pi_kfac.update_stats(-log_prob.mean())
        loss = -(adv * log_prob).mean()
        self.policy.zero_grad()
        loss.backward()
        scale = self.pi_kfac.step(self.pi_lr)
        with torch.no_grad():
            kl = gaussian_kl(old_mean, old_log_std, self.policy.mean(obs), self.policy.log_std).mean()
        return float(loss.detach()), float(kl), scale

    def _algo_state(self, include_replay: bool) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "value_net": self.value_net.state_dict(),
                "pi_kfac": self.pi_kfac.state_dict(), "vf_kfac": self.vf_kfac.state_dict(), "pi_lr": self.pi_lr}

    def _load_algo_state(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.value_net.load_state_dict(state["value_net"])
        self.pi_kfac.load_state_dict(state["pi_kfac"])
        self.vf_kfac.load_state_dict(state["vf_kfac"])
        self.pi_lr = float(state["pi_lr"])
