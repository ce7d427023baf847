"""``slicemap convert``: between our slicemap files and the formats other tools read."""
from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ..errors import FormatError
from ..io.paths import refuse_recorded_source
from . import options

if TYPE_CHECKING:
    from .. import exchange
    from ..slicemap import Slicemap

log = logging.getLogger("slicemap")

#: --mesh's choices: ``exchange.MESH_KINDS``, written here so that ``convert --help`` does not load
#: the formats (numpy); tests/test_cli_startup.py keeps the two equal.
MESH_KINDS = ("boxes", "marching-cubes")


def _all_writers() -> list[str]:
    """Every output format name, ours first, for errors."""
    from .. import exchange, formats

    return list(formats.registry) + [n for n in exchange.known_writers() if n != "ply-mesh"]


def _all_readers() -> list[str]:
    from .. import exchange, formats

    return list(formats.registry) + exchange.known_readers()


@click.command(short_help="Convert slicemaps to and from other voxel and mesh formats.")
@click.argument("source", metavar="IN", callback=options.stdin_input)
@click.argument("target", metavar="OUT", callback=options.stdout_output)
@click.option("-f", "--format", "fmt", default=None, metavar="NAME",
              help="OUT's format when its extension does not say it (or to override it): exr, npy, "
                   "u32 (ours); binvox, vox, dense (bool .npy), npz, ply, obj, glb, vdb, nvdb.")
@click.option("--from", "from_fmt", default=None, metavar="NAME",
              help="IN's format when its extension does not say it: exr, npy, u32, binvox, vox, "
                   "dense, npz, vdb.")
@click.option("--mesh", type=click.Choice(list(MESH_KINDS)), default=None,
              help="Mesh outputs (.obj, .glb; makes .ply a mesh instead of points): boxes, the "
                   "voxel cubes' outer faces (default); marching-cubes, a smooth surface "
                   "(needs scikit-image).")
@click.option("--resample", is_flag=True,
              help="Resample a grid OUT cannot carry (rotated, perspective, stretched voxels: "
                   ".binvox and .vox hold only axis-aligned cubes; fitted grids: .binvox, .vox, "
                   ".npz and dense hold one regular lattice) into an axis-aligned world grid, "
                   "nearest voxel centre. Without it such a grid is refused.")
@click.option("--voxel-size", type=float, default=None, callback=options.positive_float, metavar="S",
              help="Voxel edge of the --resample grid (default: the smallest voxel edge of IN).")
@click.option("--axis", type=click.Choice(["x", "y", "z"]), default="z", show_default=True,
              help="View axis of the grid that .binvox, .vox and dense inputs are read into, and "
                   "of the --resample grid.")
@click.option("--no-split", is_flag=True,
              help=".vox: refuse grids over 256 voxels per axis instead of splitting them into "
                   "several models.")
@click.option("--vdb", "vdb_kind", type=click.Choice(["fog", "level-set"]), default="fog", show_default=True,
              help=".vdb / .nvdb: fog, a 'density' grid of 1 in set voxels; level-set, a narrow-band "
                   "'surface' grid of the signed distance (the distance transform of the voxels).")
@click.option("--band", type=float, default=3.0, show_default=True, callback=options.positive_float,
              metavar="VOXELS", help="--vdb level-set: half-width of the narrow band in voxels.")
