"""The exact band distance on GL compute (``shaders/exact.comp.glsl``): one invocation per triangle,
atomic minimum of the float bits in an R32UI 3-D image, then a pass writing the nearest
triangle's index. float32 positions relative to the grid's origin; ``exact_cpu`` is the float64
reference. Returns None (the caller runs numba) when the grid exceeds the context's 3-D texture
size or the buffers its storage limit."""
from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from .. import gl
from ..grid import Grid

log = logging.getLogger(__name__)

SHADERS = Path(__file__).parent / "shaders"

#: Triangles per dispatch (bounds one dispatch's run time on a software rasterizer's watchdog).
BATCH = 1 << 16


def band_distance_gl(tri: np.ndarray, boxes: np.ndarray, grid: Grid, radius: float,
                     ctx: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(dist, ids) as ``exact_cpu.band_distance_cpu`` gives them, or None when GL cannot."""
    if ctx is None:
        with gl.context() as own:
            return band_distance_gl(tri, boxes, grid, radius, own)
    size3d = int(ctx.info.get("GL_MAX_3D_TEXTURE_SIZE", 0))
    storage = int(ctx.info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 0))
    if max(grid.width, grid.height, grid.depth) > size3d or tri.size * 4 > storage or boxes.size * 4 > storage:
        log.debug("exact distance: grid or mesh over the GL limits; numba instead")
        return None
    origin = grid.grid_to_world[:3, 3]
    local = np.ascontiguousarray((tri - origin).astype(np.float32).reshape(-1))
    resources = []
    try:
        tbuf = ctx.buffer(local)
        bbuf = ctx.buffer(np.ascontiguousarray(boxes.astype(np.int32).reshape(-1)))
        inf = np.full(grid.shape, np.inf, dtype=np.float32)
        dist_img = ctx.texture3d((grid.width, grid.height, grid.depth), 1, data=inf.view(np.uint32), dtype="u4")
        ids_img = ctx.texture3d((grid.width, grid.height, grid.depth), 1,
                                data=np.full(grid.shape, -1, dtype=np.int32), dtype="i4")
        resources += [tbuf, bbuf, dist_img, ids_img]
        tbuf.bind_to_storage_buffer(0)
        bbuf.bind_to_storage_buffer(1)
        dist_img.bind_to_image(0, read=True, write=True)
        ids_img.bind_to_image(1, read=False, write=True)
        axes = np.ascontiguousarray(grid.grid_to_world[:3, :3], dtype=np.float32)
        for ids in (0, 1):
            program = ctx.compute_shader(gl.shader_source(SHADERS, "exact.comp.glsl", {"IDS": ids}))
            resources.append(program)
            program["u_count"].value = len(tri)
            program["u_axes"].write(axes.T.tobytes())  # GLSL mat3 is column-major
            program["u_radius"].value = float(radius)
            for first in range(0, len(tri), BATCH):
                program["u_first"].value = first
                groups = -(-min(BATCH, len(tri) - first) // 64)
                program.run(groups, 1)
                ctx.memory_barrier()
            ctx.finish()
        dist = np.frombuffer(dist_img.read(), dtype=np.float32).reshape(grid.shape).copy()
        found = np.frombuffer(ids_img.read(), dtype=np.int32).reshape(grid.shape).copy()
    finally:
        gl.release(ctx, resources)
    return dist, found
