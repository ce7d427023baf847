"""``slicemap volume``: volume, centroid and error bound of closed objects."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from . import options



@click.command(short_help="Volume and centroid of closed objects, with an error bound.")
@click.argument("path", metavar="SCENE_OR_SLICEMAP", callback=options.stdin_input)
@options.grid_options
@options.grid_kind_option
@options.backend_option
@options.format_option
@click.option("--per-object/--no-per-object", default=True, show_default=True,
              help="For a scene: also voxelize each object alone and report its volume.")
@options.json_option
@options.force_tty_option
@click.pass_context
def volume(
    ctx: click.Context,
    path: str,
    axis: str,
    resolution: int,
    bounds: Any,
    size: Any,
    voxel_size: float | None,
    grid_kind: str,
    backend: str,
    fmt: str | None,
    per_object: bool,
    as_json: bool,
) -> None:
    """Estimate the volume of SCENE_OR_SLICEMAP: a scene (.glb, .gltf, .obj, .ply), voxelized
    solid here, or a solid slicemap file (.exr, .npy, .u32, '-' for stdin).

    Volume = set voxels x voxel volume. Centroid = mean of the set voxel centres (uniform
    density). The error bound counts the boundary voxels (set voxels with a clear 26-neighbour
    plus clear voxels with a set one) times the voxel volume; it holds where the surface is flat
    at the scale of three voxels. Meant for closed (watertight) objects: parity filling is wrong
    in columns that cross an open surface, and the command warns about those objects.

    For a scene each object is also voxelized alone on the same grid (--no-per-object skips it).
    A slicemap file carries no per-object split.

    Fitted slicemaps (--grid fitted, or a fitted file) work the same way: a voxel of column
    (i, j) has the base voxel's volume times (far - near) / D, and the error bound also counts
    the depths a column's range leaves out where a neighbouring column's voxels reach them
    (docs/FORMAT.md, "Fitted grids"). With --grid fitted each object is fitted on its own.

    \b
    Examples:
      slicemap volume statue.obj
      slicemap volume statue.obj -r 1024 --json
      slicemap volume statue.obj --grid fitted
      slicemap voxelize statue.obj --mode solid -o statue.exr && slicemap volume statue.exr
    """
    from ..effects.volume import report as volume_report, run_volume
    from ..scene import EXTENSIONS

    is_scene = path != "-" and Path(path).suffix.lower() in EXTENSIONS and fmt is None
    run = run_volume(path, is_scene=is_scene, axis=axis, resolution=resolution, bounds=bounds, size=size,
                     voxel_size=voxel_size, grid_kind=grid_kind, backend=backend, fmt=fmt, per_object=per_object)
    report = volume_report(run)
    if as_json:
        options.emit_json(report)
    else:
        click.echo(render_text(report))


def _vec(values: Any) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in values) + ")" if values is not None else "-"


def render_text(report: dict[str, Any]) -> str:
    g = report["grid"]
    how = (f"scene, voxelized solid on {report['backend']}" if report["kind"] == "scene"
           else "solid slicemap")
    rel = report["relative_error_bound"]
    lines = [
        f"file:        {report['input']} ({how})",
        f"grid:        {g['width']} x {g['height']} x {g['slices']} voxels of {g['voxel_size'][0]:.6g}"
        + (", depth fitted per column" if g.get("fitted") else ""),
        f"volume:      {report['volume']:.6g} +- {report['error_bound']:.3g}"
        + (f" ({100 * rel:.3g}%)" if rel is not None else ""),
        f"centroid:    {_vec(report['centroid'])}",
        f"voxels:      {report['voxels']} set, {report['boundary_voxels']} on the boundary",
    ]
    if report["objects"]:
        width = max(len(o["name"]) for o in report["objects"])
        lines.append(f"objects:     {len(report['objects'])}")
        for o in report["objects"]:
            flag = "" if o["watertight"] else "  (open: unreliable)"
            lines.append(f"  {o['id']:>4}  {o['name']:<{width}}  {o['volume']:.6g} +- {o['error_bound']:.3g}"
                         f"  centroid {_vec(o['centroid'])}{flag}")
    return "\n".join(lines)
