"""``slicemap volume`` as a library call: ``run_volume`` voxelizes a scene solid (or reads a solid
slicemap) and measures it, whole and per object; ``report`` is what the command prints."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

from ... import formats
from ...grid import Grid, fitted_summary
from ...slicemap import Slicemap
from ...timings import Timings
from .estimate import ObjectVolume, VolumeEstimate, estimate_volume, object_volumes, require_solid

log = logging.getLogger(__name__)


@dataclass(eq=False)
class VolumeRun:
    """What ``run_volume`` measured: the grid, the whole estimate and the per-object ones; for a
    scene its backend, watertightness and triangles, for a file its source; the timings
    (``timings.stages`` and ``total`` seconds)."""

    path: str
    is_scene: bool
    grid: Grid
    total: VolumeEstimate
    objects: list[ObjectVolume]
    timings: Timings
    seconds: float = 0.0
    facts: dict[str, Any] = field(default_factory=dict)


def run_volume(
    path: str,
    *,
    is_scene: bool,
    axis: str = "z",
    resolution: int = 256,
    bounds: Any = None,
    size: Any = None,
    voxel_size: float | None = None,
    grid_kind: str = "regular",
    backend: str = "gl",
    fmt: str | None = None,
    per_object: bool = True,
) -> VolumeRun:
    """Measure ``path``: a scene (``is_scene``) voxelized solid on ``backend`` on the grid along
    ``axis`` over ``bounds`` (default: the scene's), ``resolution``/``size``/``voxel_size`` as
    ``Grid.for_bounds`` takes them and fitted per column with ``grid_kind='fitted'``, each object
    also alone (``per_object``); or a solid slicemap file ('-': stdin; ``fmt`` when its
    extension does not say)."""
    start = time.perf_counter()
    timings = Timings()
    if is_scene:
        run = _measure_scene(path, axis, resolution, bounds, size, voxel_size, grid_kind, backend, per_object, timings)
    else:
        with timings.timed("read"):
            solid = formats.read(path, format=fmt)
        require_solid(solid, what="<stdin>" if path == "-" else path)
        with timings.timed("measure"):
            total = estimate_volume(solid)
        run = VolumeRun(path, False, solid.grid, total, [], timings, facts={"source": solid.meta.get("source", "")})
    run.seconds = time.perf_counter() - start
    return run


def _measure_scene(path: str, axis: str, resolution: int, bounds: Any, size: Any, voxel_size: float | None,
                   grid_kind: str, backend: str, per_object: bool, timings: Timings) -> VolumeRun:
    from ...scene import load_scene
    from ...voxelize import fit_grid, voxelize

    with timings.timed("load"):
        scene = load_scene(path)
    for warning in scene.warnings:
        log.warning("%s: %s", path, warning)
    open_objects = [o.name for o in scene.objects if not o.watertight]
    if open_objects:
        shown = ", ".join(open_objects[:5]) + (" ..." if len(open_objects) > 5 else "")
        log.warning("%s: not watertight (%s); their volumes are unreliable", path, shown)
    box = scene.bounds() if bounds is None else bounds
    grid = Grid.for_bounds(box, axis=axis, resolution=resolution, size=size, voxel_size=voxel_size)
    if grid_kind == "fitted":
        with timings.timed("fit"):
            grid = fit_grid(scene, grid, "solid")
    gl_ctx = None
    try:
        if backend == "gl":
            from ... import gl

            gl_ctx = gl.create_context()
        with timings.timed("voxelize"):
            solid: Slicemap = voxelize(scene, grid, mode="solid", backend=backend, ctx=gl_ctx)
        with timings.timed("measure"):
            total = estimate_volume(solid)
        objects: list[ObjectVolume] = []
        if per_object:
            with timings.timed("objects"):
                objects = object_volumes(scene, grid, backend=backend, ctx=gl_ctx, whole=solid,
                                         fitted=grid.is_fitted)
    finally:
        if gl_ctx is not None:
            gl.release_context(gl_ctx)
    facts = {"backend": backend, "watertight": not open_objects, "triangles": scene.triangle_count}
    return VolumeRun(path, True, grid, total, objects, timings, facts=facts)


def report(run: VolumeRun) -> dict[str, Any]:
    """The JSON-ready account of a run (what ``slicemap volume --json`` prints; its text form is
    drawn from this too)."""
    grid = run.grid
    out: dict[str, Any] = {"input": run.path, "kind": "scene" if run.is_scene else "slicemap"}
    out.update(run.facts)
    out.update(
        grid={"width": grid.width, "height": grid.height, "slices": grid.depth,
              "voxel_size": grid.voxel_size.tolist(),
              "fitted": fitted_summary(grid) if grid.is_fitted else None},
        **run.total.to_dict(),
        objects=[o.to_dict() for o in run.objects],
        seconds={k: round(v, 6) for k, v in run.timings.stages.items()} | {"total": round(run.seconds, 6)},
    )
    return out
