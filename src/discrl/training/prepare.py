"""Phase 3: the recomputation over the whole store, once per iteration (SPEC section 3, step 3).

With today's parameters and today's normalisation statistics (the reference's choice, so rho is
slightly off 1 even for the fresh batch): V for every stored step, the per-dimension IS ratios
rho_t,d, the bootstrap values, the advantages and value targets over the store as one
time-ordered trajectory per environment column, and which old batches pass the inclusion rule.
The results go into one packed table (``PackedColumns``) from which the update gathers a
minibatch with a single ``index_select``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from discrl.algorithms import advantages, includes_batch, trains_on_current
from discrl.common.config import Settings
from discrl.common.precision import networks, to_float32
from discrl.math.normalization import ObservationNormalizer, RewardScaler
from discrl.math.objectives import dim_inclusion_stat, gaussian_log_prob_per_dim
from discrl.math.policy import ActorCritic
from discrl.math.replay import PackedColumns, ReplayStore

__all__ = ["Prepared", "prepare", "recompute", "bootstrap_values", "select_batches", "explained_variance"]

AGES_REPORTED = 4  # eq. (5)'s statistic is logged for the current batch and the three before it (Fig. 7b)


@dataclass
class Prepared:
    """Step 3's results over the flattened store ``[T*E]`` (current batch last)."""

    # per sample [T*E]: normalised obs, actions, per-dimension log mu(a|s), mu's mean and
    # log-std, V_old, advantages, value targets and c = min(1, rho_t) at the iteration's start
    samples: PackedColumns
    current: tuple[int, int]  # flat index range of the current batch
    old_pool: Tensor  # flat indices of the included old batches
    use_current: bool
    batches_used: int
    rho_dev_dim_by_age: list[float]  # eq. (5)'s statistic of the newest 4 batches (0 = current), before the update
    explained_variance: float
    stored_batches: int
    batch_rows: int  # rows per stored batch (all equal): batch i holds rows [i * batch_rows, (i + 1) * batch_rows)


def recompute(
    store: ReplayStore, policy: ActorCritic, obs_norm: ObservationNormalizer, device: torch.device,
    memory: Tensor | None = None, precision: str = "fp32",
) -> tuple[PackedColumns, Tensor, np.ndarray]:
    """The samples table with obs, actions, mu, log mu(a|s) and V filled in; ``log rho_t,d``; batch offsets.

    One batch at a time, so that its rows stay in cache from the copy to the forward passes. The
    table reuses ``memory`` (a previous table's) when it fits; ``precision`` is the networks' (``Settings``).
    """
    d = store.current.actions.shape[-1]
    obs_dim = store.current.obs.shape[-1]
    offsets = np.cumsum([0] + [b.n_steps * b.num_envs for b in store])  # each stored batch's flat rows
    rows = int(offsets[-1])
    widths = {"obs": obs_dim, "actions": d, "behaviour_logp": d, "mu_mean": d, "mu_log_std": d, "values": 0,
              "advantages": 0, "targets": 0, "trace_c": 0}
    samples = PackedColumns(rows, widths, device, memory=memory)
    obs, actions, values = samples.column("obs"), samples.column("actions"), samples.column("values")
    mu_mean, mu_log_std = samples.column("mu_mean"), samples.column("mu_log_std")
    behaviour_logp = samples.column("behaviour_logp")
    log_rho_dim = torch.empty(rows, d, device=device)
    for i, b in enumerate(store):
        r = slice(int(offsets[i]), int(offsets[i + 1]))
        obs_norm.normalize_into(b.obs.flatten(0, 1), obs[r])  # today's statistics
        for name, column in (("actions", actions), ("mu_mean", mu_mean), ("mu_log_std", mu_log_std)):
            column[r] = getattr(b, name).flatten(0, 1)
        behaviour_logp[r] = gaussian_log_prob_per_dim(actions[r], mu_mean[r], mu_log_std[r])
        with networks(precision, device):
            mean, value = policy.mean(obs[r]), policy.value(obs[r])
        log_rho_dim[r] = gaussian_log_prob_per_dim(actions[r], to_float32(mean), policy.log_std) - behaviour_logp[r]
        values[r] = to_float32(value)
    return samples, log_rho_dim, offsets


