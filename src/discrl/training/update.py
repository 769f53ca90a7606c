"""Steps 4-6 of the iteration (SPEC section 3): the epochs of minibatch gradient steps and their diagnostics.

``update`` runs ``epochs x grad_steps`` Adam steps on minibatches drawn from the prepared table;
``loss`` is one step's loss, returned with the terms it is made of (``LossTerms``), as TorchRL's losses do;
``UpdateDiagnostics`` adds those terms up into SPEC section 6's row entries.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from discrl.algorithms import clips_per_dimension, penalties, penalty_name, policy_loss
from discrl.common.config import Settings
from discrl.common.precision import networks, to_float32
from discrl.math.objectives import (
    clipped_dim_fraction,
    clipped_value_loss,
    gaussian_log_prob_per_dim,
    vanishing_fraction,
)
from discrl.math.policy import ActorCritic
from discrl.training.prepare import AGES_REPORTED, Prepared

__all__ = [
    "adam", "learning_rate", "normalize_advantages", "minibatch_indices", "LossTerms", "loss", "step",
    "UpdateDiagnostics", "update",
]


def adam(params: Any, lr: float, eps: float) -> torch.optim.Adam:
    """One Adam over both networks; the fused kernel where this torch has it (the same update, fewer ops)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, eps=eps, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, eps=eps)


def learning_rate(iteration: int, total_iterations: int, lr: float, lr_min: float) -> float:
    """``lr_k = max(lr_min, lr * (1 - k / K))`` with ``k`` counted from 0."""
    frac = 1.0 - iteration / max(total_iterations, 1)
    return max(lr_min, lr * frac)


def normalize_advantages(adv: Tensor, c: Tensor) -> Tensor:
    """SPEC step 5: ``(A - sum(c A) / sum(c)) / (std(c A) + 1e-8)``, ``c = min(1, rho)``; plain with rho = 1."""
    return (adv - (c * adv).sum() / c.sum()) / ((c * adv).std(correction=0) + 1e-8)


def minibatch_indices(s: Settings, p: Prepared, device: torch.device) -> list[Tensor]:
    """One epoch of minibatch rows: ``minibatch_size`` on-policy samples first, then as many per included old batch.

    Both drawn with replacement (the reference), the old ones uniformly from all included batches
    pooled; ``minibatch_sampling="shuffle"`` splits a permutation of the current batch instead.
    """
    lo, hi = p.current
    if s.minibatch_sampling == "shuffle":
        perm = torch.randperm(hi - lo, device=device) + lo
        return list(perm.chunk(s.grad_steps))
    n_old = s.minibatch_size * (p.batches_used - int(p.use_current))
    out = []
    for _ in range(s.grad_steps):
        on = torch.randint(lo, hi, (s.minibatch_size,), device=device)
        if n_old:
            old = p.old_pool[torch.randint(0, len(p.old_pool), (n_old,), device=device)]
            on = torch.cat([on, old])
        out.append(on)
    return out


@dataclass(frozen=True)
class LossTerms:
    """One gradient step's loss and what it is made of, as TorchRL's losses return their terms."""

    total: Tensor  # policy + alpha_IS * penalty + vf_coef * value: what the step minimises
    policy: Tensor  # eq. (2), dimension-wise clipping, or eq. (1), joint
    value: Tensor  # the clipped value loss
    penalty: Tensor  # the term alpha_IS multiplies: J_IS (DISC), J_KL (Fig. 6c's ablation) or zero
    j_is: Tensor  # J_IS on the on-policy rows (zero unless it is the penalty or the step is diagnosed)
    j_kl: Tensor  # J_KL likewise
    # what the diagnostics read (SPEC section 6)
    log_ratio_dim: Tensor  # log pi/mu per row and dimension
    advantages: Tensor  # step 5's normalised advantages
    on_log_ratio: Tensor  # the joint log-ratio of the on-policy rows


def loss(
    s: Settings, policy: ActorCritic, mb: dict[str, Tensor], use_current: bool, alpha_is: float, diagnose: bool,
    zero: Tensor | None = None,
) -> LossTerms:
    """Step 6 on one minibatch: policy loss + alpha_IS * penalty + vf_coef * value loss, with its terms.

    The first ``minibatch_size`` rows are on-policy: they feed the penalty, and the policy and
    value losses unless the current batch failed the inclusion rule (``always_use_current=False``).
    ``diagnose`` also computes the term that is not the penalty (J_IS or J_KL), for the row.
    """
    n_on = min(s.minibatch_size, len(mb["obs"]))
    first = 0 if use_current else n_on
    adv = normalize_advantages(mb["advantages"], mb["trace_c"])  # step 5
    with networks(s.precision, mb["obs"].device):  # bf16: the networks (and their backward) only
        mean, values = policy.mean(mb["obs"]), policy.value(mb["obs"][first:])
    mean, values = to_float32(mean), to_float32(values)  # what decides clipping and the penalty: float32
    log_ratio_dim = gaussian_log_prob_per_dim(mb["actions"], mean, policy.log_std) - mb["behaviour_logp"]
    policy_term = policy_loss(s, log_ratio_dim[first:], adv[first:])
    on_mean, on_log_ratio = mean[:n_on], log_ratio_dim[:n_on].sum(-1)
    penalty, j_is, j_kl = penalties(
        s, on_log_ratio, on_mean, policy.log_std, mb["mu_mean"][:n_on], mb["mu_log_std"][:n_on], diagnose, zero
    )
    value_loss = clipped_value_loss(values, mb["values"][first:], mb["targets"][first:], s.clip_eps)
    total = policy_term + alpha_is * penalty + s.vf_coef * value_loss
    return LossTerms(total, policy_term, value_loss, penalty, j_is, j_kl, log_ratio_dim, adv, on_log_ratio)


