"""Which packing a checkpoint gets (``discrl pack``, experiments/collect.py): what is left out, and how
a resume on another machine gets it back.

- DISC, PPO and PPO-AMBER: the replay store's batches, sampled again (``training.resample``).
- An off-policy SB3 peer (SAC, TD3, DDPG): the replay buffer's rows, rebuilt by stepping the
  environments again with the logged actions (``peers.sb3_replay``).
- SQL: its replay's rows but the actions, rebuilt the same way (``peers.sql.pack_replay``).
- An on-policy peer (SB3's PPO and TRPO, ACKTR), and Trust-PCL (its replay of 5,000 sub-episodes of
  10 steps is 2.4 MB on Hopper-v5): nothing; the checkpoint is small as it is.
"""

from __future__ import annotations

from typing import Any

from discrl.algorithms.sb3 import PEERS
from discrl.peers.sb3_replay import pack_buffer
from discrl.peers.sql import pack_sql_checkpoint
from discrl.training.resample import PackError, pack

__all__ = ["pack_checkpoint", "SMALL_AS_IT_IS"]

SMALL_AS_IT_IS = ("acktr", "trust-pcl")  # native peers whose checkpoint is copied whole


def pack_checkpoint(state: dict[str, Any]) -> dict[str, Any]:
    """``state`` packed by its algorithm's rule; ``PackError`` says why one cannot be."""
    algo = state.get("algo")
    if algo in PEERS:
        if not PEERS[algo].off_policy:
            return state
        if state.get("replay_buffer") is None:
            raise PackError("it holds no replay buffer (a peer's latest.pt has one, its final.pt not)")
        return {**state, "replay_buffer": pack_buffer(state["replay_buffer"])}
    if algo == "sql":
        return pack_sql_checkpoint(state)
    if algo in SMALL_AS_IT_IS:
        return state
    return pack(state)