def bootstrap_values(
    store: ReplayStore, policy: ActorCritic, obs_norm: ObservationNormalizer, values: Tensor, terminated: Tensor,
    truncated: Tensor, timeout_as_terminal: bool, precision: str = "fp32",
) -> Tensor:
    """``V(s_t+1)`` for every stored step ``[T*E]``: 0 after a termination; after a truncation V of the
    final observation, or 0 with ``timeout_as_terminal`` (the reference)."""
    def value(raw_obs: Tensor) -> Tensor:  # V of raw observations, float32 whatever the networks' precision
        obs = obs_norm.normalize_torch(raw_obs)
        with networks(precision, obs.device):
            out = policy.value(obs)
        return to_float32(out)

    last_value = value(store.current.last_next_obs)
    next_values = torch.cat([values[len(last_value):], last_value])
    if timeout_as_terminal:
        return next_values.masked_fill(terminated | truncated, 0.0)
    next_values = next_values.masked_fill(terminated, 0.0)
    trunc_index, trunc_obs = store.truncations()
    if len(trunc_index):
        next_values[trunc_index] = value(trunc_obs)
    return next_values


def select_batches(s: Settings, log_rho_dim: Tensor, offsets: np.ndarray) -> tuple[list[bool], list[float]]:
    """Which stored batches pass the inclusion rule (oldest first), and eq. (5)'s statistic + 1 by age.

    ``batch_eps = 0`` includes no old batch. The ages are 0 (current) to 3, NaN where the store is shorter.
    """
    stored = len(offsets) - 1
    included, dev_by_age = [], []
    for i in range(stored):
        chunk = log_rho_dim[offsets[i] : offsets[i + 1]]
        if stored - 1 - i < AGES_REPORTED:
            dev_by_age.append(float(dim_inclusion_stat(chunk)) + 1.0)
        included.append(includes_batch(s, chunk))
    dev_by_age = dev_by_age[::-1] + [math.nan] * (AGES_REPORTED - len(dev_by_age))
    return included, dev_by_age


def explained_variance(values: Tensor, targets: Tensor) -> float:
    """``1 - var(R - V) / var(R)`` (NaN when the targets do not vary)."""
    var_t = torch.var(targets)
    return float(1.0 - torch.var(targets - values) / var_t) if var_t > 0 else math.nan


@torch.no_grad()
def prepare(
    s: Settings, store: ReplayStore, policy: ActorCritic, obs_norm: ObservationNormalizer,
    reward_scaler: RewardScaler, device: torch.device, memory: Tensor | None = None,
) -> Prepared:
    """Values, IS weights, advantages and batch inclusion over the whole store.

    The samples table lives in ``memory`` when it fits, so a result is valid until the next call with it.
    """
    e = s.num_envs
    samples, log_rho_dim, offsets = recompute(store, policy, obs_norm, device, memory, s.precision)
    values = samples.column("values")
    rho = torch.exp(log_rho_dim.sum(-1))
    terminated, truncated = store.cat("terminated").reshape(-1), store.cat("truncated").reshape(-1)
    next_values = bootstrap_values(store, policy, obs_norm, values, terminated, truncated, s.timeout_as_terminal,
                                   s.precision)
    ends = terminated | truncated
    rewards = reward_scaler.scale_torch(store.cat("rewards").reshape(-1))

    def column(x: Tensor) -> Tensor:  # [T*E] -> [T, E]: the estimators run per environment
        return x.reshape(-1, e)

    adv, targets = advantages(s, column(rewards), column(values), column(next_values), column(ends), column(rho))
    included, dev_by_age = select_batches(s, log_rho_dim, offsets)
    current = (int(offsets[-2]), int(offsets[-1]))
    use_current = trains_on_current(s, included)
    old = [torch.arange(offsets[i], offsets[i + 1], device=device) for i in range(len(store) - 1) if included[i]]
    old_pool = torch.cat(old) if old else torch.empty(0, dtype=torch.long, device=device)

    assert int(offsets[-1]) == len(store) * int(offsets[1]), "stored batches differ in size"
    cur = slice(*current)
    explained = explained_variance(values[cur], targets.reshape(-1)[cur])
    samples.column("advantages").copy_(adv.reshape(-1))
    samples.column("targets").copy_(targets.reshape(-1))
    samples.column("trace_c").copy_(torch.clamp(rho, max=1.0))
    return Prepared(
        samples=samples,
        current=current,
        old_pool=old_pool,
        use_current=use_current,
        batches_used=len(old) + int(use_current),
        rho_dev_dim_by_age=dev_by_age,
        explained_variance=explained,
        stored_batches=len(store),
        batch_rows=int(offsets[1]),
    )
