"""Shared fixtures: tiny settings that make a training iteration take milliseconds."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Iterator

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


@pytest.fixture
def start_with_ctrl_c() -> Iterator[None]:
    """Children started in the test get SIGINT's default, as from a terminal, also when the suite itself runs
    with SIGINT ignored (``make test &`` in a script, nohup): an ignored signal is inherited through exec,
    and discrl leaves an ignored SIGINT ignored (signals.SignalScope)."""
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        yield
        return
    signal.signal(signal.SIGINT, signal.default_int_handler)  # a handler is reset to the default by exec
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen]]:
    """Popen objects the test appends: killed at its end if still running, so a failed test leaves none behind."""
    started: list[subprocess.Popen] = []
    yield started
    for proc in started:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
