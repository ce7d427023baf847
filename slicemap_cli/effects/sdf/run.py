"""``run_sdf``: scene or slicemap in, distance-field file out (see ``slicemap_cli.sdf``)."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from ... import formats
from ...exchange.sdf_files import write_field
from ...grid import Grid
from ...sdf import DistanceField, distance_from_bits, signed_distance
from ...timings import Timings

log = logging.getLogger(__name__)


@dataclass(eq=False)
class SdfRun:
    """What ``run_sdf`` made: the field, the files written, the timings."""

    path: str
    is_scene: bool
    field: DistanceField
    written: list[Path]
    timings: Timings
    backend: str = ""
    seconds: float = 0.0
    facts: dict[str, Any] = field(default_factory=dict)


def padded_bounds(bounds: np.ndarray, resolution: int, band: Optional[float]) -> np.ndarray:
    """The scene's box grown by band + 1 voxels of ``resolution`` on the longest side, so that the
    band outside the surface lies in the grid."""
    lo, hi = np.asarray(bounds, dtype=np.float64)
    margin = ((band or 3.0) + 1.0) * float((hi - lo).max()) / resolution
    return np.stack([lo - margin, hi + margin])


def run_sdf(
    path: str,
    output: str,
    *,
    is_scene: bool,
    make_grid: Callable[[Any], Grid],
    band: Optional[float] = 3.0,
    backend: str = "cpu",
    robust: bool = False,
    fmt: str | None = None,
    progress: Any = None,
) -> SdfRun:
    """The distance field of ``path`` written to ``output`` (.npy, .exr, .vdb, .nvdb).

    ``make_grid(scene)`` gives the grid of a scene; a slicemap file keeps its own grid.
    """
    start = time.perf_counter()
    timings = Timings()
    facts: dict[str, Any] = {}
    if is_scene:
        from ...scene import load_scene

        with timings.timed("load"):
            scene = load_scene(path, compute_watertight=not robust)
        for warning in scene.warnings:
            log.warning("%s: %s", path, warning)
        open_objects = [o.name for o in scene.objects if not o.watertight]
        if open_objects and not robust:
            log.warning("%s: not watertight (%s): signs may be wrong from an open surface on; --robust votes "
                        "over three axes", path, ", ".join(open_objects[:5]))
        grid = make_grid(scene)
        facts["triangles"] = int(len(scene.faces))
        gl_ctx = None
        try:
            if backend == "gl":
                from ... import gl

                gl_ctx = gl.create_context()
            result = signed_distance(scene, grid, band=band, backend=backend, robust=robust, ctx=gl_ctx,
                                     timings=timings, progress=progress)
        finally:
            if gl_ctx is not None:
                from ... import gl

                gl.release_context(gl_ctx)
    else:
        with timings.timed("read"):
            slicemap = formats.read(path, format=fmt)
        with timings.timed("distance"):
            result = distance_from_bits(slicemap, band)
    with timings.timed("write"):
        written = write_field(result, output)
    run = SdfRun(path, is_scene, result, written, timings, backend if is_scene else "bits", facts=facts)
    run.seconds = time.perf_counter() - start
    return run


def report(run: SdfRun) -> dict[str, Any]:
    """The --json summary."""
    f = run.field
    grid = f.grid
    in_band = f.in_band
    values = f.values[in_band]
    return {
        "input": run.path,
        "kind": "scene" if run.is_scene else "slicemap",
        "source": f.source,
        "distance_path": f.meta.get("distance_path", "bits"),
        "output": [str(p) for p in run.written],
        "grid": {"width": grid.width, "height": grid.height, "slices": grid.depth,
                 "voxel_size": [float(v) for v in grid.voxel_size]},
        "band_voxels": f.band,
        "band_width": f.band_width,
        "voxels_in_band": int(in_band.sum()),
        "inside_voxels": int((f.values < 0).sum()),
        "min": float(values.min()) if values.size else None,
        "max": float(values.max()) if values.size else None,
        "seconds": round(run.seconds, 4),
        "stages": {k: round(v, 4) for k, v in run.timings.stages.items()},
        **run.facts,
    }
