"""The ``slicemap`` group: logging from -v/-q, lazy subcommands, one error translation point."""
from __future__ import annotations

import importlib
import logging
import signal
import sys
import threading
import warnings
from typing import Any

import click

from .. import __version__
from ..errors import OptionError, SlicemapError

#: Subcommand name -> ("module:function", its one-line help). The command's module is imported
#: only when it runs or shows its own --help; ``slicemap --help`` lists the lines below instead
#: (tests/test_cli_startup.py keeps them equal to each command's docstring).
COMMANDS = {
    "voxelize": ("slicemap_cli.cli.voxelize:voxelize", "Voxelize scenes into slicemap files."),
    "info": ("slicemap_cli.cli.info:info", "Describe a slicemap or a scene."),
    "check": ("slicemap_cli.cli.check:check", "Check the GL voxelization of a scene against the CPU oracle."),
    "convert": ("slicemap_cli.cli.convert:convert", "Convert slicemaps to and from other voxel and mesh formats."),
    "volume": ("slicemap_cli.cli.volume:volume", "Volume and centroid of closed objects, with an error bound."),
    "refract": ("slicemap_cli.cli.refract:refract", "Render a closed object as refracting glass."),
    "shadow": ("slicemap_cli.cli.shadow:shadow",
               "Render a scene with transmittance shadows (layered, semi-transparent)."),
    "cull": ("slicemap_cli.cli.cull:cull",
             "Cull and clamp shadow volumes with a receiver slicemap; measure the fill saved."),
    "view": ("slicemap_cli.cli.view:view",
             "Picture of a slicemap (shaded voxels or a montage of slices) or of a scene."),
    "scatter": ("slicemap_cli.cli.scatter:scatter",
                "Render a closed object as a scattering medium (wax, jade, milk)."),
    "sdf": ("slicemap_cli.cli.sdf:sdf", "Signed distance field of a scene (exact) or of a slicemap's voxels."),
    "batch": ("slicemap_cli.cli.batch:batch",
              "Voxelize asset libraries on Dask: a results table, resume, retries."),
}

EXIT_CODES = """\b
Exit codes: 0 success, 1 runtime failure (bad input file, GL unavailable, ...),
2 usage error (bad option or argument), 130 interrupted (SIGINT), 143 terminated (SIGTERM)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread like Ctrl-C so that every ``finally`` (temporary
    files above all) runs before the process exits."""


def _on_sigterm(signum: int, frame: Any) -> None:
    # A second SIGTERM while the cleanup runs is ignored; SIGKILL still works.
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


class _SigtermAsInterrupt:
    """While a command runs (main thread only), SIGTERM raises ``Terminated``."""

    def __enter__(self) -> None:
        self.previous = None
        if threading.current_thread() is threading.main_thread():
            self.previous = signal.signal(signal.SIGTERM, _on_sigterm)

    def __exit__(self, *exc: Any) -> None:
        if self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)


class _StderrFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        prefix = {logging.WARNING: "warning: ", logging.ERROR: "error: "}.get(record.levelno, "")
        text = f"slicemap: {prefix}{record.getMessage()}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        return text


class OneLineUsageError(click.UsageError):
    """A usage error shown as one line, ``Error: ... (see 'slicemap voxelize --help')``,
    instead of click's usage block; still exit status 2. ``command_path`` names the command
    for the hint where no context is at hand."""

    def __init__(self, message: str, ctx: click.Context | None = None, command_path: str | None = None) -> None:
        super().__init__(message, ctx)
        self.command_path = command_path or (ctx.command_path if ctx is not None else None)

    def show(self, file: Any = None) -> None:
        hint = f" (see '{self.command_path} --help')" if self.command_path else ""
        click.echo(f"Error: {self.format_message()}{hint}", file=file, err=file is None)


def configure_output(ctx: click.Context, verbose: int = 0, quiet: bool = False) -> None:
    """Log levels from -v (count) and -q, added to what the root context has already: the group's
    options and the same options given after the subcommand both end here."""
    root = ctx.find_root()
    obj = root.obj if isinstance(root.obj, dict) else {}
    verbose = obj.get("verbose", 0) + verbose
    quiet = obj.get("quiet", False) or quiet
    level = logging.ERROR if quiet else (logging.DEBUG if verbose else logging.INFO)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_StderrFormatter())
    for name in ("slicemap", "slicemap_cli"):
        logger = logging.getLogger(name)
        logger.handlers[:] = [handler]
        logger.setLevel(level)
        logger.propagate = False
    obj.update({"verbosity": -1 if quiet else verbose, "verbose": verbose, "quiet": quiet})
    root.obj = obj


