"""The I/O foundation under both file registries and every writer of the package.

- ``atomic``: outputs are written to a temporary sibling and renamed (``write_atomically``,
  ``replace_atomically``; ``TempFile`` / ``new_temp`` for files filled piece by piece).
- ``png``: ``write_png(path, image)``, the one PNG writer.
- ``registry``: what ``formats/`` (our slicemap files) and ``exchange/`` (other tools'
  formats) share: ``STDIO``, ``fail``, ``merge``, stdin/stdout.
- ``paths``: ``refuse_overwrite``, the rule that no command writes over its own inputs.
- ``jsonvalues``: ``json_default``, the ``json.dumps`` default for numpy values and paths.

This package sits at the bottom of the import graph: it imports ``slicemap_cli.errors`` and
numpy only, never the grid, the slicemap, the scene or the formats.
"""
from .atomic import TempFile, check_target, new_temp, replace_atomically, write_atomically
from .jsonvalues import json_default
from .paths import OverwriteError, refuse_overwrite
from .png import write_png
from .registry import STDIO, display, fail, is_stdio, merge, read_failure, read_stdin, write_stdout

__all__ = [
    "OverwriteError", "STDIO", "TempFile", "check_target", "display", "fail", "is_stdio", "json_default", "merge",
    "new_temp", "read_failure", "read_stdin", "refuse_overwrite", "replace_atomically", "write_atomically", "write_png",
    "write_stdout",
]
