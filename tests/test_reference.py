"""Training is bit-identical to commit a590bfd (issue 13): every logged value but the clock's.

The reference rows were recorded from commit a590bfd by ``tests/data/make_reference.py`` (its
docstring has the command), once per CPU instruction set the project's machines have had:
floating-point results are only bit-identical on the same kernels, and a run on an AVX2 machine
differs from one on an AVX512 machine from its first batch on. The comparison uses the reference
whose fingerprint (library versions, instruction set and, where recorded, the CPU's maker) is this
machine's, and is skipped, saying why, where none is.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
import make_reference  # noqa: E402

REFERENCES = {p.parent: json.loads(p.read_text())
              for p in sorted((DATA / "reference_a590bfd").glob("*/fingerprint.json"))}  # folder: its fingerprint


def reference_for(here: dict[str, str]) -> Path | None:
    """The recorded reference folder whose fingerprint is ``here``, if any."""
    return next((folder for folder, recorded in REFERENCES.items() if make_reference.matches(recorded, here)), None)


def test_a_reference_applies_where_every_key_it_recorded_has_this_machine_s_value() -> None:
    here = {"torch": "2.13.0+cpu", "cpu_capability": "AVX2", "cpu_vendor": "AuthenticAMD"}
    assert make_reference.matches({"torch": "2.13.0+cpu", "cpu_capability": "AVX2"}, here)
    assert make_reference.matches(here, here)
    assert not make_reference.matches({**here, "cpu_vendor": "GenuineIntel"}, here)
    assert not make_reference.matches({**here, "cpu_capability": "AVX512"}, here)
    assert not make_reference.matches({**here, "mujoco": "4.0.1"}, here)  # a key this machine lacks


def test_each_reference_is_complete_and_named_after_its_instruction_set() -> None:
    assert {p.name for p in REFERENCES} >= {"AVX2", "AVX512"}
    for folder, recorded in REFERENCES.items():
        assert recorded["cpu_capability"] == folder.name
        for algo in make_reference.ALGOS:
            for name in ("metrics.csv", "eval.csv"):
                assert len(make_reference.rows_without_clock(folder / f"{algo}_{name}")) == make_reference.ITERATIONS


@pytest.mark.parametrize("algo", make_reference.ALGOS)
def test_three_iterations_on_hopper_equal_commit_a590bfd(algo: str, tmp_path: Path) -> None:
    here = make_reference.fingerprint()
    reference = reference_for(here)
    if reference is None:
        pytest.skip(f"references recorded with {list(REFERENCES.values())}; this machine has {here}")
    make_reference.train(algo, tmp_path / "run")
    for name in ("metrics.csv", "eval.csv"):
        expected = make_reference.rows_without_clock(reference / f"{algo}_{name}")
        got = make_reference.rows_without_clock(tmp_path / "run" / name)
        assert len(got) == len(expected) == make_reference.ITERATIONS
        for want, row in zip(expected, got):
            diff = {k: (want[k], row.get(k)) for k in want if row.get(k) != want[k]}
            assert not diff, f"{algo} {name}, iteration {want['iteration']}: {diff}"
