"""What a process loads before it does any work: ``slicemap --version`` and ``--help`` import none
of the heavy libraries, so the start-up gain cannot quietly regress (the times themselves are
measured in ``make bench``, never here)."""
from __future__ import annotations

import subprocess
import sys

import click
import pytest

from slicemap_cli.cli.main import COMMANDS, cli

HEAVY = ("trimesh", "scipy", "numba", "moderngl", "OpenEXR", "PIL", "numpy")


def _loaded_after(args: list[str]) -> set[str]:
    """The heavy modules in sys.modules after running ``slicemap ARGS`` in a fresh interpreter."""
    code = (
        "import sys\n"
        "from slicemap_cli.cli.main import cli\n"
        "try:\n"
        f"    cli({args!r}, prog_name='slicemap')\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    lines = out.stdout.strip().splitlines()
    return set(lines[-1].split()) if lines and not lines[-1].startswith(("slicemap", "Usage", " ")) else set()


@pytest.mark.parametrize("args", [["--version"], ["--help"]])
def test_version_and_help_import_nothing_heavy(args):
    assert _loaded_after(args) == set()


def test_import_of_the_package_is_light():
    code = f"import sys, slicemap_cli; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == []


def test_package_names_resolve_on_first_use():
    import slicemap_cli

    for name in slicemap_cli.__all__:
        assert getattr(slicemap_cli, name) is not None
    with pytest.raises(AttributeError):
        slicemap_cli.no_such_name  # noqa: B018


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_listed_help_is_the_commands_own(name):
    command = cli.get_command(click.Context(cli), name)
    assert command.get_short_help_str(limit=1000) == COMMANDS[name][1]
