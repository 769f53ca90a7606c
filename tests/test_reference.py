"""Training is bit-identical to commit a590bfd: every logged value but the clock's.

The reference rows were recorded from commit a590bfd by ``tests/data/make_reference.py`` (its
docstring has the command) on each kind of CPU the project's machines have had: floating-point
results are bit-identical only on the same kernels. Where a reference's fingerprint (library
versions, instruction set, the CPU's maker) is this machine's, the rows must be equal to the last
digit. On any other machine (another maker, instruction set or library version) the rows are
compared with the nearest reference within ``REL_TOL``: a correct build there passes, a change to
the math does not (``test_the_close_comparison_catches_a_change_to_the_math``), and the test says
in a warning which comparison it made, so it is never a silent skip.
"""

from __future__ import annotations

import json
import math
import sys
import warnings
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
import make_reference  # noqa: E402

REFERENCES = {p.parent: json.loads(p.read_text())
              for p in sorted((DATA / "reference_a590bfd").glob("*/fingerprint.json"))}  # folder: its fingerprint

# Three iterations on another CPU's kernels drift by at most 5e-6 (relative) from the recorded rows:
# measured between the Intel Xeon's and the AMD EPYC's references, whose largest gap is the DISC value
# loss at iteration 3 (4.9e-6); a tolerance 200 times that still fails a one-percent change to the
# clipping range (the test below). Values near zero (a fraction of clipped samples that is 0 on one
# machine and one sample in 2,048 on another) are compared to within ABS_TOL.
REL_TOL, ABS_TOL = 1e-3, 1e-3 / 2048


def reference_for(here: dict[str, str]) -> Path | None:
    """The recorded reference folder whose fingerprint is ``here``, if any."""
    return next((folder for folder, recorded in REFERENCES.items() if make_reference.matches(recorded, here)), None)


def nearest_reference(here: dict[str, str]) -> Path:
    """The reference whose fingerprint differs from ``here`` in the fewest keys (the CPU's maker first,
    as the makers differ more than the instruction sets do)."""
    def distance(folder: Path) -> tuple[int, int]:
        differ = make_reference.mismatched(REFERENCES[folder], here)
        return ("cpu_vendor" in differ, len(differ))
    return min(REFERENCES, key=distance)


def numbers(value: str) -> list[float] | None:
    """A cell as its numbers (``episode_returns`` holds several, space-separated); None for other text."""
    try:
        return [float(v) for v in value.split()]
    except ValueError:
        return None


def close_differences(expected: list[dict[str, str]], got: list[dict[str, str]]) -> list[str]:
    """Each cell of ``got`` farther from ``expected`` than the tolerances allow (text compared exactly)."""
    out = []
    for want, row in zip(expected, got):
        for key, value in want.items():
            a, b = numbers(value), numbers(row.get(key, ""))
            same = (a is not None and b is not None and len(a) == len(b)
                    and all(math.isclose(x, y, rel_tol=REL_TOL, abs_tol=ABS_TOL) for x, y in zip(a, b)))
            if not same and value != row.get(key):
                out.append(f"iteration {want['iteration']} {key}: {value} against {row.get(key)}")
    return out


def test_a_reference_applies_exactly_where_every_key_it_recorded_has_this_machine_s_value() -> None:
    here = {"torch": "2.13.0+cpu", "cpu_capability": "AVX2", "cpu_vendor": "AuthenticAMD"}
    assert make_reference.matches({"torch": "2.13.0+cpu", "cpu_capability": "AVX2"}, here)
    assert make_reference.matches(here, here)
    assert not make_reference.matches({**here, "cpu_vendor": "GenuineIntel"}, here)
    assert not make_reference.matches({**here, "cpu_capability": "AVX512"}, here)
    assert not make_reference.matches({**here, "mujoco": "4.0.1"}, here)  # a key this machine lacks
    assert make_reference.mismatched({**here, "cpu_vendor": "GenuineIntel", "mujoco": "4"}, here) == [
        "cpu_vendor", "mujoco"]


