"""The installed ``slicemap`` program: ``slicemap --version`` answers before click is imported.

A shell loop or a build script that checks the tool's version pays the interpreter's start-up
and nothing else; every other command line goes to the click group in ``cli.main``, which
prints the same version line for ``--version`` given with other words (tests/test_cli_startup.py
keeps the two equal).
"""
from __future__ import annotations

import sys

from .. import __version__

#: What click's version_option prints for ``prog_name="slicemap"``.
VERSION_LINE = f"slicemap, version {__version__}"


def main() -> None:
    if sys.argv[1:] == ["--version"]:
        print(VERSION_LINE)
        return
    from .main import cli

    cli(prog_name="slicemap")