def _verbosity_after_subcommand(ctx: click.Context, param: click.Parameter, value: Any) -> None:
    if value:
        configure_output(ctx, verbose=value if param.name == "verbose" else 0, quiet=param.name == "quiet")


#: -v and -q as each subcommand takes them too (``slicemap voxelize x.obj -o y.exr -v``); hidden
#: from the subcommand's help, which the group's help covers.
SUBCOMMAND_OUTPUT_OPTIONS = (
    ("verbose", ("-v", "--verbose"), {"count": True}),
    ("quiet", ("-q", "--quiet"), {"is_flag": True}),
)


def _add_output_options(command: click.Command) -> click.Command:
    have = {p.name for p in command.params}
    for name, decls, kind in SUBCOMMAND_OUTPUT_OPTIONS:
        if name not in have:
            command.params.append(click.Option([name, *decls], hidden=True, expose_value=False,
                                               callback=_verbosity_after_subcommand, **kind))
    return command


def _library_warning(message: Any, category: type, filename: str, lineno: int, file: Any = None,
                     line: str | None = None) -> None:
    """``warnings.showwarning`` while a command runs: a library's warning (NumPy's RuntimeWarning
    on overflow, ...) is a debug log line, shown with -v only; the command says what went wrong."""
    logging.getLogger("slicemap").debug("%s (%s:%d: %s)", message, filename, lineno, category.__name__)


class LazyGroup(click.Group):
    """Loads each subcommand's module on first use, and turns library errors into exit 1."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMANDS)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        entry = COMMANDS.get(name)
        if entry is None:
            return None
        module, attr = entry[0].split(":")
        return _add_output_options(getattr(importlib.import_module(module), attr))

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        """The command list from COMMANDS, as click would print it, without importing them."""
        rows = [(name, COMMANDS[name][1]) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            with _SigtermAsInterrupt(), warnings.catch_warnings():
                warnings.showwarning = _library_warning
                return super().invoke(ctx)
        except OptionError as exc:
            path = f"{ctx.command_path} {ctx.invoked_subcommand}" if ctx.invoked_subcommand else ctx.command_path
            raise OneLineUsageError(str(exc), command_path=path) from None
        except SlicemapError as exc:
            if (ctx.obj or {}).get("verbosity", 0) > 1:  # -vv: where the error was raised
                logging.getLogger("slicemap").debug("the error below was raised here:", exc_info=True)
            raise click.ClickException(str(exc)) from None
        except KeyboardInterrupt as exc:
            terminated = isinstance(exc, Terminated)
            click.echo("slicemap: terminated" if terminated else "slicemap: interrupted", err=True)
            ctx.exit(143 if terminated else 130)
        except MemoryError:
            raise click.ClickException("out of memory; use a smaller --resolution") from None
        except OneLineUsageError:
            raise
        except click.UsageError as exc:
            raise OneLineUsageError(" ".join(exc.format_message().split()), exc.ctx) from None
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except Exception as exc:  # a bug: one line by default, the traceback with -v
            verbose = (ctx.obj or {}).get("verbosity", 0) > 0
            if verbose:
                raise
            raise click.ClickException(
                f"internal error: {type(exc).__name__}: {exc} (rerun with -v for the traceback)"
            ) from None


@click.group(cls=LazyGroup, epilog=EXIT_CODES)
@click.version_option(__version__, prog_name="slicemap")
@click.option("-v", "--verbose", count=True, help="More log output on stderr (-v: stage timings).")
@click.option("-q", "--quiet", is_flag=True, help="Only errors on stderr; no progress bars.")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: bool) -> None:
    """Voxelize 3D scenes into bit-packed slicemaps on headless OpenGL.

    A slicemap stores a W x H x D voxel grid as images: each pixel is a column of D voxels,
    one bit each, 32 to a uint32 channel. Files are OpenEXR (.exr, 32-bit UINT channels) or
    uint32 stacks (.npy, .u32) with a JSON sidecar; see docs/FORMAT.md.

    \b
    Examples:
      slicemap voxelize scene.glb -o scene.exr
      slicemap voxelize statue.obj --mode solid --resolution 512 -o statue.exr
      slicemap info scene.exr --json
    """
    ctx.obj = {}
    configure_output(ctx, verbose, quiet)


def main() -> None:  # pragma: no cover - console entry point
    cli(prog_name="slicemap")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(cli(prog_name="slicemap"))
