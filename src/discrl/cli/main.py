"""The ``discrl`` command: train, resume, sweep, tune, evaluate, plot, tabulate and pack runs."""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import signal
import sys
import warnings

from discrl.cli.common import FolderInUse, Parser, RunFailed, UsageError, fail, one_line
from discrl.cli.sweep import add_sweep_parser
from discrl.cli.train import add_eval_parser, add_pack_parser, add_train_parser
from discrl.cli.tune import add_tune_parser
from discrl.cli.views import add_settings_parser, add_view_parsers
from discrl.common.locks import EXIT_BUSY
from discrl.common.signals import end_with_parent

__all__ = ["main", "build_parser"]


def build_parser() -> argparse.ArgumentParser:
    from discrl.version import __version__

    parser = Parser(prog="discrl", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--version", action="version", version=f"discrl {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    add_train_parser(sub)
    add_sweep_parser(sub)
    add_tune_parser(sub)
    add_eval_parser(sub)
    add_view_parsers(sub)
    add_settings_parser(sub)
    add_pack_parser(sub)
    return parser


_ANSI = re.compile(r"\x1b\[[0-9;]*m")  # Gymnasium's logger colours its warnings for a terminal


def one_line_warning(message: Warning | str, category: type[Warning], *args: object, **kwargs: object) -> str:
    return f"discrl: warning: {_ANSI.sub('', one_line(str(message)))}\n"


READERS = ("eval", "plot", "table", "report", "status", "settings")  # commands that only print what they read


def main(argv: list[str] | None = None) -> int:
    end_with_parent()  # a run a sweep started ends (gracefully) with the process that started it
    with contextlib.suppress(OSError):  # a folder deleted under the shell has no path
        if os.getcwd() not in sys.path:  # `--env module:EnvId` finds the module here, as `python -m` would (last,
            sys.path.append(os.getcwd())  # so that nothing in the folder shadows an installed package)
    warnings.formatwarning = one_line_warning  # type: ignore[assignment]  # a run's log reads one line each
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a mistake already said in one line
        return int(exc.code or 0)
    try:
        code = int(args.func(args))
        if args.command in READERS:
            sys.stdout.flush()  # a reader of the output that left shows here, where it is caught, not at exit
        return code
    except UsageError as exc:
        return fail(str(exc))
    except FolderInUse as exc:
        print(f"discrl: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_BUSY
    except RunFailed as exc:  # a run left unattended: one line, not a traceback
        print(f"discrl: {one_line(str(exc))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # Ctrl-C before training started, or a second signal during it
        return 128 + getattr(exc, "signum", signal.SIGINT)
    except BrokenPipeError:
        if args.command not in READERS:  # a pipe of training or a sweep: not the reader of a table leaving
            raise
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # else the flush at exit raises again
        return 128 + signal.SIGPIPE  # `discrl table ... | head`: quiet, as a shell's tools are


if __name__ == "__main__":
    sys.exit(main())