@options.json_option
@options.force_tty_option
def convert(
    source: str,
    target: str,
    fmt: str | None,
    from_fmt: str | None,
    mesh: str | None,
    resample: bool,
    voxel_size: float | None,
    axis: str,
    no_split: bool,
    vdb_kind: str,
    band: float,
    as_json: bool,
) -> None:
    """Convert IN to OUT, each format told by its extension (or --from / --format).

    \b
    Ours:    .exr, .npy (uint32 words + .json sidecar), .u32 (+ sidecar)
    Foreign: .binvox (read and write), .vox MagicaVoxel (read and write),
             --format dense (bool .npy, W x H x D; read and write), .npz (read and write),
             .ply voxel centres in world coordinates, .obj / .glb meshes (write),
             .vdb OpenVDB fog or level set (read and write), .nvdb NanoVDB (write)

    .binvox and .vox hold axis-aligned grids of cubic voxels only: other grids are refused
    unless --resample is given. Fitted slicemaps (--grid fitted) go to .ply points and .obj /
    .glb / .ply box meshes as they are; .binvox, .vox, .npz and dense need --resample, and
    marching cubes resamples them (with a notice). A .binvox is padded to a cube; a .vox keeps the box of the set
    voxels, split into models of at most 256 per axis. docs/CONVERT.md has each format's axis
    order.

    \b
    Examples:
      slicemap convert statue.exr statue_voxels.binvox
      slicemap convert tree.exr tree_voxels.vox --resample
      slicemap convert statue.exr statue_voxels.obj --mesh boxes
      slicemap convert statue.exr statue_dense.npy -f dense
      slicemap convert chair.binvox chair.exr
      slicemap convert statue.exr statue.vdb --vdb level-set
      slicemap convert statue.exr - -f ply | other-tool
      slicemap convert walk.json 'walk_{frame:04d}.vox'   (every frame of a sequence manifest)
    """
    from .. import exchange

    if voxel_size is not None and not resample:
        raise click.UsageError("--voxel-size sets the --resample grid; give --resample too")
    opts = exchange.Options(resample=resample, voxel_size=voxel_size, mesh=mesh, split=not no_split, axis=axis,
                            vdb=vdb_kind, band=band)
    from ..formats.manifest import looks_like_manifest

    if source != "-" and from_fmt is None and looks_like_manifest(source):
        _convert_sequence(source, target, fmt, mesh, opts, as_json)
        return

    ours_out, foreign_out = _output_format(target, fmt, mesh)
    if mesh is not None and foreign_out not in ("obj", "glb", "ply-mesh"):
        raise click.UsageError(f"--mesh applies to .obj, .glb and .ply outputs, not {foreign_out or ours_out}")

    options.no_overwrite({"IN": source}, {"OUT": target})
    # A bar on a terminal (not with -q), shown from the start and driven by the encoder's own
    # progress: big .obj / .vox / .ply outputs take tens of seconds to encode. Closing it erases it.
    with options.progress_bar(f"converting {Path(source).name}") as progress:
        total = exchange.base.Meter.TOTAL
        progress(0, total)
        slicemap, read_as = _read(source, from_fmt, opts, target)
        refuse_recorded_source("OUT", target, str(slicemap.meta.get("source") or ""),
                               str(slicemap.meta.get("source_sha256") or ""), f"IN {source!r}")
        summary = _write(slicemap, target, fmt, ours_out, foreign_out, replace(opts, progress=progress))
        progress(total, total)
    written, wrote_as, before, count, slicemap = summary
    if target != "-":
        if slicemap.grid is before:
            log.info("%s (%s) -> %s (%s): %s, %d voxels set", source, read_as, written, wrote_as,
                     before.describe(), count)
        else:
            log.info("%s (%s) -> %s (%s): resampled to %s, %d voxels set (%d in %s)", source, read_as,
                     written, wrote_as, slicemap.grid.describe(), slicemap.count(), count, source)
    if as_json:
        options.emit_json({
            "input": source,
            "input_format": read_as,
            "output": str(written),
            "output_format": wrote_as,
            "input_grid": [before.width, before.height, before.depth],
            "voxels_set": count,
            **({"palette": opts.report["palette"]} if "palette" in opts.report else {}),
        })


def _write(slicemap: Slicemap, target: str, fmt: str | None, ours_out: str | None, foreign_out: str | None,
           opts: exchange.Options) -> tuple[Any, str, Any, int, Slicemap]:
    """Write OUT; returns (path written, format name, IN's grid, IN's count, what was written)."""
    from .. import exchange, formats
    from ..exchange.grids import prepare

    before, count = slicemap.grid, slicemap.count()
    if ours_out is not None:
        slicemap = prepare(slicemap, opts, target)
        written = formats.write(slicemap, target, format=fmt)
        wrote_as = ours_out
    else:
        assert foreign_out is not None
        write_opts = opts
        if opts.resample:  # resampled once, here, so that the summary can count what the file holds
            slicemap = prepare(slicemap, opts, target)
            write_opts = replace(opts, resample=False, voxel_size=None)
        written = exchange.write(slicemap, target, format=foreign_out, options=write_opts)
        wrote_as = foreign_out
    return written, wrote_as, before, count, slicemap


