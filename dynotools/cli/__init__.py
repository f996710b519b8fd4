"""Command line: ``dynotools COMMAND ...``. Each area's commands are in their own module, imported when
one of its commands runs (see :data:`dynotools.cli.app.COMMANDS`)."""

from .app import main

__all__ = ["main"]
