"""The documentation site builds with ``mkdocs build --strict`` (mkdocs.yml, ``make docs``): every link resolves,
every page is in the nav, every docstring reference resolves, and the generated pages are whole."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

for package in ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers.python"):
    pytest.importorskip(package, reason=f"{package} is not installed: pip install -e '.[docs]'")

ROOT = Path(__file__).resolve().parents[1]


def build(config: Path, site: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file", str(config),
                           "--site-dir", str(site)], capture_output=True, text=True, timeout=600,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})


def test_the_site_builds_strictly_with_every_command_and_public_name(tmp_path: Path) -> None:
    result = build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert result.returncode == 0, result.stderr[-4000:]
    from discrl.cli.main import build_parser

    commands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    cli = (tmp_path / "site" / "reference" / "cli" / "index.html").read_text()
    assert "<!-- cli -->" not in cli
    for name, parser in commands.items():
        assert f'id="discrl-{name}"' in cli, f"the CLI reference has no section for discrl {name}"
        for action in parser._actions:
            assert all(option in cli for option in action.option_strings), (name, action.option_strings)
    api = (tmp_path / "site" / "reference" / "api" / "index.html").read_text()
    for name in ("DISC", "PPO", "PPOAMBER", "Trainer", "Callback", "Settings"):
        assert f'id="discrl.{name}"' in api, f"the API reference has no entry for discrl.{name}"
    assert 'id="discrl.Trainer.learn"' in api
    math = (tmp_path / "site" / "reference" / "math" / "index.html").read_text()
    for name in ("estimators.gae", "estimators.gae_v", "objectives.ppo_policy_loss", "objectives.disc_policy_loss",
                 "objectives.dim_inclusion_stat", "objectives.joint_inclusion_stat"):
        assert f'id="discrl.math.{name}"' in math, f"the math reference has no entry for discrl.math.{name}"


DEFECTS = {
    "a broken link": ("index.md", "\n[nowhere](no-such-page.md)\n"),
    "a page missing from the nav": ("orphan.md", "# Orphan\n"),
    "a broken docstring reference": ("index.md", "\n[the trainer][discrl.NoSuchTrainer]\n"),
}


@pytest.mark.parametrize("defect", list(DEFECTS))
def test_a_defect_fails_the_strict_build(tmp_path: Path, defect: str) -> None:
    """A copy of the site (its files linked, not copied) with one defect added does not build."""
    docs = tmp_path / "docs"
    docs.mkdir()
    for item in (ROOT / "docs").iterdir():
        if item.name != "index.md":
            (docs / item.name).symlink_to(item)
    (docs / "index.md").write_text((ROOT / "docs" / "index.md").read_text())
    name, text = DEFECTS[defect]
    with (docs / name).open("a") as f:
        f.write(text)
    config = (ROOT / "mkdocs.yml").read_text()
    config = config.replace("docs/hooks.py", str(ROOT / "docs" / "hooks.py")).replace("[src]", f"[{ROOT / 'src'}]")
    (tmp_path / "mkdocs.yml").write_text(config)
    result = build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert result.returncode != 0, f"the build passed with {defect}"
    named = text.split("(")[-1].rstrip(")\n") if defect == "a broken link" else name
    named = "discrl.NoSuchTrainer" if defect == "a broken docstring reference" else named
    assert "WARNING" in result.stderr and named in result.stderr, result.stderr[-2000:]
