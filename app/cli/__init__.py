"""The ``mi-teleop`` command line: one module per group of commands, dispatched by ``dispatch``."""

from app.cli.dispatch import main

__all__ = ["main"]
