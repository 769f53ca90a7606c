"""End to end: DISC and PPO learn InvertedPendulum-v5 (max return 1000) within a small budget."""

from __future__ import annotations

import pytest

from discrl import DISC, PPO

BUDGET = 30_720  # 30 iterations of 1,024 steps
THRESHOLD = 900.0


@pytest.mark.slow
@pytest.mark.parametrize("cls", [DISC, PPO])
def test_learns_inverted_pendulum(cls) -> None:
    returns: list[float] = []
    model = cls("InvertedPendulum-v5", seed=0, n_steps=1024, eval_episodes=5)
    model.learn(BUDGET, callback=lambda m, row: returns.append(row["eval_return"]))
    assert len(returns) == 30
    assert returns[0] < 200  # it starts out failing
    assert max(returns) >= THRESHOLD, returns
