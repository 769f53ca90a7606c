"""What every command shares: its refusals, its argument types, its help texts."""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
from collections.abc import Callable, Iterator
from pathlib import Path


class UsageError(Exception):
    """A user mistake: printed as one line on stderr, exit status 2."""


class RunFailed(Exception):
    """Training stopped on its own (it diverged): printed as one line on stderr, exit status 1."""


class FolderInUse(Exception):
    """The run folder's lock is held by another ``discrl train``: one line, exit status ``EXIT_BUSY``."""


def one_line(message: str) -> str:
    """``message`` on one line, whatever line breaks the user's input brought into it."""
    return " ".join(message.splitlines())


def fail(message: str) -> int:
    print(f"discrl: error: {one_line(message)}", file=sys.stderr)
    return 2


def writable_folder(folder: Path, what: str) -> None:
    """Refuse in one line an output folder that is a file or cannot be made (made here, with its parents)."""
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"{what} {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{what} {folder} cannot be made: {exc.strerror or exc}") from None


@contextlib.contextmanager
def output_folder(folder: Path, what: str) -> Iterator[None]:
    """``writable_folder`` for a command that may still refuse after it: the folders made for it are
    removed again, if still empty, when the command fails."""
    made = [p for p in (folder, *folder.parents) if not p.exists()]  # the deepest first
    writable_folder(folder, what)
    try:
        yield
    except BaseException:
        for path in made:
            with contextlib.suppress(OSError):
                path.rmdir()
        raise


def steps_value(text: str, what: str = "a number of steps") -> float:
    """A finite number of steps as written: 1000000, 1e6, 1M or 300k."""
    lowered = text.strip().lower()
    scale = {"k": 1_000, "m": 1_000_000}.get(lowered[-1:], 1)
    try:
        steps = float(lowered[:-1] if scale > 1 else lowered) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"not {what} (such as 1000000, 1e6, 1M or 300k): {text!r}") from None
    if not math.isfinite(steps):
        raise argparse.ArgumentTypeError(f"not a finite number of steps: {text!r}")
    return steps


def count_of_steps(text: str) -> int:
    """A whole number of steps: 1000000, 1e6, 1M or 300k."""
    steps = steps_value(text)
    if abs(steps - round(steps)) > 1e-9 * max(1.0, abs(steps)):
        raise argparse.ArgumentTypeError(f"not a whole number of steps: {text!r}")
    return round(steps)


def at_least(low: int, read: Callable[[str], int], said: str, kind: str) -> Callable[[str], int]:
    """An argparse type: ``read(text)``, refused below ``low`` with "must be SAID"; argparse calls a text
    that ``read`` refuses an "invalid KIND value"."""
    def check(text: str) -> int:
        value = read(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"must be {said}, not {text}")
        return value

    check.__name__ = kind
    return check


positive = at_least(1, int, "a positive whole number", "whole number")


non_negative = at_least(0, int, "0 or more", "whole number")


positive_steps = at_least(1, count_of_steps, "a positive number of steps", "number of steps")


non_negative_steps = at_least(0, count_of_steps, "0 or more steps", "number of steps")


def at_steps(text: str) -> int | str:
    """``--at-steps``: 'common', or a positive number of steps (a k or M suffix allowed)."""
    text = text.strip().lower()
    if text == "common":
        return text
    steps = steps_value(text, "a number of steps or 'common'")
    if round(steps) < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1 step: {text!r}")
    return round(steps)


TRUST_HELP = ("open checkpoints that hold Python pickles (those of a discrl before checkpoint format 4, or made by "
              "another program): a pickle can run any code, so give it only for files whose origin you trust")


CONFIG_HELP = ("options from a TOML file (algo, env, seed, timesteps, stop_after, threads, out and a [settings] "
               "table), or a run's config.json; options given here win")


AT_STEPS_HELP = ("cut every run at N environment steps (1000000, 1e6, 1M, 300k) or, with 'common', at the fewest "
                 "steps any run of its task and learning-rate schedule reached, so runs still going compare on one "
                 "budget")


class Parser(argparse.ArgumentParser):
    """argparse, with a mistake in the arguments said in one line (as every other refusal is)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"discrl: error: {one_line(message)} (see {self.prog} --help)\n")
