"""A task that fails by itself: Hopper-v5 whose ``step`` raises after a number of steps.

``--env faulty_env:FaultyHopper-v0`` (with this folder on ``PYTHONPATH``) registers it on import,
as a user's own package registers its tasks. The failure is the run's, not the sweep's checks'.
"""

from __future__ import annotations

import gymnasium as gym

FAIL_AFTER = 300


class _FailingStep(gym.Wrapper):
    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps = 0

    def step(self, action):  # noqa: ANN001, ANN201 - gymnasium's signature
        self.steps += 1
        if self.steps > FAIL_AFTER:
            raise RuntimeError(f"the simulator broke after {FAIL_AFTER} steps (a test's fault)")
        return self.env.step(action)


def _make(**kwargs: object) -> gym.Env:
    return _FailingStep(gym.make("Hopper-v5", **kwargs))


if "FaultyHopper-v0" not in gym.registry:
    gym.register("FaultyHopper-v0", entry_point=_make)
