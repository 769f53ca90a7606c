"""Trust-PCL (Nachum et al., 2018) in discrl's PyTorch: off-policy path consistency with relative entropy
to a lagged policy (``discrl.math.path_consistency``), as the authors' ``pcl_rl`` runs it on MuJoCo.

Every ``train_every`` = 10 environment steps: the lagged networks move towards the online ones
(``theta_bar <- lag theta_bar + (1 - lag) theta``), the steps just taken go into a FIFO replay as
sub-episodes (cut where an episode ends), the relative-entropy weight ``lam`` moves 1% of the way
towards the one whose optimal policy lies ``max_divergence`` per step from the lagged policy on
the latest episodes' returns, and one Adam step on the path-consistency loss of ``replay_batch``
sub-episodes drawn uniformly from the replay.
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar

import numpy as np
import torch

from discrl.algorithms.trust_pcl import TrustPCLSettings
from discrl.math.networks import GaussianPolicy, normc_mlp
from discrl.math.numpy_actor import NumpyActor
from discrl.math.path_consistency import best_relative_entropy_coef, path_consistency, pcl_loss
from discrl.math.replay import Batch
from discrl.peers.native import NativeTrainer
from discrl.training.update import adam

__all__ = ["TrustPCL", "SubEpisodeReplay", "sub_episodes"]

LAMBDA_STEP = 0.01  # lam <- 0.99 lam + 0.01 lam*, as the reference


def sub_episodes(batch: Batch) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, bool]]:
    """A one-environment batch cut where episodes end: ``(observations [L + 1], actions [L], rewards [L],
    terminated)`` each, its last observation the final one of a truncated episode or the one after the batch."""
    batch = batch.to("cpu")
    obs, actions = batch.obs[:, 0].numpy(), batch.actions[:, 0].numpy()
    rewards, terminated = batch.rewards[:, 0].numpy(), batch.terminated[:, 0].numpy()
    truncated = batch.truncated[:, 0].numpy()
    finals = dict(zip(batch.trunc_index.tolist(), batch.trunc_obs.numpy()))
    pieces, start = [], 0
    for t in range(len(rewards)):
        if terminated[t] or truncated[t] or t == len(rewards) - 1:
            last = obs[t] if terminated[t] else finals.get(t, batch.last_next_obs[0].numpy())
            pieces.append((np.concatenate([obs[start:t + 1], last[None]]), actions[start:t + 1],
                           rewards[start:t + 1], bool(terminated[t])))
            start = t + 1
    return pieces


class SubEpisodeReplay:
    """A FIFO of up to ``capacity`` sub-episodes of at most ``chunk`` steps, zero-padded."""

    def __init__(self, capacity: int, chunk: int, obs_dim: int, act_dim: int) -> None:
        self.obs = np.zeros((capacity, chunk + 1, obs_dim), np.float32)
        self.actions = np.zeros((capacity, chunk, act_dim), np.float32)
        self.rewards = np.zeros((capacity, chunk), np.float32)
        self.lengths = np.zeros(capacity, np.int64)
        self.terminated = np.zeros(capacity, bool)
        self.pos, self.full = 0, False

    def __len__(self) -> int:
        return len(self.lengths) if self.full else self.pos

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, terminated: bool) -> None:
        i, n = self.pos, len(rewards)
        self.obs[i], self.actions[i], self.rewards[i] = 0.0, 0.0, 0.0
        self.obs[i, : n + 1], self.actions[i, :n], self.rewards[i, :n] = obs, actions, rewards
        self.lengths[i], self.terminated[i] = n, terminated
        self.pos = (i + 1) % len(self.lengths)
        self.full = self.full or self.pos == 0

    def state_dict(self) -> dict[str, Any]:
        """The filled rows, as tensors."""
        rows = len(self)
        return {"pos": self.pos, "full": self.full,
                **{k: torch.from_numpy(getattr(self, k)[:rows].copy())
                   for k in ("obs", "actions", "rewards", "lengths", "terminated")}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k in ("obs", "actions", "rewards", "lengths", "terminated"):
            rows = np.asarray(state[k])
            getattr(self, k)[: len(rows)] = rows
        self.pos, self.full = int(state["pos"]), bool(state["full"])


class TrustPCL(NativeTrainer):
    """Trust-PCL: ``TrustPCL("Hopper-v5").learn(1_000_000)``; keyword arguments are ``TrustPCLSettings``."""

    settings_cls: ClassVar[type[TrustPCLSettings]] = TrustPCLSettings
    stats_columns: ClassVar[tuple[str, ...]] = ("loss", "consistency", "relative_entropy_weight", "train_steps",
                                                "replay_size", "std")
    settings: TrustPCLSettings

    def _build(self) -> None:
        s = self.settings
        self.policy = GaussianPolicy(self.obs_dim, self.act_dim, s.hidden_size, s.hidden_layers).to(self.device)
        self.value_net = normc_mlp(self.obs_dim, 1, s.hidden_size, s.hidden_layers, "tanh").to(self.device)
        self.target_policy = copy.deepcopy(self.policy).requires_grad_(False)
        self.target_value = copy.deepcopy(self.value_net).requires_grad_(False)
        params = [*self.policy.parameters(), *self.value_net.parameters()]
        self.optimizer = adam(params, s.lr, s.adam_eps)  # DISC's: the fused kernel where torch has it
        self.replay = SubEpisodeReplay(s.replay_size, s.train_every, self.obs_dim, self.act_dim)
        self.lam = s.lambda_init
        self.train_steps = 0
        self._episodes: list[list[float]] = []  # [return, length] of the latest lambda_episodes episodes
        self._episode_length = 0

    def _actor(self) -> NumpyActor:
        return self.policy.numpy_actor()

    def _train_row(self) -> tuple[dict[str, float], list[float]]:
        s, done, returns, losses = self.settings, 0, [], []
        while done < s.n_steps:
            steps = min(s.train_every, s.n_steps - done)
            self._lag_targets()
            batch, ended = self._collect(steps)
            done += steps
            returns += ended
            self._remember(batch, ended)
            if self._episodes:
                recent = np.array(self._episodes)
                target = best_relative_entropy_coef(recent[:, 0], recent[:, 1], s.max_divergence)
                self.lam = (1 - LAMBDA_STEP) * self.lam + LAMBDA_STEP * target
            if len(self.replay) >= s.replay_batch:
                losses.append(self._train_step())
        stats = {"loss": float(np.mean([x[0] for x in losses])) if losses else None,
                 "consistency": float(np.mean([x[1] for x in losses])) if losses else None,
                 "relative_entropy_weight": self.lam, "train_steps": self.train_steps,
                 "replay_size": len(self.replay), "std": float(self.policy.log_std.detach().exp().mean())}
        return stats, returns

    @torch.no_grad()
    def _lag_targets(self) -> None:
        lag = self.settings.target_lag
        for online, lagged in ((self.policy, self.target_policy), (self.value_net, self.target_value)):
            for p, q in zip(online.parameters(), lagged.parameters()):
                q.mul_(lag).add_(p, alpha=1 - lag)

    def _remember(self, batch: Batch, ended: list[float]) -> None:
        """The batch's sub-episodes into the replay, and the lengths of the episodes that ended."""
        ends = (batch.terminated[:, 0] | batch.truncated[:, 0]).tolist()
        returns = iter(ended)
        for end in ends:
            self._episode_length += 1
            if end:
                self._episodes = [*self._episodes, [next(returns), float(self._episode_length)]][
                    -self.settings.lambda_episodes:]
                self._episode_length = 0
        for piece in sub_episodes(batch):
            self.replay.add(*piece)

    def _train_step(self) -> tuple[float, float]:
        """One Adam step on the path-consistency loss of a replay batch; the loss and the mean |C|."""
        s = self.settings
        idx = self.np_rng.integers(len(self.replay), size=s.replay_batch)
        as_tensor = lambda a: torch.as_tensor(a, device=self.device)  # noqa: E731
        obs = self.obs_norm.normalize_torch(as_tensor(self.replay.obs[idx]).transpose(0, 1))  # [L + 1, B, d]
        actions = as_tensor(self.replay.actions[idx]).transpose(0, 1)
        rewards = as_tensor(self.replay.rewards[idx]).T
        lengths = as_tensor(self.replay.lengths[idx])
        terminated = as_tensor(self.replay.terminated[idx])
        log_probs = self.policy.log_prob(obs[:-1], actions)
        values = self.value_net(obs[:-1]).squeeze(-1)
        with torch.no_grad():
            target_log_probs = self.target_policy.log_prob(obs[:-1], actions)
            target_values = self.target_value(obs).squeeze(-1)
            final = target_values.gather(0, lengths[None, :]).squeeze(0) * (~terminated).float()
        c = path_consistency(rewards, log_probs, target_log_probs, values, target_values[:-1], final, lengths,
                             s.gamma, s.rollout, s.tau, self.lam)
        loss = pcl_loss(c, log_probs, values, lengths, s.gamma, s.rollout, s.clip_adv, s.critic_weight)
        self.optimizer.zero_grad()
        loss.backward()
        if s.clip_norm:  # g * clip / max(|g|, clip) over all the gradients, as TensorFlow's clip_by_global_norm
            grads = [p.grad for group in self.optimizer.param_groups for p in group["params"] if p.grad is not None]
            norm = float(torch.sqrt(sum((g * g).sum() for g in grads)))
            for g in grads:
                g.mul_(s.clip_norm / max(norm, s.clip_norm))
        self.optimizer.step()
        self.train_steps += 1
        valid = torch.arange(c.shape[0], device=c.device)[:, None] < lengths[None, :]
        return float(loss.detach()), float(c.detach().abs()[valid].mean())

    def _on_fresh_episodes(self) -> None:
        self._episode_length = 0

    def _algo_state(self, include_replay: bool) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "value_net": self.value_net.state_dict(),
                "target_policy": self.target_policy.state_dict(), "target_value": self.target_value.state_dict(),
                "optimizer": self.optimizer.state_dict(), "lam": self.lam, "train_steps": self.train_steps,
                "episodes": [list(e) for e in self._episodes], "episode_length": self._episode_length,
                "replay": self.replay.state_dict() if include_replay else None}

    def _load_algo_state(self, state: dict[str, Any]) -> None:
        for name in ("policy", "value_net", "target_policy", "target_value", "optimizer"):
            getattr(self, name).load_state_dict(state[name])
        self.lam, self.train_steps = float(state["lam"]), int(state["train_steps"])
        self._episodes = [list(map(float, e)) for e in state["episodes"]]
        self._episode_length = int(state["episode_length"])
        if state["replay"] is not None:
            self.replay.load_state_dict(state["replay"])
