"""``discrl train`` with a fault injected: the process kills itself at a chosen point of the run.

    python tests/data/fault_runner.py PHASE COUNT -- TRAIN_ARGS...

PHASE is where the COUNT-th call of a part of the iteration ends the process with SIGKILL (or,
for ``term``, sends it SIGTERM, the graceful stop): ``sample`` (an environment step), ``prepare``
(the recomputation, just before it returns), ``update`` (a gradient step's loss), ``eval`` (just
after an evaluation went to the background process), ``checkpoint`` (half-way through writing a
checkpoint file), ``term`` (SIGTERM at an environment step). Nothing in discrl knows about this:
the patches are made here, from outside, as a crash would come.
"""

from __future__ import annotations

import os
import signal
import sys


def _after(count: int, action):  # noqa: ANN001, ANN202
    calls = [0]

    def tick() -> None:
        calls[0] += 1
        if calls[0] == count:
            action()

    return tick


def _kill() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def install(phase: str, count: int) -> None:
    import discrl.training.background as background
    import discrl.training.checkpoint as checkpoint
    import discrl.training.samplers as samplers
    import discrl.training.trainer as trainer
    import discrl.training.update as update

    def wrap(owner, name: str, before: bool, action=_kill) -> None:  # noqa: ANN001
        original, tick = getattr(owner, name), _after(count, action)

        def patched(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
            if before:
                tick()
            out = original(*args, **kwargs)
            if not before:
                tick()
            return out

        setattr(owner, name, patched)

    if phase == "sample":
        wrap(samplers.EnvColumns, "step", before=True)
    elif phase == "term":
        wrap(samplers.EnvColumns, "step", before=True, action=lambda: os.kill(os.getpid(), signal.SIGTERM))
    elif phase == "prepare":
        wrap(trainer, "prepare", before=False)
    elif phase == "update":
        wrap(update, "loss", before=True)
    elif phase == "eval":
        wrap(background.BackgroundEvaluator, "submit", before=False)
    elif phase == "checkpoint":
        original, calls = checkpoint._write_file, [0]

        def half_then_kill(path, state: dict) -> None:  # noqa: ANN001
            calls[0] += 1
            original(path, state)
            if calls[0] == count:  # the disk holds half the file when the process dies
                with open(path, "rb+") as f:
                    f.truncate(os.path.getsize(path) // 2)
                    os.fsync(f.fileno())
                _kill()

        checkpoint._write_file = half_then_kill
    else:
        raise SystemExit(f"unknown phase {phase!r}")


if __name__ == "__main__":
    phase, count, dashes, *train_args = sys.argv[1:]
    assert dashes == "--"
    install(phase, int(count))
    from discrl.cli import main

    sys.exit(main(train_args))
