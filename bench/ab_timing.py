"""The timing script that ``bench.ab`` runs for each revision: steps/s of ``learn`` through the public API.

    PYTHONPATH=TREE/src python -m bench.ab_timing ALGO ENV ITERATIONS

prints one JSON line: ``steps_per_s``, ``wall_s``, ``timesteps`` and the file that discrl was imported
from, so that ``bench.ab`` can check that it timed the revision it meant. It uses only what every
revision has (the trainer classes, ``learn(..., reset_num_timesteps=False)``, the ``n_steps`` and
``num_envs`` settings) and nothing else of bench/, because the revision's own code is what runs.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any


def measure(algo: str, env_id: str, iterations: int) -> dict[str, Any]:
    """``learn`` for ``iterations`` iterations after an untimed warm-up iteration, one torch thread, no evaluation."""
    import torch

    import discrl
    from discrl import DISC, PPO, PPOAMBER

    torch.set_num_threads(1)
    cls = {"disc": DISC, "ppo": PPO, "ppo-amber": PPOAMBER}[algo]
    model = cls(env_id, seed=0, torch_threads=1, eval_interval=0)
    try:
        per_iteration = model.settings.n_steps * model.settings.num_envs
        model.learn(per_iteration)  # warm-up: the environments and a first iteration
        t0 = time.perf_counter()
        model.learn(iterations * per_iteration, reset_num_timesteps=False)
        wall = time.perf_counter() - t0
    finally:
        model.close()
    timesteps = iterations * per_iteration
    return {"steps_per_s": timesteps / wall, "wall_s": wall, "timesteps": timesteps, "discrl": discrl.__file__}


def main(argv: list[str] | None = None) -> int:
    algo, env_id, iterations = sys.argv[1:] if argv is None else argv
    print(json.dumps(measure(algo, env_id, int(iterations))), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
