"""Shared fixtures: tiny settings that make a training iteration take milliseconds."""

from __future__ import annotations

import pytest
import torch

torch.set_num_threads(1)

# A few iterations of any algorithm in well under a second on Pendulum-v1.
TINY = dict(
    n_steps=64,
    epochs=2,
    grad_steps=4,
    minibatch_size=16,
    eval_episodes=2,
    eval_max_steps=400,  # Pendulum's 200-step episodes whole
    checkpoint_interval=2,
    eval_async=False,  # test_trainer.py checks the background evaluator against this
)


@pytest.fixture
def tiny() -> dict:
    return dict(TINY)
