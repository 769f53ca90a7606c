"""MkDocs hooks of the documentation site (declared in mkdocs.yml).

- ``reference/cli.md``: its ``<!-- cli -->`` marker becomes the reference of every ``discrl`` command, generated
  from the argparse parser (``discrl.cli.main.build_parser``), so the page cannot fall behind the command.
- ``reference/run-folder.md``: every column of metrics.csv and eval.csv must be named on the page; a column
  missing is a warning, which fails ``mkdocs build --strict``.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any

SRC = Path(__file__).resolve().parents[1] / "src"


def _this_checkout_first() -> None:
    """Import ``discrl`` from this checkout's src/, not from another copy installed in the environment
    (done at each call: MkDocs restores ``sys.path`` after loading the hooks)."""
    if str(SRC) not in sys.path:
        sys.path.insert(0, str(SRC))

log = logging.getLogger("mkdocs.hooks.discrl")
CLI_MARKER = "<!-- cli -->"


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _argument(action: argparse.Action) -> str:
    if action.option_strings:
        name = ", ".join(action.option_strings)
        if action.nargs != 0:
            name += f" {action.metavar or action.dest.upper()}"
        return name
    return str(action.metavar or action.dest)


def _values(action: argparse.Action) -> str:
    parts = []
    if action.choices is not None and not isinstance(action, argparse._SubParsersAction):
        parts.append(", ".join(f"`{c}`" for c in action.choices))
    if action.nargs in ("+", "*"):
        parts.append("one or more" if action.nargs == "+" else "any number")
    if getattr(action, "required", False) and action.option_strings:
        parts.append("required")
    return "; ".join(parts)


def _command(name: str, parser: argparse.ArgumentParser) -> list[str]:
    lines = [f"## `discrl {name}`", ""]
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"  # argparse wraps the usage to the terminal's width
    try:
        usage = parser.format_usage().strip()
    finally:
        if old is None:
            os.environ.pop("COLUMNS")
        else:
            os.environ["COLUMNS"] = old
    lines += ["```text", usage.removeprefix("usage: "), "```", ""]
    if parser.description:
        lines += [_cell(parser.description), ""]
    lines += ["| argument | values | meaning |", "|---|---|---|"]
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        meaning = (action.help or "") % {"default": action.default, "prog": parser.prog}
        lines.append(f"| `{_argument(action)}` | {_values(action)} | {_cell(meaning)} |")
    if parser.epilog:
        lines += ["", _cell(parser.epilog)]
    return [*lines, ""]


def cli_reference() -> str:
    """Every ``discrl`` command: its usage, description and a table of its arguments, from the parser."""
    _this_checkout_first()
    from discrl.cli.main import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    summary = {choice.dest: choice.help or "" for choice in commands._choices_actions}
    lines = ["| command | what it does |", "|---|---|"]
    lines += [f"| [`discrl {name}`](#discrl-{name}) | {_cell(summary.get(name, ''))} |" for name in commands.choices]
    lines.append("")
    for name, sub in commands.choices.items():
        lines += _command(name, sub)
    return "\n".join(lines)


def on_page_markdown(markdown: str, page: Any, **kwargs: Any) -> str:
    path = page.file.src_uri
    if path == "reference/cli.md":
        if CLI_MARKER not in markdown:
            log.warning("reference/cli.md has no %s marker for the generated command reference", CLI_MARKER)
        return markdown.replace(CLI_MARKER, cli_reference())
    if path == "reference/run-folder.md":
        _this_checkout_first()
        from discrl.training.run_folder import EVAL_COLUMNS, METRIC_COLUMNS

        missing = [c for c in (*METRIC_COLUMNS, *EVAL_COLUMNS) if f"`{c}`" not in markdown]
        if missing:
            log.warning("reference/run-folder.md does not name the columns %s", ", ".join(missing))
    return markdown
