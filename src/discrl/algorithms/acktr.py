"""ACKTR's settings (Wu et al., 2017), continuous control: the OpenAI Baselines MuJoCo values as defaults.

From ``baselines/acktr/run_mujoco.py``, ``acktr_cont.py``, ``policies.py`` and ``value_functions.py``:
a batch of 2,500 steps, gamma 0.99, lambda 0.97, a 64-64 tanh Gaussian policy with a
state-independent log std, a 64-64 ELU value network; the policy's K-FAC at step size 0.03 (adapted
towards a KL of 0.002), trust region 0.01, damping 0.01, factors' decay 0.99, momentum 0.9, an
eigendecomposition every 2 steps, 1 cold step; the value network's at 0.001, trust region 0.3,
damping 0.1, decay 0.95, 50 cold steps, 25 updates per batch; weight decay 3e-4 on the weights.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from discrl.algorithms.native import NativeSettings
from discrl.common.config import AT_LEAST_1, POSITIVE, UNIT, setting

__all__ = ["ACKTRSettings"]

_OPEN_UNIT = (0.0, 1.0, True, False)


@dataclass
class ACKTRSettings(NativeSettings):
    """ACKTR: K-FAC natural gradients with a trust region, for the Gaussian policy and the value network."""

    n_steps: int = setting(2500, "environment steps per batch: one update and one metrics row",
                           range=(2, None, True, True))
    gamma: float = setting(0.99, "the discount", range=UNIT)
    lam: float = setting(0.97, "GAE's trace decay", range=UNIT)
    hidden_size: int = setting(64, "units per hidden layer of both networks", range=AT_LEAST_1)
    pi_lr: float = setting(0.03, "the policy's initial step size, then adapted towards desired_kl", range=POSITIVE)
    desired_kl: float = setting(0.002, "the step size is divided by 1.5 above 2x this KL, multiplied below 1/2x",
                                range=POSITIVE)
    pi_kl_clip: float = setting(0.01, "the policy's trust region: the quadratic KL of a step at most this",
                                range=POSITIVE)
    pi_damping: float = setting(0.01, "the damping added to the policy's Kronecker-factored Fisher",
                                range=POSITIVE)
    pi_stats_decay: float = setting(0.99, "decay of the policy's running Kronecker factors", range=_OPEN_UNIT)
    pi_cold_iter: int = setting(1, "the policy's first steps taken as plain momentum SGD", range=(0, None, True, True))
    vf_lr: float = setting(0.001, "the value network's step size", range=POSITIVE)
    vf_kl_clip: float = setting(0.3, "the value network's trust region", range=POSITIVE)
    vf_damping: float = setting(0.1, "the damping added to the value network's Fisher", range=POSITIVE)
    vf_stats_decay: float = setting(0.95, "decay of the value network's running Kronecker factors",
                                    range=_OPEN_UNIT)
    vf_cold_iter: int = setting(50, "the value network's first steps taken as plain momentum SGD",
                                range=(0, None, True, True))
    vf_iters: int = setting(25, "value-network updates per batch (full batch each)", range=AT_LEAST_1)
    momentum: float = setting(0.9, "momentum of both K-FAC optimisers", range=_OPEN_UNIT)
    inverse_every: int = setting(2, "steps between eigendecompositions of the running factors", range=AT_LEAST_1)
    weight_decay: float = setting(3e-4, "L2 weight decay: in the value loss, and added to both dampings",
                                  range=(0.0, None, True, True))
    obs_clip: float = setting(10.0, "normalised observations clipped to +-obs_clip", range=POSITIVE)

    algo: ClassVar[str] = "acktr"
    label: ClassVar[str] = "ACKTR (discrl)"
    paper_column: ClassVar[str] = "ACKTR"
    trainer: ClassVar[str] = "discrl.peers.acktr:ACKTR"
