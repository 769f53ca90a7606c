"""Training is bit-identical to commit a590bfd (issue 13): every logged value but the clock's.

The reference rows were recorded at a590bfd by ``tests/data/make_reference.py`` (its docstring has
the command). Floating-point results are only bit-identical on the same kernels, so on a machine
whose fingerprint differs from the recorded one the comparison is skipped, saying why.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
sys.path.insert(0, str(DATA))
import make_reference  # noqa: E402

REFERENCE = DATA / "reference_a590bfd"


@pytest.mark.parametrize("algo", make_reference.ALGOS)
def test_three_iterations_on_hopper_equal_commit_a590bfd(algo: str, tmp_path: Path) -> None:
    recorded = json.loads((REFERENCE / "fingerprint.json").read_text())
    here = make_reference.fingerprint()
    if here != recorded:
        pytest.skip(f"reference recorded with {recorded}; this machine has {here}")
    make_reference.train(algo, tmp_path / "run")
    for name in ("metrics.csv", "eval.csv"):
        expected = make_reference.rows_without_clock(REFERENCE / f"{algo}_{name}")
        got = make_reference.rows_without_clock(tmp_path / "run" / name)
        assert len(got) == len(expected) == make_reference.ITERATIONS
        for want, row in zip(expected, got):
            diff = {k: (want[k], row.get(k)) for k in want if row.get(k) != want[k]}
            assert not diff, f"{algo} {name}, iteration {want['iteration']}: {diff}"
