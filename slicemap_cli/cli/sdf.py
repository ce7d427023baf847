"""``slicemap sdf``: the signed distance field of a scene or a slicemap."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from . import options

#: Output extensions (``exchange.sdf_files.FIELD_FORMATS``; tests/test_sdf.py keeps them equal).
FIELD_FORMATS = (".npy", ".exr", ".vdb", ".nvdb")


def band_value(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    """--band: a positive number of voxels, or 'all'."""
    if value is None or str(value).lower() == "all":
        return None
    try:
        band = float(value)
    except ValueError:
        raise click.BadParameter(f"{value!r} is neither a number of voxels nor 'all'") from None
    if not band > 0 or band != band or band == float("inf"):
        raise click.BadParameter(f"must be a positive number of voxels or 'all', got {value}")
    return band


@click.command(short_help="Signed distance field of a scene (exact) or of a slicemap's voxels.")
@click.argument("path", metavar="SCENE|SLICEMAP")
@click.option("-o", "--output", required=True, metavar="PATH", callback=options.file_only,
              help="Output: .npy (float32 [i, j, k] + .json sidecar), .exr (one FLOAT channel per "
                   "slice), .vdb (OpenVDB level set), .nvdb (NanoVDB).")
@click.option("--band", default="3", show_default=True, callback=band_value, metavar="VOXELS|all",
              help="Half-width of the narrow band in voxels; beyond it the value is +-band (the VDB "
                   "background). 'all': every voxel holds its distance.")
@click.option("--robust", is_flag=True,
              help="Scene: signs from the three-axis parity vote (meshes that are not watertight).")
@options.grid_options
@options.view_options
@click.option("--backend", type=click.Choice(["gl", "cpu"]), default="cpu", show_default=True,
              help="Scene: where the solid voxelization and the exact distances run (GL compute, or numba).")
@options.format_option
@options.json_option
@click.pass_context
def sdf(ctx: click.Context, path: str, output: str, band: float | None, robust: bool, backend: str,
        fmt: str | None, as_json: bool, **grid_opts: Any) -> None:
    """Signed distance at every voxel centre within --band voxels of the surface, negative
    inside, in world units (float32).

    A scene (.glb, .gltf, .obj, .ply): the exact distance to its nearest triangle, the sign from
    its solid voxelization on the same grid (--robust for open meshes); the grid is fitted to the
    scene grown by band + 1 voxels (--bounds is exact). A slicemap file (.exr, .npy, .u32): the
    exact Euclidean distance transform of its set voxels (zero level on the faces between set and
    clear voxels). Perspective and fitted grids are refused (resample them with convert).

    \b
    Examples:
      slicemap sdf creature.obj -r 128 -o creature_sdf.vdb
      slicemap sdf creature.obj --band all -r 64 -o creature_sdf.npy
      slicemap sdf creature_solid.exr -o creature_bits_sdf.exr
    """
    from ..effects.sdf import report as sdf_report, run_sdf
    from ..scene import EXTENSIONS

    if Path(output).suffix.lower() not in FIELD_FORMATS:
        raise click.UsageError(f"-o {output}: the extension must be one of {', '.join(FIELD_FORMATS)}")
    is_scene = Path(path).suffix.lower() in EXTENSIONS and fmt is None
    if robust and not is_scene:
        raise click.UsageError("--robust applies to a scene (a slicemap's bits are already solid)")
    options.no_overwrite({"SCENE|SLICEMAP": path}, {"-o": output})  # with a .npy's .json sidecar

    def make_grid(scene: Any) -> Any:
        from ..effects.sdf.run import padded_bounds

        bounds = grid_opts.get("bounds")
        if bounds is None:
            bounds = padded_bounds(scene.bounds(), grid_opts["resolution"], band)
        return options.build_grid(scene.vertices, bounds, grid_opts)

    quiet = ctx.find_root().obj.get("quiet", False)
    with options.progress_bar(f"distance field of {Path(path).name}", enabled=not quiet) as progress:
        run = run_sdf(path, output, is_scene=is_scene, make_grid=make_grid, band=band, backend=backend,
                      robust=robust, fmt=fmt, progress=progress)
    summary = sdf_report(run)
    if as_json:
        options.emit_json(summary)
    elif not quiet:
        click.echo(f"{path} -> {', '.join(summary['output'])}: {summary['grid']['width']} x "
                   f"{summary['grid']['height']} x {summary['grid']['slices']}, "
                   f"{summary['voxels_in_band']} voxels in the band, {summary['source']} distances "
                   f"({summary['distance_path']})", err=True)
