"""The ``discrl`` command, a module per group of commands: ``train`` (with ``eval`` and ``pack``), ``sweep``,
the views (``plot``, ``table``, ``report``, ``status``), and ``main``, which parses and dispatches."""

from discrl.cli.main import main

__all__ = ["main"]