def _output_format(target: str, fmt: str | None, mesh: str | None) -> tuple[str | None, str | None]:
    """(our format name, None) or (None, exchange name) for OUT; FormatError when unknown."""
    from .. import exchange, formats

    if fmt is not None:
        name = fmt.lower().lstrip(".")
        if name in formats.registry:
            if target == "-" and formats.registry[name].write_bytes is None:
                streams = ", ".join(f.extension for f in formats.registry.values() if f.write_bytes is not None)
                raise click.UsageError(f"OUT '-' (stdout): .{name} cannot be streamed, its grid lives in a "
                                       f"sidecar file; streams: {streams} and every foreign format")
            return name, None
        foreign = exchange.name_for(target, fmt, mesh=mesh)
        if foreign is not None and foreign in exchange.writers:
            return None, foreign
        raise FormatError(f"unknown output format {fmt!r} (known: {', '.join(_all_writers())})")
    if target == "-":
        raise click.UsageError("OUT '-' (stdout) has no extension to tell the format; pass --format")
    suffix = Path(target).suffix.lower()
    if suffix[1:] in formats.registry:
        return suffix[1:], None
    foreign = exchange.name_for(target, mesh=mesh)
    if foreign is not None and foreign in exchange.writers:
        return None, foreign
    shown = f"'{suffix}'" if suffix else "(no extension)"
    raise FormatError(
        f"{target}: unknown output format {shown} (known: "
        f"{', '.join('.' + n for n in formats.registry)}, .binvox, .vox, .npz, .ply, .obj, .glb, .vdb, .nvdb; "
        f"--format dense for a bool .npy); pass --format"
    )


def _read(source: str, from_fmt: str | None, opts: exchange.Options,
          target_name: str = "OUT") -> tuple[Slicemap, str]:
    """Read IN through our formats or the exchange registry; returns (slicemap, format name)."""
    from .. import exchange, formats

    if from_fmt is not None:
        name = from_fmt.lower().lstrip(".")
        if name in formats.registry:
            return formats.read(source, format=name), name
        foreign = exchange.name_for(source, from_fmt)
        if foreign is not None and foreign in exchange.readers:
            return exchange.read(source, format=foreign, options=opts), foreign
        raise FormatError(f"unknown input format {from_fmt!r} (known: {', '.join(_all_readers())})")
    if source == "-":  # stdin: ours, told apart by magic number
        slicemap = formats.read(source)
        return slicemap, "stdin"
    suffix = Path(source).suffix.lower()
    from ..scene import EXTENSIONS as SCENE_EXTENSIONS

    if suffix in SCENE_EXTENSIONS and exchange.name_for(source) not in exchange.readers:
        raise FormatError(
            f"{source}: is a scene ({suffix}); convert reads voxel files. Voxelize it straight into "
            f"{target_name}: slicemap voxelize {source} -o {target_name}")
    if suffix[1:] in formats.registry:
        return formats.read(source), suffix[1:]
    foreign = exchange.name_for(source)
    if foreign is not None and foreign in exchange.readers:
        return exchange.read(source, format=foreign, options=opts), foreign
    shown = f"'{suffix}'" if suffix else "(no extension)"
    raise FormatError(
        f"{source}: unknown input format {shown} (known: "
        f"{', '.join('.' + n for n in formats.registry)}, .binvox, .vox, .npz, .vdb; --from dense "
        f"for a bool .npy); pass --from"
    )


def _convert_sequence(source: str, target: str, fmt: str | None, mesh: str | None, opts: Any, as_json: bool) -> None:
    """IN a sequence manifest (voxelize --frames): every frame converted to OUT's {frame} pattern."""
    from ..errors import OptionError
    from ..formats.manifest import read_manifest

    seq = read_manifest(source)
    if "{frame" not in target:
        raise OptionError(f"OUT {target}: a sequence converts to one file per frame; name a pattern with "
                          f"{{frame}}, e.g. out_{{frame:04d}}{Path(target).suffix or '.exr'}")
    try:
        targets = [target.format(frame=f["frame"]) for f in seq.frames]
    except (KeyError, IndexError, ValueError) as exc:
        raise OptionError(f"OUT {target}: not a pattern with only {{frame}} in it ({exc})") from None
    frames = [str(seq.frame_path(f)) for f in seq.frames]
    options.no_overwrite({"IN": [source] + frames}, {"OUT": targets})
    results = []
    with options.progress_bar(f"converting {len(frames)} frames") as progress:
        for k, (frame, out) in enumerate(zip(frames, targets)):
            ours_out, foreign_out = _output_format(out, fmt, mesh)
            slicemap, read_as = _read(frame, None, opts, out)
            written, wrote_as, _, count, _ = _write(slicemap, out, fmt, ours_out, foreign_out, opts)
            results.append({"input": frame, "output": str(written), "output_format": wrote_as, "voxels_set": count})
            progress(k + 1, len(frames))
    log.info("%s: %d frames -> %s", source, len(results), target)
    if as_json:
        options.emit_json({"input": source, "frames": results})
