"""The I/O foundation under both file registries and every writer of the package.

- ``atomic``: outputs are written to a temporary sibling and renamed (``write_atomically``,
  ``replace_atomically``; ``TempFile`` / ``new_temp`` for files filled piece by piece).
- ``png``: ``write_picture(path, image)``, the one picture writer (PNG, JPEG, '-' for PNG on
  stdout), and ``write_png``.
- ``registry``: what ``formats/`` (our slicemap files) and ``exchange/`` (other tools'
  formats) share: ``STDIO``, ``fail``, ``merge``, stdin/stdout (never binary to a terminal, never '-' read
  from one, unless ``--force-tty``: ``allow_terminal``).
- ``paths``: ``refuse_overwrite``, the rule that no command writes over its own inputs.
- ``jsonvalues``: ``json_default``, the ``json.dumps`` default for numpy values and paths.

This package sits at the bottom of the import graph: it imports ``slicemap_cli.errors`` and
numpy only, never the grid, the slicemap, the scene or the formats.
"""
from .atomic import TempFile, check_target, new_temp, remove_temporaries, replace_atomically, write_atomically
from .jsonvalues import json_default
from .paths import OverwriteError, refuse_overwrite
from .png import PICTURE_SUFFIXES, write_picture, write_png
from .registry import (
    FORCE_TTY_FLAG, STDIO, allow_terminal, check_stdin, check_stdout, display, fail, is_stdio, merge,
    read_failure, read_stdin, write_stdout,
)

__all__ = [
    "FORCE_TTY_FLAG", "OverwriteError", "PICTURE_SUFFIXES", "STDIO", "TempFile", "allow_terminal",
    "check_stdin", "check_stdout", "check_target", "display", "fail", "is_stdio", "json_default",
    "merge", "new_temp", "read_failure", "read_stdin", "refuse_overwrite", "remove_temporaries", "replace_atomically",
    "write_atomically", "write_picture", "write_png", "write_stdout",
]
