"""Options shared by several commands, written once and stacked as decorators.

Like the command modules, this one imports no library module that loads numpy: the callbacks
and helpers import what they use when they run.
"""
from __future__ import annotations

import json
import logging
import math
import sys
from contextlib import contextmanager
from typing import Any, Callable, Iterator

import click

from ..timings import Stages

F = Callable[..., Any]

log = logging.getLogger("slicemap")


# -- option callbacks (click's ``callback=``): each checks one kind of value, and is used by
#    every option that takes that kind --------------------------------------------------------


def positive_int(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and value < 1:
        raise click.BadParameter(f"must be a positive integer, got {value}")
    return value


def grid_columns(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """A positive number of grid columns, at most the grid's limit per axis."""
    from ..grid import MAX_DIMENSION

    positive_int(ctx, param, value)
    if value is not None and value > MAX_DIMENSION:
        raise click.BadParameter(f"{value} exceeds the limit of {MAX_DIMENSION}")
    return value


def positive_float(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not value > 0:
        raise click.BadParameter(f"must be a positive number, got {value}")
    return value


def non_negative(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value < 0:
        raise click.BadParameter(f"must be >= 0, got {value}")
    return value


def non_negative_triple(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and min(value) < 0:
        raise click.BadParameter(f"needs three non-negative numbers, got {' '.join(map(str, value))}")
    return value


def unit_interval(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not 0.0 <= value <= 1.0:
        raise click.BadParameter(f"must be between 0 and 1, got {value}")
    return value


def rgb_color(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not all(0.0 <= c <= 1.0 for c in value):
        raise click.BadParameter(f"needs three numbers in 0..1 (R G B), got {' '.join(map(str, value))}")
    return value


def nonzero_direction(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not any(value):
        raise click.BadParameter("must not be the zero vector")
    return value


def view_direction(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and (not all(math.isfinite(c) for c in value) or not any(value)):
        raise click.BadParameter(f"needs three finite numbers, not all zero, got {' '.join(map(str, value))}")
    return value


def distinct_eye_and_look_at(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """On both --eye and --look-at: whichever comes second refuses the first's point."""
    other = ctx.params.get("look_at" if param.name == "eye" else "eye")
    if value is not None and other is not None and tuple(map(float, value)) == tuple(map(float, other)):
        raise click.UsageError(f"--eye and --look-at must be two different points, got {' '.join(map(str, value))} "
                               "for both")
    return value


def grid_size(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and min(value) < 1:
        raise click.BadParameter(f"W H D must be positive integers, got {' '.join(map(str, value))}")
    return value


def box_bounds(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is None:
        return None
    lo, hi = value[:3], value[3:]
    if any(h < l for l, h in zip(lo, hi)):
        raise click.BadParameter("needs XMIN YMIN ZMIN XMAX YMAX ZMAX with each max >= its min")
    if any(h == l for l, h in zip(lo, hi)):
        raise click.BadParameter("is an empty box (zero extent on an axis): each max must be greater than its min")
    return (lo, hi)


def slice_count(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and (value < 32 or value % 32):
        raise click.BadParameter(f"must be a positive multiple of 32, got {value}")
    return value


def bias_slices(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not value >= 0:
        raise click.BadParameter(f"must be a number of slices >= 0, got {value}")
    return value


def spot_fov(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    from ..effects.light import MAX_SPOT_FOV

    if value is not None and not 0.0 < value <= MAX_SPOT_FOV:
        raise click.BadParameter(f"must be between 0 and {MAX_SPOT_FOV:g} degrees, got {value}")
    return value


#: A perspective grid's --fov must be under this (degrees); a camera's under 180.
MAX_GRID_FOV = 179.0


def grid_fov(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not 0.0 < value < MAX_GRID_FOV:
        raise click.BadParameter(f"must be between 0 and {MAX_GRID_FOV:g} degrees, got {value}")
    return value


def camera_fov(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if not 0.0 < value < 180.0:
        raise click.BadParameter(f"must be between 0 and 180 degrees, got {value}")
    return value


def refractive_index(ctx: click.Context, param: click.Parameter, value: float) -> float:
    if not value >= 1.0:
        raise click.BadParameter(f"must be at least 1 (glass is about 1.5), got {value}")
    return value


def medium_coefficients(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """Three finite numbers >= 0 (R G B per world unit), or None."""
    if value is not None and not all(math.isfinite(v) and v >= 0 for v in value):
        raise click.BadParameter(f"needs three finite numbers >= 0 (R G B), got {' '.join(map(str, value))}")
    return value


def phase_asymmetry(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """A Henyey-Greenstein g in -0.99..0.99 (|g| = 1 is a delta), or None."""
    if value is not None and not (math.isfinite(value) and abs(value) <= 0.99):
        raise click.BadParameter(f"must be between -0.99 and 0.99, got {value}")
    return value


def image_size(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if min(value) < 1 or max(value) > 16384:
        raise click.BadParameter(f"W H must be integers in 1..16384, got {' '.join(map(str, value))}")
    return value


# -- file names: one rule for every command's inputs and outputs ------------------------------
#    '-' works for every output that can stream and is refused by name for the others; binary
#    never goes to a terminal and '-' is never read from one, unless --force-tty.


def _label(param: click.Parameter) -> str:
    """How a message names a parameter: '-o' for an option, 'OUT' for an argument."""
    if isinstance(param, click.Argument):
        return param.human_readable_name
    return param.opts[0]


def claim_stdout(ctx: click.Context, who: str) -> None:
    """Record that ``who`` ('--json', '-o -') writes to stdout; a second claimant is a usage error."""
    first = ctx.meta.setdefault("slicemap.stdout", who)
    if first != who:
        raise click.UsageError(f"{first} and {who} both write to stdout; pick one")


def _set_force_tty(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    from ..io.registry import allow_terminal

    allow_terminal(bool(value))
    return value


def force_tty_option(f: F) -> F:
    """--force-tty: the one flag that lets binary output reach a terminal and '-' be read from one."""
    from ..io.registry import FORCE_TTY_FLAG

    return click.option(FORCE_TTY_FLAG, is_flag=True, is_eager=True, expose_value=False,
                        callback=_set_force_tty,
                        help="Write binary data to stdout even on a terminal, and read '-' from a terminal.")(f)


def stdout_output(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """An output that can stream: '-' is stdout, refused at once on a terminal."""
    if value == "-":
        from ..io.registry import check_stdout

        check_stdout()
        claim_stdout(ctx, f"{_label(param)} -")
    return value


def stdin_input(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """An input that can be '-' (stdin): refused at once when stdin is a terminal."""
    if value == "-":
        from ..io.registry import check_stdin

        check_stdin()
    return value


def file_only(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """An output that cannot stream: '-' is refused by name instead of making a file called '-'."""
    if value == "-":
        raise click.BadParameter("writes a file; '-' (stdout) is not supported here, give a file name")
    return value


def picture_path(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """A picture: .png or .jpg/.jpeg by its extension, or '-' for a PNG on stdout."""
    from pathlib import Path

    from ..io.png import PICTURE_SUFFIXES

    if value is None:
        return value
    if value == "-":
        return stdout_output(ctx, param, value)
    if Path(value).suffix.lower() not in PICTURE_SUFFIXES:
        raise click.BadParameter(f"writes a picture: give a {', '.join(PICTURE_SUFFIXES)} file name, or '-' "
                                 f"for PNG on stdout, not {value!r}")
    return value


def sequence_picture_path(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """-o of a command that writes one picture or a sequence's animated one (.gif too): the
    name is checked by ``picture_output`` once the command knows which."""
    from pathlib import Path

    from ..io.png import ANIMATION_SUFFIXES

    if value is None or value == "-" or Path(value).suffix.lower() not in ANIMATION_SUFFIXES:
        return picture_path(ctx, param, value)
    return value


def picture_output(output: str, sequence: bool) -> None:
    """The one picture-output rule (``io.png.picture_output_problem``) as a usage error."""
    from ..io.png import picture_output_problem

    problem = picture_output_problem(output, sequence)
    if problem is not None:
        raise click.UsageError(problem)


def volume_mesh_path(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    from pathlib import Path

    from ..effects.cull import VOLUME_FORMATS

    file_only(ctx, param, value)
    if value is not None and Path(value).suffix.lower() not in VOLUME_FORMATS:
        raise click.BadParameter(f"give a .ply or .obj file name, not {value!r}")
    return value


def montage_slices(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is None:
        return None
    from ..effects.view import parse_slices
    from ..errors import SlicemapError

    try:
        parse_slices(value)  # syntax only; the range is checked against the file
    except SlicemapError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


# -- option groups -----------------------------------------------------------------------------


def grid_options(f: F) -> F:
    """--axis, --resolution, --bounds, --size, --voxel-size."""
    decorators = [
        click.option("--axis", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
                     help="View direction: columns run along this world axis, slice 0 at its minimum."),
        click.option("-r", "--resolution", type=int, default=256, show_default=True, callback=positive_int,
                     help="Voxels on the longest side of the bounds (cubic voxels)."),
        click.option("--bounds", type=float, nargs=6, default=None, callback=box_bounds,
                     metavar="XMIN YMIN ZMIN XMAX YMAX ZMAX",
                     help="World box to voxelize (default: the scene's bounds). Exact: no padding."),
        click.option("--size", type=int, nargs=3, default=None, callback=grid_size, metavar="W H D",
                     help="Grid size in voxels; voxels stretch to fill the bounds exactly."),
        click.option("--voxel-size", type=float, default=None, callback=positive_float, metavar="S",
                     help="Cubic voxel edge in world units (instead of --resolution)."),
    ]
    for decorator in reversed(decorators):
        f = decorator(f)
    return f


def view_options(f: F) -> F:
    """--view-dir/--up (orthographic, any direction) and --eye/--look-at/--fov/--near/--far
    /--slice-spacing (perspective)."""
    decorators = [
        click.option("--view-dir", type=float, nargs=3, default=None, callback=view_direction, metavar="DX DY DZ",
                     help="Orthographic view along this direction, fitted to the scene (instead of --axis)."),
        click.option("--up", type=float, nargs=3, default=None, metavar="UX UY UZ",
                     help="Up direction of a --view-dir or --eye view (default +z, or +y when looking along z)."),
        click.option("--eye", type=float, nargs=3, default=None, callback=distinct_eye_and_look_at, metavar="X Y Z",
                     help="Perspective grid from this point (a spot or point light); needs --look-at."),
        click.option("--look-at", type=float, nargs=3, default=None, callback=distinct_eye_and_look_at,
                     metavar="X Y Z", help="Point the perspective grid looks at."),
        click.option("--fov", type=float, default=60.0, show_default=True, callback=grid_fov, metavar="DEG",
                     help="Vertical field of view of a perspective grid."),
        click.option("--near", type=float, default=None, callback=positive_float,
                     help="Near distance of a perspective grid (default: fitted to the scene)."),
        click.option("--far", type=float, default=None, callback=positive_float,
                     help="Far distance of a perspective grid (default: fitted to the scene)."),
        click.option("--slice-spacing", type=click.Choice(["linear", "ndc"]), default="linear", show_default=True,
                     help="Perspective slices uniform in eye depth (linear) or in GPU depth (ndc)."),
    ]
    for decorator in reversed(decorators):
        f = decorator(f)
    return f


def grid_kind_option(f: F) -> F:
    """--grid regular|fitted (the value arrives as ``grid_kind``)."""
    return click.option(
        "--grid", "grid_kind", type=click.Choice(["regular", "fitted"]), default="regular", show_default=True,
        help="regular: every column's D slices span the grid's whole depth. fitted: a depth pre-pass "
             "gives each column its own near and far, so its D slices cover just its geometry "
             "(every mode; the file stores the ranges, see docs/FORMAT.md).",
    )(f)


def build_grid(points: Any, bounds: Any, options: dict[str, Any]) -> Any:
    """The grid the grid and view options describe, fitted to ``points`` (N, 3) or ``bounds``."""
    from ..grid import Grid

    eye, look_at, view_dir = options.get("eye"), options.get("look_at"), options.get("view_dir")
    if (eye is None) != (look_at is None):
        raise click.UsageError("--eye and --look-at go together")
    if eye is not None and view_dir is not None:
        raise click.UsageError("use either --view-dir (orthographic) or --eye/--look-at (perspective)")
    if (options.get("near") is not None or options.get("far") is not None) and eye is None:
        raise click.UsageError("--near and --far apply to perspective grids (--eye/--look-at)")
    size, resolution = options.get("size"), options.get("resolution", 256)
    if eye is not None:
        if options.get("voxel_size") is not None or options.get("bounds") is not None:
            raise click.UsageError("--voxel-size and --bounds do not apply to perspective grids")
        return Grid.for_perspective(eye, look_at, options.get("fov", 60.0), up=options.get("up"),
                                    near=options.get("near"), far=options.get("far"), points=points,
                                    resolution=resolution, size=size,
                                    spacing=options.get("slice_spacing", "linear"))
    if view_dir is not None:
        fit = points
        if bounds is not None:
            lo, hi = (list(map(float, b)) for b in bounds)
            fit = [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        return Grid.for_view(fit, view_dir, up=options.get("up"), resolution=resolution, size=size,
                             voxel_size=options.get("voxel_size"))
    if options.get("up") is not None:
        raise click.UsageError("--up applies to --view-dir and --eye views")
    return Grid.for_bounds(bounds, axis=options.get("axis", "z"), resolution=resolution, size=size,
                           voxel_size=options.get("voxel_size"))


def camera_options(eye_default: str, look_at_default: str, fov: float = 40.0,
                   size_help: str = "Image size in pixels.") -> Callable[[F], F]:
    """--eye, --look-at, --up, --fov, --size of the commands that render from a camera; each
    command says what its default framing is."""

    def decorate(f: F) -> F:
        decorators = [
            click.option("--eye", type=float, nargs=3, default=None, callback=distinct_eye_and_look_at,
                         metavar="X Y Z", help=f"Camera position (default: {eye_default})."),
            click.option("--look-at", type=float, nargs=3, default=None, callback=distinct_eye_and_look_at,
                         metavar="X Y Z",
                         help=f"Point the camera looks at (default: {look_at_default})."),
            click.option("--up", type=float, nargs=3, default=(0.0, 1.0, 0.0), show_default=True, metavar="X Y Z",
                         help="Camera up direction."),
            click.option("--fov", type=float, default=fov, show_default=True, callback=camera_fov, metavar="DEG",
                         help="Camera vertical field of view."),
            click.option("--size", type=int, nargs=2, default=(800, 600), show_default=True,
                         callback=image_size, metavar="W H", help=size_help),
        ]
        for decorator in reversed(decorators):
            f = decorator(f)
        return f

    return decorate


def light_options(direction_help: str, position_help: str, spot: bool = False) -> Callable[[F], F]:
    """--light-dir (a directional light, the direction its light travels) and --light-pos (a light
    at a point), and with ``spot`` --light-target and --light-fov (a spot light's aim and angle);
    each command says what its lights are and their defaults."""

    def decorate(f: F) -> F:
        decorators = [
            click.option("--light-dir", type=float, nargs=3, default=None, callback=nonzero_direction,
                         metavar="DX DY DZ", help=direction_help),
            click.option("--light-pos", type=float, nargs=3, default=None, metavar="X Y Z", help=position_help),
        ]
        if spot:
            decorators += [
                click.option("--light-target", type=float, nargs=3, default=None, metavar="X Y Z",
                             help="With --light-pos: the point the spot aims at [default: the scene's centre]."),
                click.option("--light-fov", type=float, default=None, callback=spot_fov, metavar="DEG",
                             help="With --light-pos: the spot's full angle [default: just enough for the scene]."),
            ]
        for decorator in reversed(decorators):
            f = decorator(f)
        return f

    return decorate


def light_resolution_option(default: int, help: str) -> Callable[[F], F]:
    """--light-resolution N: the light grid's columns (each command says how they are laid out)."""
    return click.option("--light-resolution", type=int, default=default, show_default=True, callback=grid_columns,
                        metavar="N", help=help)


def one_light(light_dir: Any, light_pos: Any, positional: str) -> None:
    """Refuse --light-dir together with --light-pos (``positional``: what a light at a point is)."""
    if light_dir is not None and light_pos is not None:
        raise click.UsageError(f"give --light-dir (directional) or --light-pos ({positional}), not both")


def no_overwrite(inputs: dict[str, Any], outputs: dict[str, Any]) -> None:
    """Refuse, before any work, a command line whose outputs include one of its inputs.

    ``inputs`` and ``outputs`` map what names a file on the command line (``"SCENE"``,
    ``"--slicemap"``, ``"-o"``) to its path, or to a list of paths, or None when not given.
    Side files come along (a slicemap's .json sidecar, a .gltf's buffers). Every command calls
    this once; the rule itself is ``io.paths.refuse_overwrite``.
    """
    from ..io.paths import refuse_overwrite
    from ..io.side_files import side_files

    def expand(table: dict[str, Any], reading: bool) -> list[tuple[str, Any]]:
        named: list[tuple[str, Any]] = []
        for label, value in table.items():
            for path in (value if isinstance(value, (list, tuple)) else [value]):
                named += side_files(label, path, reading)
        return named

    refuse_overwrite(expand(inputs, True), expand(outputs, False))


def report_bytes(obj: Any) -> bytes:
    """A report written to a file: indented JSON, one trailing newline."""
    from ..io.jsonvalues import json_default

    return (json.dumps(obj, indent=2, default=json_default) + "\n").encode("utf-8")


def backend_option(f: F) -> F:
    return click.option(
        "--backend", type=click.Choice(["gl", "cpu"]), default="gl", show_default=True,
        help="gl: headless EGL OpenGL (llvmpipe or a GPU driver). cpu: the same rules in numba.",
    )(f)


def allow_external_uris_option(f: F) -> F:
    return click.option(
        "--allow-external-uris", is_flag=True,
        help="Let a glTF read buffers named by absolute paths or ../ outside its folder "
             "(network and file: URIs stay refused).",
    )(f)


def _json_to_stdout(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value:
        claim_stdout(ctx, "--json")
    return value


def json_option(f: F) -> F:
    return click.option("--json", "as_json", is_flag=True, callback=_json_to_stdout,
                        help="Print one JSON object on stdout.")(f)


def format_option(f: F) -> F:
    return click.option("-f", "--format", "fmt", default=None, metavar="EXT",
                        help="File format (exr, npy, u32) when the extension does not say.")(f)


def emit_json(obj: Any) -> None:
    """One JSON object on stdout, for pipelines."""
    from ..io.jsonvalues import json_default

    click.echo(json.dumps(obj, indent=None, sort_keys=False, default=json_default))


class _ClearBarLine(logging.Filter):
    """On the handlers of our loggers while a bar is drawn: a record about to be written first
    clears the bar's line, so the log line starts at column 0 (the bar redraws at its next step)."""

    def __init__(self, bar: "TerminalBar") -> None:
        super().__init__()
        self.bar = bar

    def filter(self, record: logging.LogRecord) -> bool:
        self.bar.clear()
        return True


class TerminalBar:
    """A click progress bar on stderr that gives its line back: log lines written while it is
    drawn start on a clean line, and ``close`` erases the bar instead of leaving a finished one
    for the next line to be appended to."""

    _LOGGERS = ("slicemap", "slicemap_cli")

    def __init__(self, length: int, label: str, **kwargs: Any) -> None:
        self.file = sys.stderr
        self.bar = click.progressbar(length=length, label=label, file=self.file, **kwargs)
        self.bar.__enter__()
        self._filter = _ClearBarLine(self)
        self._handlers = [h for name in self._LOGGERS for h in logging.getLogger(name).handlers]
        for handler in self._handlers:
            handler.addFilter(self._filter)

    def update(self, steps: int, item: Any = None) -> None:
        if item is None:
            self.bar.update(steps)
        else:
            self.bar.update(steps, item)

    def clear(self) -> None:
        """Erase the bar's line; the bar draws itself again at its next update."""
        self.file.write("\r\x1b[K")
        self.file.flush()
        self.bar._last_line = None  # click skips a redraw of an unchanged line

    def close(self) -> None:
        for handler in self._handlers:
            handler.removeFilter(self._filter)
        self.file.write("\r\x1b[K\x1b[?25h")  # erase the bar, show the cursor click hid
        self.file.flush()


@contextmanager
def progress_bar(label: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A ``progress(done, total)`` callback drawing a bar on stderr, only on a terminal."""
    ctx = click.get_current_context(silent=True)
    quiet = bool(ctx and ctx.find_root().obj and ctx.find_root().obj.get("quiet"))
    if not enabled or quiet or not sys.stderr.isatty():
        yield lambda done, total: None
        return
    state: dict[str, Any] = {}

    def update(done: int, total: int) -> None:
        if "bar" not in state:
            if total <= 1:
                return
            state["bar"] = TerminalBar(total, label)
            state["shown"] = 0
        state["bar"].update(done - state["shown"])
        state["shown"] = done

    try:
        yield update
    finally:
        if "bar" in state:
            state["bar"].close()


class StageTimer(Stages):
    """Seconds per stage of a command, and a bar on stderr (on a terminal, not with -q) that
    advances as each stage ends and names it.

    ``timer(stage, work)`` runs ``work()`` and records its time; ``timer.step(stage)`` only
    advances the bar; ``timer.close()`` ends the bar (an error closes it too, so the error line
    starts on a line of its own). The library's ``run_<effect>`` functions take one as their
    ``stages``.
    """

    def __init__(self, label: str, stages: int) -> None:
        super().__init__()
        self._bar: Any = None
        ctx = click.get_current_context(silent=True)
        quiet = bool(ctx and ctx.find_root().obj and ctx.find_root().obj.get("quiet"))
        if not quiet and sys.stderr.isatty():
            self._bar = TerminalBar(stages, label, item_show_func=lambda stage: stage)

    def step(self, stage: str) -> None:
        if self._bar is not None:
            self._bar.update(1, stage)

    def close(self) -> None:
        if self._bar is not None:
            bar, self._bar = self._bar, None
            bar.close()


def samples_option(default: int, cost: str) -> Callable[[F], F]:
    """``--samples N``: rays per pixel on an s x s grid (``effects.supersample``)."""
    def check(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
        root = math.isqrt(value) if value >= 1 else 0
        if root * root != value:
            raise click.BadParameter(f"must be a square number of samples per pixel (1, 4, 9, 16 ...), got {value}")
        return value

    return click.option("--samples", type=int, default=default, show_default=True, callback=check, metavar="N",
                        help="Samples per pixel, on an s x s grid in each pixel and averaged: smooth "
                             f"edges (1: one ray per pixel). {cost}")


def time_options(f: F) -> F:
    """--time, --frames, --fps, --animation."""
    f = click.option("--animation", default=None, metavar="NAME|INDEX",
                     help="Which glTF animation --time/--frames play (default: the first; info SCENE lists them).")(f)
    f = click.option("--fps", type=float, default=24.0, show_default=True, callback=positive_float,
                     help="Frames per second for frame numbers in --frames ('...f').")(f)
    f = click.option("--frames", "frames_spec", default=None, metavar="START:END:STEP",
                     help="A sequence: times from START to END (inclusive) every STEP seconds, or frame numbers "
                          "with 'f' on any part (0:47:1f at --fps); parts left out are the clip's start, end and one frame. "
                          "-o names a pattern with {frame} (walk_{frame:04d}.exr); a manifest walk.json lists them.")(f)
    f = click.option("--time", "at_time", type=float, default=None, metavar="SECONDS",
                     help="Pose an animated glTF at this time (clamped into the clip, with a warning).")(f)
    return f

