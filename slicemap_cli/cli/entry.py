"""The installed ``slicemap`` program: ``slicemap --version`` answers before click is imported.

A shell loop or a build script that checks the tool's version pays the interpreter's start-up
and nothing else; every other command line goes to the click group in ``cli.main``, which
prints the same version line for ``--version`` given with other words (tests/test_cli_startup.py
keeps the two equal).

When a command is done, the process ends without the interpreter's teardown (freeing every
module and array one by one, the GL driver's exit handlers): 40-60 ms of a one-file run on the
dragon, for nothing, since every output is already written and renamed into place. Standard
streams are flushed and ``atexit`` handlers run first; with other Python threads still alive the
normal exit runs instead, so that they finish.

numpy's OpenBLAS is held to one thread unless the user says otherwise: the program's matrix
products are 3x3 and 4x4, and OpenBLAS's pool, started when numpy is imported, spins on the
second core for ~0.1 s of CPU, which the scene's load on its thread and the GL rasterizer need.
"""
from __future__ import annotations

import atexit
import os
import sys

from .. import __version__

#: What click's version_option prints for ``prog_name="slicemap"``.
VERSION_LINE = f"slicemap, version {__version__}"


def main() -> None:
    if sys.argv[1:] == ["--version"]:
        print(VERSION_LINE)
        return
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy is imported (see above)
    from .main import cli

    try:
        cli(prog_name="slicemap")
    except SystemExit as exc:
        _exit_now(exc.code)
        raise


def _exit_now(code: object) -> None:
    """End the process with ``code`` (as ``SystemExit`` reads it) after flushing the streams and
    running the ``atexit`` handlers; return (for the normal exit) while other threads run."""
    import threading

    # helper threads (daemons: a scene read ahead, a hash, a texture decode) only read, and the
    # normal exit would abandon them too; any other thread is left to finish
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.current_thread()):
        gl = sys.modules.get("slicemap_cli.gl")
        if gl is not None:  # the driver's exit handlers run in the normal exit: not mid-start
            gl.finish_warm_up()
        return
    if code is None:
        status = 0
    elif isinstance(code, int):
        status = code
    else:
        print(code, file=sys.stderr)
        status = 1
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe (``| head``) or stream: nothing more to say
            pass
    atexit._run_exitfuncs()
    os._exit(status & 0xFF)
