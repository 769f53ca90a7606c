"""Property-based tests of the command line's refusals: random invalid ``--set`` values,
env ids and argument lists always give one line on stderr, exit status 2, no traceback and no run
folder left behind."""

from __future__ import annotations

import contextlib
import io
import tempfile
from dataclasses import fields
from pathlib import Path

import gymnasium as gym
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from discrl import DISCSettings, SettingsError
from discrl.cli import main
from discrl.common.config import parse_overrides

FIELDS = [f.name for f in fields(DISCSettings)]
TINY = ["--timesteps", "64", "--set", "n_steps=64", "--no-progress"]  # before the setting under test: the last wins
texts = st.text(st.characters(codec="utf-8", exclude_categories=("Cs",)), max_size=20)


def _refused(argv: list[str]) -> tuple[int, str, bool]:
    """Run the command in this process: ``(exit status, stderr, whether the run folder is there)``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = main([*argv, "--out", str(out)] if argv[:1] == ["train"] else argv)
        return code, err.getvalue(), out.exists()


def _assert_one_line_refusal(argv: list[str]) -> None:
    code, err, left = _refused(argv)
    lines = err.strip().splitlines()
    assert code == 2, (argv, code, err)
    assert len(lines) == 1 and lines[0].startswith("discrl: error: "), (argv, err)
    assert "Traceback" not in err and not left, (argv, err)


def _invalid(key: str, raw: str) -> bool:
    try:
        DISCSettings(**parse_overrides([f"{key}={raw}"], DISCSettings))
    except SettingsError:
        return True
    return False


slow = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@slow
@given(key=st.sampled_from(FIELDS),
       raw=st.one_of(texts, st.integers(-10**6, 10**6).map(str), st.floats(allow_nan=True).map(str),
                     st.sampled_from(["", "{}", "[]"])))
def test_an_invalid_setting_is_refused_in_one_line(key: str, raw: str) -> None:
    assume("\n" not in raw and "\r" not in raw and _invalid(key, raw))
    _assert_one_line_refusal(["train", "--algo", "disc", "--env", "Pendulum-v1", *TINY, "--set", f"{key}={raw}"])


@slow
@given(key=texts.filter(lambda k: k.strip() not in FIELDS and "=" not in k), raw=texts)
def test_an_unknown_setting_is_refused_in_one_line(key: str, raw: str) -> None:
    assume("\n" not in key + raw and "\r" not in key + raw)
    _assert_one_line_refusal(["train", "--algo", "ppo", "--env", "Pendulum-v1", *TINY, "--set", f"{key}={raw}"])


@slow
@given(env_id=texts)
def test_an_unknown_env_id_is_refused_in_one_line(env_id: str) -> None:
    assume(env_id not in gym.registry and env_id.strip() and not env_id.startswith("-"))
    _assert_one_line_refusal(["train", "--algo", "disc", "--env", env_id, *TINY])


WORDS = ["train", "sweep", "eval", "plot", "table", "--algo", "disc", "ppo", "ppo-amber", "--env", "Hopper-v5",
         "--seed", "--seeds", "--timesteps", "--set", "lr=1e-4", "--resume", "--stop-after", "--jobs", "--threads",
         "--episodes", "-o", "--window", "0", "-3", "x", "1e9"]
BAD = ["--frobnicate", "--seed=x", "--env=NoSuchEnv-v9", "--set=nope=1", "--timesteps=-5x", "--threads=-1x"]


@slow
@given(words=st.lists(st.one_of(st.sampled_from(WORDS), texts), max_size=8), bad=st.sampled_from(BAD),
       at=st.integers(0, 8))
def test_a_garbled_argument_list_is_refused_in_one_line(words: list[str], bad: str, at: int) -> None:
    assume(all("\n" not in w and "\r" not in w for w in words))
    argv = [*words[:at], bad, *words[at:]]
    _assert_one_line_refusal(argv)