SUMMED = {"policy_loss": "policy", "value_loss": "value", "j_penalty": "penalty"}  # row entry: LossTerms field
LAST_EPOCH = ("rho_dev", "rho_dev_dim", "vanish_frac", "clip_dim_frac", "kl", "j_is", "j_kl")


class UpdateDiagnostics:
    """Sums on the device (no sync per step): losses and J-bar over every step, SPEC section 6 over the last epoch."""

    def __init__(self, device: torch.device) -> None:
        zero = torch.zeros((), device=device)
        self.sums = {k: zero.clone() for k in SUMMED}
        self.last = {k: zero.clone() for k in LAST_EPOCH}
        # per stored batch age (Fig. 7b), 0 = current; ages past the reported ones share one unreported bin
        self.age_sum = torch.zeros(AGES_REPORTED + 1, device=device)
        self.age_count = torch.zeros(AGES_REPORTED + 1, device=device)
        self.steps = self.last_steps = 0

    def add(self, terms: LossTerms) -> None:  # detached operands: nothing to record, no no_grad needed
        self.steps += 1
        for k, name in SUMMED.items():  # j_penalty: J-bar of eq. (3), over all steps
            self.sums[k] += getattr(terms, name).detach()

    @torch.no_grad()
    def add_last_epoch(self, s: Settings, terms: LossTerms, rows: Tensor, p: Prepared) -> None:
        """Fig. 1, 2 and 7b's quantities of one last-epoch step; ``rows`` are its minibatch's table rows."""
        self.last_steps += 1
        last = self.last
        last["j_is"] += terms.j_is.detach()
        last["j_kl"] += terms.j_kl.detach()
        adv, on_log_ratio = terms.advantages, terms.on_log_ratio.detach()
        ratio_dim = torch.exp(terms.log_ratio_dim.detach())
        ratio = ratio_dim.prod(dim=-1)
        last["rho_dev"] += (ratio - 1).abs().mean() + 1
        dev_dim = (ratio_dim - 1).abs()
        last["rho_dev_dim"] += dev_dim.mean() + 1
        age = (p.stored_batches - 1 - rows // p.batch_rows).clamp(max=AGES_REPORTED)  # a bin per age, no mask
        self.age_sum.index_add_(0, age, dev_dim.mean(-1))
        self.age_count.index_add_(0, age, torch.ones_like(rows, dtype=self.age_count.dtype))
        dim_wise = clips_per_dimension(s)
        last["vanish_frac"] += vanishing_fraction(ratio_dim, adv, s.clip_eps, dim_wise)
        last["clip_dim_frac"] += clipped_dim_fraction(ratio_dim, adv, s.clip_eps)
        last["kl"] += (torch.expm1(on_log_ratio) - on_log_ratio).mean()  # KL(mu || pi) from the on-policy log-ratios

    def summary(self, s: Settings, log_std: Tensor) -> dict[str, float]:
        """The row's entries (one device sync): last-epoch means, per-age deviations, all-step means, entropy."""
        out = {k: float(v) / max(self.last_steps, 1) for k, v in self.last.items()}
        ages = zip(self.age_sum.tolist()[:AGES_REPORTED], self.age_count.tolist()[:AGES_REPORTED])
        for k, (total, count) in enumerate(ages):
            out[f"rho_dev_dim_age{k}_update"] = total / count + 1 if count else math.nan  # NaN: no such batch used
        out.update({k: float(v) / self.steps for k, v in self.sums.items()})
        if (name := penalty_name(s)) is not None:  # the penalty's J over all steps: the J-bar that eq. (3) adapts to
            out[f"j_{name}"] = out["j_penalty"]
        out["entropy"] = float((log_std.detach() + 0.5 * math.log(2 * math.pi * math.e)).sum())
        return out


def step(
    s: Settings, policy: ActorCritic, optimizer: torch.optim.Optimizer, mb: dict[str, Tensor], use_current: bool,
    alpha_is: float, diagnose: bool, zero: Tensor | None = None,
) -> LossTerms:
    """One Adam step on a gathered minibatch (with ``max_grad_norm`` clipping if set); the loss's terms."""
    terms = loss(s, policy, mb, use_current, alpha_is, diagnose, zero)
    optimizer.zero_grad(set_to_none=True)
    terms.total.backward()
    if s.max_grad_norm > 0:
        torch.nn.utils.clip_grad_norm_(policy.parameters(), s.max_grad_norm)
    optimizer.step()
    return terms


def update(
    s: Settings, policy: ActorCritic, optimizer: torch.optim.Optimizer, p: Prepared, alpha_is: float,
    device: torch.device, before_step: Callable[[], None] | None = None,
) -> dict[str, float]:
    """``epochs x grad_steps`` Adam steps on minibatches of ``p``; the row's losses and diagnostics.

    ``before_step`` runs before each step (the trainer's thread policy while an evaluator works).
    """
    diagnostics = UpdateDiagnostics(device)
    zero = torch.zeros((), device=device)
    for epoch in range(s.epochs):
        last_epoch = epoch == s.epochs - 1  # SPEC section 6: diagnostics over the last epoch
        for rows in minibatch_indices(s, p, device):
            if before_step is not None:
                before_step()
            terms = step(s, policy, optimizer, p.samples.gather(rows), p.use_current, alpha_is, last_epoch, zero)
            diagnostics.add(terms)
            if last_epoch:
                diagnostics.add_last_epoch(s, terms, rows, p)
    return diagnostics.summary(s, policy.log_std)
