"""The Stable-Baselines3 peers (SAC, TD3, DDPG, PPO, TRPO) trained with SB3's own ``learn`` under discrl's
protocol, run folder and checkpoints: ``PeerTrainer`` (``trainer``) and its data-only model state (``sb3_state``)."""

from discrl.peers.trainer import PeerTrainer

__all__ = ["PeerTrainer"]
