"""The Makefile's promises: what `make test`, `test-all`, `lint`, `bench` and `demo` run, and the torch spec's stamp,
which reinstalls torch only when TORCH_SPEC changes (docs/promises.md, "Start here")."""

from __future__ import annotations

import ast
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="no make")


def _dry_run(*args: str) -> list[str]:
    """The commands ``make -n ARGS`` would run, the install taken as done (``-o``: not remade)."""
    done = subprocess.run(["make", "-n", "-o", ".venv/bin/.installed", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout.splitlines()


def _the(lines: list[str], word: str) -> str:
    (line,) = [line for line in lines if word in line]
    return line


def test_make_test_runs_the_suite_without_the_slow_tests_on_two_workers_grouped_by_load() -> None:
    line = _the(_dry_run("test"), "-m pytest")
    assert line.startswith("OMP_NUM_THREADS=1 .venv/bin/python -m pytest ")
    assert " -n 2 " in line and "--dist loadgroup" in line and line.endswith('-m "not slow"')


def test_make_test_all_adds_the_slow_tests_and_test_workers_sets_the_workers() -> None:
    line = _the(_dry_run("test-all"), "-m pytest")
    assert " -n 2 " in line and "--dist loadgroup" in line and "not slow" not in line
    assert " -n 1 " in _the(_dry_run("test-all", "TEST_WORKERS=1"), "-m pytest")


def test_the_ray_tests_share_one_worker_under_loadgroup() -> None:
    for name in ("test_cluster.py", "test_ray_token.py"):
        tree = ast.parse((ROOT / "tests" / name).read_text())
        marks = [ast.unparse(node.value) for node in tree.body if isinstance(node, ast.Assign)
                 and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets)]
        assert marks == ["pytest.mark.xdist_group('ray')"], name


def test_make_lint_runs_ruff_and_make_bench_runs_the_benchmark_suite() -> None:
    assert _the(_dry_run("lint"), "ruff") == ".venv/bin/ruff check src tests bench experiments"
    bench = _dry_run("bench")
    assert '-e ".[bench]"' in _the(bench, "pip install")
    assert _the(bench, "bench.speed") == "OMP_NUM_THREADS=1 .venv/bin/python -m bench.speed"


def test_make_demo_trains_disc_on_hopper_for_demo_steps_into_demo_dir_and_draws_its_curve(tmp_path: Path) -> None:
    default = _dry_run("demo")
    assert ("--algo disc --env Hopper-v5 --seed 0 --timesteps 100000 --threads 1 --out runs/demo"
            in _the(default, "discrl train"))
    lines = _dry_run("demo", "DEMO_STEPS=1000000", f"DEMO_DIR={tmp_path / 'd'}")
    assert f"--timesteps 1000000 --threads 1 --out {tmp_path / 'd'}" in _the(lines, "discrl train")
    assert _the(lines, "discrl plot").endswith(f"plot {tmp_path / 'd'} --output {tmp_path / 'd'}/curve.png")


@pytest.mark.slow
def test_make_demo_on_a_short_budget_writes_the_run_folder_and_the_curve_and_prints_both(tmp_path: Path) -> None:
    demo = tmp_path / "demo"
    venv = Path(sys.prefix)
    done = subprocess.run(["make", "-o", f"{venv}/bin/.installed", f"VENV={venv}", "demo", "DEMO_STEPS=2048",
                           f"DEMO_DIR={demo}"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    assert (demo / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (demo / "checkpoints" / "final.pt").is_file()
    assert [line.split(",")[1] for line in (demo / "metrics.csv").read_text().splitlines()[1:]] == ["2048"]
    assert f"demo run folder: {demo} (metrics.csv, eval.csv, tb/, checkpoints/); curve: {demo}/curve.png" \
        in done.stdout


def _fake_venv(tmp_path: Path) -> tuple[Path, Path]:
    """A venv folder whose python writes its arguments to a log instead of installing anything."""
    venv, log = tmp_path / "venv", tmp_path / "calls.log"
    (venv / "bin").mkdir(parents=True)
    python = venv / "bin" / "python"
    python.write_text(f'#!/bin/sh\necho "$*" >> {log}\n')
    python.chmod(python.stat().st_mode | stat.S_IEXEC)
    return venv, log


def _install(venv: Path, spec: str) -> None:
    python = venv / "bin" / "python"
    done = subprocess.run(["make", f"VENV={venv}", f"PYTHON={python}", f"TORCH_SPEC={spec}", "install"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def _torch_installs(log: Path) -> list[str]:
    lines = log.read_text().splitlines() if log.exists() else []
    return [line.split()[-1] for line in lines if line.startswith("-m pip install --quiet torch")]


def test_a_changed_torch_spec_reinstalls_torch_and_the_same_one_installs_nothing(tmp_path: Path) -> None:
    venv, log = _fake_venv(tmp_path)
    _install(venv, "torch==2.13.0")
    assert _torch_installs(log) == ["torch==2.13.0"]
    assert (venv / ".torch-spec").read_text() == "torch==2.13.0\n"
    _install(venv, "torch==2.13.0")
    assert _torch_installs(log) == ["torch==2.13.0"]  # nothing again
    _install(venv, "torch==2.2.0+cpu")  # another build, into the existing venv
    assert _torch_installs(log) == ["torch==2.13.0", "torch==2.2.0+cpu"]
    _install(venv, "torch==2.2.0+cpu")
    assert _torch_installs(log) == ["torch==2.13.0", "torch==2.2.0+cpu"]


def test_a_venv_from_before_the_stamp_takes_the_current_spec_as_its_own(tmp_path: Path) -> None:
    venv, log = _fake_venv(tmp_path)
    (venv / "bin" / ".installed").touch()  # installed, no .torch-spec yet
    _install(venv, "torch==2.13.0")
    assert _torch_installs(log) == [] and (venv / ".torch-spec").read_text() == "torch==2.13.0\n"
    assert os.stat(venv / ".torch-spec").st_mtime < os.stat(venv / "bin" / ".installed").st_mtime


def test_make_test_oldest_runs_the_core_tests_under_the_floors_of_pyproject_toml() -> None:
    """pyproject.toml's floors for torch and NumPy are the versions ``make test-oldest`` installs and tests."""
    import re

    import tomllib

    lines = _dry_run("test-oldest")
    install, run = _the(lines, "pip install"), _the(lines, "-m pytest")
    versions = dict(re.findall(r'"(torch|numpy)==([\d.]+)"', install))
    requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    floors = dict(re.match(r"(torch|numpy)>=([\d.]+)", r).groups() for r in requires if re.match(r"(torch|numpy)>=", r))
    assert floors == {"torch": versions["torch"].rsplit(".", 1)[0], "numpy": versions["numpy"].rsplit(".", 1)[0]}
    assert "PIP_CONSTRAINT=/dev/null" in install and " -e . " in install and ".venv-oldest/bin/python" in install
    assert '-m "not slow"' in run and "tests/test_trainer.py" in run and "tests/test_opening_files.py" in run
