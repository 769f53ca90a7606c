"""The trainer's phase inputs outside ``Trainer.learn``, for sections that time one phase at a time.

A ``Workload`` holds what ``discrl.training.prepare.prepare`` and ``discrl.training.update.update`` take and calls them
as the trainer's iteration does: the recomputation's table in the previous call's memory, the
update's thread count from ``discrl.common.threads.update_thread_count``, both under the settings' matmul
precision. Its store holds L copies of one batch, so that every copy passes the inclusion rule and
each gradient step draws 64 L samples: the cost of an iteration with L batches included.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from discrl import DISC, DISCSettings, Trainer
from discrl.common.config import Settings
from discrl.common.threads import available_threads, matmul_precision, set_threads, update_thread_count
from discrl.math.normalization import ObservationNormalizer, RewardScaler
from discrl.math.policy import ActorCritic
from discrl.math.replay import Batch, ReplayStore
from discrl.training.prepare import Prepared, prepare
from discrl.training.rollout import Rollout, collect
from discrl.training.samplers import make_sampler
from discrl.training.update import adam, step, update


@dataclass
class Workload:
    """Settings, networks, optimiser, statistics and store: the inputs of the recomputation and the update."""

    settings: Settings
    policy: ActorCritic
    optimizer: torch.optim.Optimizer
    obs_norm: ObservationNormalizer
    reward_scaler: RewardScaler
    store: ReplayStore
    device: torch.device
    alpha_is: float
    memory: Tensor | None = None  # the last recomputation's table, reused as the trainer reuses it

    @classmethod
    def of(cls, model: Trainer) -> Workload:
        """A trainer's own objects (shared, not copied)."""
        return cls(model.settings, model.policy, model.optimizer, model.obs_norm, model.reward_scaler, model.store,
                   model.device, model.alpha_is)

    @property
    def max_threads(self) -> int:
        return self.settings.torch_threads or available_threads()

    def prepare(self) -> Prepared:
        """``discrl.training.prepare.prepare`` on all threads; the result is valid until the next call."""
        set_threads(self.max_threads)
        with matmul_precision(self.settings.matmul_precision):
            p = prepare(self.settings, self.store, self.policy, self.obs_norm, self.reward_scaler, self.device,
                        self.memory)
        self.memory = p.samples.memory
        return p

    def update(self, p: Prepared) -> dict[str, float]:
        """``discrl.training.update.update``: the epochs of gradient steps, on the trainer's thread count for ``p``."""
        s = self.settings
        set_threads(update_thread_count(s.torch_threads, self.max_threads, s.minibatch_size * p.batches_used))
        with matmul_precision(s.matmul_precision):
            return update(s, self.policy, self.optimizer, p, self.alpha_is, self.device)

    def step(self, minibatch: dict[str, Tensor], use_current: bool) -> None:
        """One gradient step on a gathered minibatch: ``discrl.training.update.step``, as ``update`` runs it,
        without the index draw, the gather and the diagnostics."""
        step(self.settings, self.policy, self.optimizer, minibatch, use_current, self.alpha_is, diagnose=False)


def fill(store: ReplayStore, batch: Batch, copies: int) -> None:
    """``copies`` references to one batch: all pass the inclusion rule, none costs memory."""
    for _ in range(copies):
        store.append(batch)


def sample(model: Trainer) -> Batch:
    """One batch of the trainer's sampling phase: ``discrl.training.rollout.collect`` with its policy, statistics
    and RNG.

    Starts ``model.rollout`` (as ``learn`` would) if it has none; ``model.close()`` closes it.
    """
    s = model.settings
    if model.rollout is None:
        model.rollout = Rollout.start(make_sampler(s.sampler, model.env_id, s.num_envs, s.env_kwargs), seed=s.seed)
    batch, _ = collect(model.rollout, model.policy.numpy_actor(), model.obs_norm, model.reward_scaler, model.np_rng,
                       s.n_steps, s.clip_actions, model.device)
    return batch


def sampled(env_id: str, copies: int, **overrides: Any) -> tuple[Trainer, Workload]:
    """A DISC trainer (seed 0, no evaluation, one thread unless overridden) with ``copies`` of one sampled batch."""
    settings = {"eval_interval": 0, "torch_threads": 1, **overrides}
    model = DISC(env_id, seed=0, **settings)
    fill(model.store, sample(model), copies)
    return model, Workload.of(model)


def synthetic(obs_dim: int, act_dim: int, copies: int, seed: int = 0) -> Workload:
    """DISC's defaults on a made-up task with ``copies`` of one batch of random data.

    For shapes that no environment has (the action-dimension sweep). Each stored step's behaviour
    mean is the policy's own, so rho = 1 and every copy passes the inclusion rule.
    """
    torch.manual_seed(seed)
    s = DISCSettings(seed=seed, torch_threads=1)
    policy = ActorCritic(obs_dim, act_dim, s.hidden_size, s.hidden_layers)
    obs_norm = ObservationNormalizer((obs_dim,), s.obs_clip, s.normalize_obs)
    obs_norm.update(np.random.default_rng(seed).standard_normal((1000, obs_dim)) * 3 + 1)
    n = s.n_steps
    raw = torch.randn(n, 1, obs_dim) * 3 + 1
    with torch.no_grad():
        mu_mean = policy.mean(obs_norm.normalize_torch(raw))
    batch = Batch(
        obs=raw, actions=mu_mean + torch.randn_like(mu_mean), rewards=torch.randn(n, 1),
        terminated=torch.rand(n, 1) < 1e-3, truncated=torch.zeros(n, 1, dtype=torch.bool), mu_mean=mu_mean,
        mu_log_std=policy.log_std.detach().expand(n, 1, act_dim).clone(),
        trunc_index=torch.empty(0, dtype=torch.long), trunc_obs=torch.empty(0, obs_dim), last_next_obs=raw[-1],
    )
    store = ReplayStore(s.replay_batches)
    fill(store, batch, copies)
    optimizer = adam(policy.parameters(), lr=s.lr, eps=s.adam_eps)
    reward_scaler = RewardScaler(s.num_envs, s.gamma, s.reward_clip, s.normalize_reward)
    return Workload(s, policy, optimizer, obs_norm, reward_scaler, store, torch.device("cpu"), s.alpha_is_init)


@contextmanager
def prepared(env_id: str, copies: int, **overrides: Any) -> Iterator[tuple[Workload, Prepared]]:
    """``sampled``'s workload and its first recomputation (the untimed warm-up); the trainer closed after."""
    model, w = sampled(env_id, copies, **overrides)
    try:
        yield w, w.prepare()
    finally:
        model.close()
        torch.set_num_threads(1)
