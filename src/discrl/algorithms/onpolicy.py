"""PPO, PPO-AMBER and DISC: what makes each algorithm.

The three are one trainer (SPEC section 1). An algorithm is its settings' defaults, and four
switches in those settings pick the math that differs:

| switch | PPO | PPO-AMBER | DISC |
|---|---|---|---|
| ``estimator``: advantages | GAE | GAE | GAE-V, eq. (7) |
| ``replay_batches``, ``inclusion``: old batches | none (L = 1) | eq. (4), joint ``rho_t`` | eq. (5), per ``rho_t,d`` |
| ``objective``: policy loss | joint clip, eq. (1) | joint clip, eq. (1) | dimension-wise clip, eq. (2) |
| ``penalty``: added loss | none | none | ``alpha_IS * J_IS``, alpha adapted by eq. (3) |

An ablation is a change of one switch (``--set estimator=gae``); a new variant is a settings
class with other defaults and, if it needs new math, a new choice in one of the functions below
(docs/architecture.md shows one). Each switch imports its math where it is used, so that the
registry (and with it ``discrl --help`` and ``discrl table``) loads without torch.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

from discrl.common.config import Estimator, Inclusion, Objective, Penalty, Settings

if TYPE_CHECKING:
    from torch import Tensor

__all__ = [
    "PPOSettings", "PPOAMBERSettings", "DISCSettings",
    "advantages", "inclusion_stat", "includes_batch", "trains_on_current", "policy_loss", "clips_per_dimension",
    "penalties", "penalty_name", "next_alpha", "adapt_alpha",
]


@dataclass
class PPOSettings(Settings):
    """PPO (Schulman et al., 2017) as the paper ran it: one batch, joint clip 0.2, GAE."""

    algo: ClassVar[str] = "ppo"
    label: ClassVar[str] = "PPO"
    trainer: ClassVar[str] = "discrl.training.trainer:PPO"


@dataclass
class PPOAMBERSettings(Settings):
    """PPO-AMBER (Han & Sung, 2017): PPO plus 64 stored batches chosen by eq. (4)."""

    replay_batches: int = 64
    inclusion: Inclusion = "joint"
    batch_eps: float = 0.1
    algo: ClassVar[str] = "ppo-amber"
    label: ClassVar[str] = "PPO-AMBER"
    trainer: ClassVar[str] = "discrl.training.trainer:PPOAMBER"


@dataclass
class DISCSettings(Settings):
    """DISC (Han & Sung, 2019): dimension-wise clip 0.4, GAE-V, eq. (5) reuse, adaptive IS loss."""

    replay_batches: int = 64
    clip_eps: float = 0.4
    batch_eps: float = 0.1
    inclusion: Inclusion = "dim"
    estimator: Estimator = "gae_v"
    objective: Objective = "dim_clip"
    penalty: Penalty = "is"
    algo: ClassVar[str] = "disc"
    label: ClassVar[str] = "DISC"
    trainer: ClassVar[str] = "discrl.training.trainer:DISC"


def advantages(
    s: Settings, rewards: Tensor, values: Tensor, next_values: Tensor, ends: Tensor, rho: Tensor
) -> tuple[Tensor, Tensor]:
    """``(advantages, value targets)``: GAE-V corrects the old batches' traces by ``min(1, rho_t)``."""
    from discrl.math.estimators import gae, gae_v

    if s.estimator == "gae_v":
        return gae_v(rewards, values, next_values, ends, rho, s.gamma, s.lam)
    return gae(rewards, values, next_values, ends, s.gamma, s.lam)


def inclusion_stat(s: Settings, log_ratio_per_dim: Tensor) -> Tensor:
    """The statistic an old batch must keep within ``batch_eps``: eq. (5) per dimension, or eq. (4) joint."""
    from discrl.math.objectives import dim_inclusion_stat, joint_inclusion_stat

    return dim_inclusion_stat(log_ratio_per_dim) if s.inclusion == "dim" else joint_inclusion_stat(log_ratio_per_dim)


def policy_loss(s: Settings, log_ratio_per_dim: Tensor, adv: Tensor) -> Tensor:
    """Eq. (2), dimension-wise clipping (from log-ratios), or eq. (1) on the joint ratio."""
    from discrl.math.objectives import disc_policy_loss_from_log, ppo_policy_loss

    if clips_per_dimension(s):
        return disc_policy_loss_from_log(log_ratio_per_dim, adv, s.clip_eps, s.self_normalize)
    return ppo_policy_loss(log_ratio_per_dim.sum(dim=-1).exp(), adv, s.clip_eps)


def penalties(
    s: Settings, on_log_ratio: Tensor, on_mean: Tensor, log_std: Tensor, mu_mean: Tensor, mu_log_std: Tensor,
    diagnose: bool, zero: Tensor | None = None,
) -> tuple[Tensor, Tensor, Tensor]:
    """``(penalty, J_IS, J_KL)`` on the on-policy samples; the one that is not the penalty only if ``diagnose``.

    ``penalty`` is ``J_IS`` (DISC), ``J_KL`` (the ablation of Fig. 6c) or zero; whichever term is not
    needed stays a zero (``zero``, if given, saves making one per step), so a step pays only for what it uses.
    """
    from discrl.math.objectives import is_loss, kl_loss

    zero = on_log_ratio.new_zeros(()) if zero is None else zero
    j_is = is_loss(on_log_ratio) if s.penalty == "is" or diagnose else zero
    j_kl = kl_loss(on_mean, log_std.expand_as(on_mean), mu_mean, mu_log_std) if s.penalty == "kl" or diagnose else zero
    return {"is": j_is, "kl": j_kl, "none": zero}[s.penalty], j_is, j_kl


def includes_batch(s: Settings, log_ratio_per_dim: Tensor) -> bool:
    """Whether a stored batch joins the update: its ``inclusion_stat`` within ``batch_eps`` (eq. (4) or (5));
    ``batch_eps = 0`` includes none."""
    return s.batch_eps > 0 and float(inclusion_stat(s, log_ratio_per_dim)) <= s.batch_eps


def trains_on_current(s: Settings, included: list[bool]) -> bool:
    """Whether the current batch (``included[-1]``; the older ones before it) trains the policy and value:
    always with ``always_use_current``, else only if it passed the rule too, or no old batch did."""
    return s.always_use_current or included[-1] or not any(included[:-1])


def clips_per_dimension(s: Settings) -> bool:
    """Whether the policy loss clips each dimension's ratio (eq. (2)) rather than the joint one (eq. (1))."""
    return s.objective == "dim_clip"


def penalty_name(s: Settings) -> str | None:
    """The added loss's name (``"is"``: J_IS, ``"kl"``: J_KL), ``None`` for an algorithm without one."""
    return None if s.penalty == "none" else s.penalty


def next_alpha(s: Settings, alpha: float, j_penalty: float) -> float:
    """alpha after an update whose penalty averaged ``j_penalty``: eq. (3), or as it was without a penalty."""
    if penalty_name(s) is None:
        return alpha
    return adapt_alpha(alpha, j_penalty, s.j_targ, s.alpha_is_min, s.alpha_is_max)


def adapt_alpha(alpha: float, j_mean: float, j_targ: float, low: float, high: float) -> float:
    """Eq. (3): double above ``1.5 * J_targ``, halve below ``J_targ / 1.5``, clamp to ``[low, high]``."""
    if j_mean > 1.5 * j_targ:
        alpha *= 2.0
    elif j_mean < j_targ / 1.5:
        alpha /= 2.0
    return float(min(max(alpha, low), high))
