"""``slicemap check``: voxelize with GL and with the CPU oracle, and say whether they agree."""
from __future__ import annotations

import importlib
import logging
import time
from typing import Any

import click

from . import options

log = logging.getLogger("slicemap")

#: --show's default: ``voxelize.check.SHOW``, written here so that ``check --help`` does not load
#: the oracles (numba); tests/test_cli_startup.py keeps the two equal.
SHOW = 10


@click.command(short_help="Check the GL voxelization of a scene against the CPU oracle.")
@click.argument("scene_path", metavar="SCENE")
@click.option("--mode", type=click.Choice(["surface", "solid", "conservative"]), default="surface",
              show_default=True,
              help="surface/solid: compare with the CPU rules outside the tie mask. conservative: "
                   "recall and precision against the exact triangle/box test.")
@click.option("-n", "--show", type=int, default=SHOW, show_default=True, callback=options.non_negative,
              metavar="N", help="How many disagreeing voxels to list.")
@options.grid_options
@options.view_options
@options.grid_kind_option
@options.json_option
def check(scene_path: str, mode: str, show: int, axis: str, resolution: int, bounds: Any, size: Any,
          voxel_size: float | None, grid_kind: str, as_json: bool, **view: Any) -> None:
    """Voxelize SCENE on GL and with the CPU oracle on the same grid, and compare.

    \b
    surface, solid: the GL result must follow the CPU rules on every voxel outside the tie
      mask (voxels two correct implementations may decide either way, e.g. a pixel centre on
      an edge); prints voxels compared, ties excluded and disagreements (must be 0). surface
      also prints how many voxels of the exact conservative set it leaves out (its holes).
    conservative: every voxel whose closed box touches a triangle must be set; prints recall
      (must be 1.0) and precision against the exact triangle/box test.

    Exit 0 when the mode's claim holds, 1 when it does not (the first disagreeing voxels are
    listed with their world positions).

    \b
    Examples:
      slicemap check tree.glb
      slicemap check statue.obj --mode solid -r 256
      slicemap check room.gltf --mode conservative -r 128 --json
      slicemap check tree.glb --mode conservative --grid fitted -r 128
    """
    from .. import gl
    from ..grid import fitted_summary
    from ..scene import load_scene
    from ..voxelize.check import check as run_check

    vox = importlib.import_module("slicemap_cli.voxelize")  # the module, not the re-exported function
    scene = load_scene(scene_path)
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    grid_opts = dict(view, axis=axis, resolution=resolution, size=size, voxel_size=voxel_size, bounds=bounds)
    grid = options.build_grid(scene.used_vertices(), scene.bounds() if bounds is None else bounds, grid_opts)
    if grid_kind == "fitted":
        grid = vox.fit_grid(scene, grid, mode)
    start = time.perf_counter()
    with gl.context() as gl_ctx:
        slicemap = vox.voxelize(scene, grid, mode=mode, backend="gl", ctx=gl_ctx)
    seconds_gl = time.perf_counter() - start
    from ..voxelize.prepare import triangle_corners

    vertices, faces = vox.grid_triangles(scene, grid)
    report = run_check(triangle_corners(vertices, faces), grid, slicemap.words, mode, show)
    report = {"input": scene_path, "grid": [grid.width, grid.height, grid.depth],
              "fitted": fitted_summary(grid),
              "triangles": scene.triangle_count, "seconds_gl": seconds_gl} | report
    if as_json:
        options.emit_json(report)
    else:
        click.echo(render_text(report))
    if not report["ok"]:
        if mode == "conservative":
            reason = f"{report['missed']} voxels touched by a triangle are not set (recall {report['recall']:.6f})"
        else:
            reason = f"{report['disagreements']} voxels differ from the CPU rules outside the tie mask"
        click.echo(f"slicemap: check failed: {reason}", err=True)
        raise click.exceptions.Exit(1)


def _voxel_lines(voxels: list[dict[str, Any]], names: tuple[str, str]) -> list[str]:
    lines = []
    for v in voxels:
        world = ", ".join(f"{x:.6g}" for x in v["world"])
        lines.append(f"  ({v['i']}, {v['j']}, {v['k']}) at ({world}): "
                     f"{names[0]} {v[names[0]]}, {names[1]} {v[names[1]]}")
    return lines


def render_text(report: dict[str, Any]) -> str:
    w, h, d = report["grid"]
    lines = [
        f"scene:         {report['input']} ({report['triangles']} triangles)",
        f"grid:          {w} x {h} x {d} voxels, mode {report['mode']}",
        f"time:          GL {report['seconds_gl']:.3f} s, CPU oracle {report['seconds_cpu']:.3f} s",
    ]
    if report["mode"] == "conservative":
        lines += [
            f"voxels set:    {report['set']} (exact triangle/box test: {report['set_exact']})",
            f"recall:        {report['recall']:.6f} ({report['missed']} missed)",
            f"precision:     {report['precision']:.6f} ({report['extra']} extra)",
        ]
        if report["first_missed"]:
            lines.append("first missed voxels (i, j, k):")
            lines += _voxel_lines(report["first_missed"], ("gl", "exact"))
    else:
        lines += [
            f"compared:      {report['voxels']} voxels, {report['ties']} ties excluded",
            f"disagreements: {report['disagreements']} outside the ties "
            f"({report['disagreements_in_ties']} inside), GL set {report['set']}, CPU set {report['set_cpu']}",
        ]
        holes = report.get("holes")
        if holes is not None:
            lines.append(f"holes:         {holes['holes']} of the {holes['set_exact']} voxels a triangle "
                         f"touches are not set (recall {holes['recall']:.4f} against the exact test)")
        if report["first_disagreements"]:
            lines.append("first disagreeing voxels (i, j, k):")
            lines += _voxel_lines(report["first_disagreements"], ("gl", "cpu"))
    lines.append(f"result:        {'ok' if report['ok'] else 'FAILED'}: {report['claim']}")
    return "\n".join(lines)
