"""Trust-PCL's settings (Nachum et al., 2018), off-policy continuous control: the authors' MuJoCo values.

From the Trust-PCL command of ``tensorflow/models`` ``research/pcl_rl/README.md`` (``--objective=pcl``
with ``--update_eps_lambda``): one environment, a training step every 10 environment steps on 64
sub-episodes of up to 10 steps drawn from a FIFO replay of 5,000, rollout 1, gamma 0.995, no entropy
bonus (tau 0), the relative-entropy coefficient chosen for a divergence of 0.001 per step towards a
copy of the policy lagged by 0.99, advantages clipped at 1, critic weight 1, Adam at 1e-4 (epsilon
2e-4) with the gradient's norm clipped at 40, 256-unit networks with 2 hidden layers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from discrl.algorithms.native import NativeSettings
from discrl.common.config import AT_LEAST_0, AT_LEAST_1, POSITIVE, UNIT, SettingsError, setting

__all__ = ["TrustPCLSettings"]


@dataclass
class TrustPCLSettings(NativeSettings):
    """Trust-PCL: multi-step path consistency with relative entropy to a lagged policy, from a replay."""

    gamma: float = setting(0.995, "the discount", "gamma", UNIT)
    rollout: int = setting(1, "steps of each path consistency", "d", AT_LEAST_1)
    tau: float = setting(0.0, "the entropy regulariser's weight", "tau", AT_LEAST_0)
    max_divergence: float = setting(0.001, "the divergence per step from the lagged policy that the "
                                           "relative-entropy weight is chosen for", "epsilon", POSITIVE)
    lambda_init: float = setting(0.0, "the relative-entropy weight at the start", "lambda", AT_LEAST_0)
    lambda_episodes: int = setting(20, "the latest episodes whose returns choose the relative-entropy weight",
                                   range=AT_LEAST_1)
    target_lag: float = setting(0.99, "the lagged networks: theta_bar <- lag theta_bar + (1 - lag) theta, "
                                      "every training step", range=(0.0, 1.0, True, False))
    train_every: int = setting(10, "environment steps between training steps; a sub-episode's most steps",
                               range=AT_LEAST_1)
    replay_size: int = setting(5000, "sub-episodes the FIFO replay holds", range=AT_LEAST_1)
    replay_batch: int = setting(64, "sub-episodes per training step", range=AT_LEAST_1)
    lr: float = setting(1e-4, "Adam's learning rate", range=POSITIVE)
    adam_eps: float = setting(2e-4, "Adam's epsilon", range=POSITIVE)
    clip_norm: float = setting(40.0, "the gradient's global norm is clipped to this; 0: no clipping",
                               range=AT_LEAST_0)
    clip_adv: float = setting(1.0, "the path consistency is clipped to +-clip_adv where it weights the "
                                   "gradient; 0: no clipping", range=AT_LEAST_0)
    critic_weight: float = setting(1.0, "the value's weight in the loss", range=AT_LEAST_0)
    hidden_size: int = setting(256, "units per hidden layer of the policy and the value network",
                               range=AT_LEAST_1)
    hidden_layers: int = setting(2, "hidden tanh layers of each network", range=AT_LEAST_1)
    normalize_obs: bool = setting(False, "standardise observations by running statistics (the authors' "
                                         "code does not)")
    obs_clip: float = setting(10.0, "standardised observations clipped to +-obs_clip", range=POSITIVE)

    algo: ClassVar[str] = "trust-pcl"
    label: ClassVar[str] = "Trust-PCL (discrl)"
    paper_column: ClassVar[str] = "Trust-PCL"
    off_policy: ClassVar[bool] = True
    trainer: ClassVar[str] = "discrl.peers.trust_pcl:TrustPCL"

    def check(self) -> None:
        if self.replay_batch > self.replay_size:
            raise SettingsError(f"replay_batch: must not exceed replay_size ({self.replay_size}); got "
                                f"{self.replay_batch}")