def test_every_machine_gets_a_comparison_the_nearest_reference_by_maker_first() -> None:
    intel, amd = "AVX512_GenuineIntel", "AVX512_AuthenticAMD"
    base = REFERENCES[DATA / "reference_a590bfd" / amd]
    assert nearest_reference({**base, "numpy": "3.0"}).name == amd
    assert nearest_reference({**base, "cpu_vendor": "GenuineIntel", "numpy": "3.0"}).name == intel
    assert nearest_reference({**base, "cpu_capability": "AVX2"}).name == "AVX2_AuthenticAMD"
    assert nearest_reference({"torch": "9", "cpu_capability": "NEON", "cpu_vendor": "ARM"}) in REFERENCES


def test_each_reference_is_complete_and_named_after_its_instruction_set_and_maker() -> None:
    assert {p.name for p in REFERENCES} >= {"AVX2_AuthenticAMD", "AVX512_AuthenticAMD", "AVX512_GenuineIntel"}
    for folder, recorded in REFERENCES.items():
        assert folder.name == f"{recorded['cpu_capability']}_{recorded['cpu_vendor']}"
        for algo in make_reference.ALGOS:
            for name in ("metrics.csv", "eval.csv"):
                assert len(make_reference.rows_without_clock(folder / f"{algo}_{name}")) == make_reference.ITERATIONS


def test_the_tolerance_holds_between_the_recorded_makers_and_fails_a_changed_value() -> None:
    """The close comparison passes the Intel Xeon's rows against the AMD EPYC's (another machine's correct
    build), and fails them with one value changed by a tenth of a percent more than the tolerance."""
    intel, amd = (DATA / "reference_a590bfd" / name for name in ("AVX512_GenuineIntel", "AVX512_AuthenticAMD"))
    for algo in make_reference.ALGOS:
        for name in ("metrics.csv", "eval.csv"):
            want = make_reference.rows_without_clock(amd / f"{algo}_{name}")
            got = make_reference.rows_without_clock(intel / f"{algo}_{name}")
            assert want != got  # the makers' rows do differ
            assert close_differences(want, got) == []
    rows = make_reference.rows_without_clock(intel / "disc_metrics.csv")
    changed = [dict(row) for row in rows]
    changed[2]["j_is"] = str(float(rows[2]["j_is"]) * (1 + 1.1 * REL_TOL))
    assert close_differences(rows, changed) == [f"iteration 3 j_is: {rows[2]['j_is']} against {changed[2]['j_is']}"]


def test_the_close_comparison_catches_a_change_to_the_math(tmp_path: Path) -> None:
    """DISC with its clipping range 1% wider (0.404 for 0.4) is outside the tolerance of the rows."""
    import subprocess

    reference = reference_for(make_reference.fingerprint()) or nearest_reference(make_reference.fingerprint())
    subprocess.run(
        [sys.executable, "-m", "discrl.cli", "train", "--algo", "disc", "--env", make_reference.ENV_ID,
         "--seed", str(make_reference.SEED), "--timesteps", str(2048 * make_reference.ITERATIONS), "--threads", "1",
         "--no-progress", "--set", "clip_eps=0.404", "--out", str(tmp_path / "run")], check=True, capture_output=True)
    expected = make_reference.rows_without_clock(reference / "disc_metrics.csv")
    differences = close_differences(expected, make_reference.rows_without_clock(tmp_path / "run" / "metrics.csv"))
    assert any(d.startswith("iteration 1 ") for d in differences), differences


@pytest.mark.parametrize("algo", make_reference.ALGOS)
def test_three_iterations_on_hopper_equal_commit_a590bfd(algo: str, tmp_path: Path) -> None:
    here = make_reference.fingerprint()
    reference = reference_for(here)
    make_reference.train(algo, tmp_path / "run")
    if reference is None:
        reference = nearest_reference(here)
        warnings.warn(f"no reference recorded on this machine ({here}): compared with {reference.name} "
                      f"within a relative {REL_TOL:g}, not exactly", stacklevel=1)
    for name in ("metrics.csv", "eval.csv"):
        expected = make_reference.rows_without_clock(reference / f"{algo}_{name}")
        got = make_reference.rows_without_clock(tmp_path / "run" / name)
        assert len(got) == len(expected) == make_reference.ITERATIONS
        if reference_for(here) is not None:
            for want, row in zip(expected, got):
                diff = {k: (want[k], row.get(k)) for k in want if row.get(k) != want[k]}
                assert not diff, f"{algo} {name}, iteration {want['iteration']}: {diff}"
        else:
            assert close_differences(expected, got) == [], f"{algo} {name} against {reference.name}"
