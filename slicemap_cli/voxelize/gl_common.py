"""What the two GL paths share: the shader folder, the columns and words geometry can reach, the
column-range texture of a fitted grid, and solid mode's last step.

``gl_raster`` (the rasterizer and logic-op blending) and ``gl_compute`` (the compute-shader
scan) both import this; ``gl_voxelizer.GLVoxelizer`` picks between them. No moderngl import:
GL objects come from the context (``gl``).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .. import gl
from ..bounds import column_bounds
from ..grid import WORD_BITS, Grid

#: The voxelization shaders: ``<pass>.<stage>.glsl`` (stage vert, frag, geom or comp) and the
#: ``<name>.common.glsl`` files they ``#include``.
SHADERS = Path(__file__).parent / "shaders"

#: Texture unit of a fitted grid's column ranges in conservative mode (the point pass reads
#: corners from unit 1).
RANGE_UNIT = 3

#: (u0, v0, u1, v1): the columns [u0, u1) x [v0, v1) a run works on.
Footprint = tuple[int, int, int, int]


def shader(name: str, defines: dict[str, Any] | None = None) -> str:
    """The text of ``shaders/<name>`` with ``defines`` and its includes (``gl.shader_source``)."""
    return gl.shader_source(SHADERS, name, defines)


def depth_words(vertices: np.ndarray, grid: Grid) -> tuple[int, int] | None:
    """Words [first, end) (at least one) that the vertices' depths reach, with a few slices
    to spare; None on fitted and perspective grids (see ``GLVoxelizer.word_span``)."""
    if not grid.is_affine or grid.column_range is not None or grid.eye_linear_ratio != 1.0 or not len(vertices):
        return None
    depth = vertices[:, 2]
    low, high = float(depth.min()), float(depth.max())
    if not (np.isfinite(low) and np.isfinite(high)):
        return None
    slack = 2.0 + 1e-3 * max(abs(low), abs(high), 1.0)
    first = min(max(int(np.floor(low - slack)) // WORD_BITS, 0), grid.words)
    end = min(max(int(np.floor(high + slack)) // WORD_BITS + 1, first), grid.words)
    if end <= first:
        end = min(first + 1, grid.words)
        first = end - 1
    return first, end


def footprint(vertices: np.ndarray, grid: Grid) -> Footprint:
    """(u0, v0, u1, v1): the columns [u0, u1) x [v0, v1) any fragment can reach (a pixel's
    centre or, conservative, its square must meet a triangle's bounding box)."""
    if not len(vertices):
        return 0, 0, 0, 0
    low, high = column_bounds(vertices[:, :2])
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        return 0, 0, grid.width, grid.height
    u0, v0 = (int(max(min(np.floor(x) - 1, n), 0)) for x, n in zip(low, (grid.width, grid.height)))
    u1, v1 = (int(max(min(np.ceil(x) + 2, n), 0)) for x, n in zip(high, (grid.width, grid.height)))
    return u0, v0, max(u1, u0), max(v1, v0)


def range_texture(ctx: Any, grid: Grid, unit: int) -> Any:
    """The whole grid's column ranges as an RG32F texture bound at ``unit``; empty columns
    (NaN) become (0, -1), so 'far > near' fails without relying on NaN handling."""
    texture = gl.column_range_texture(ctx, grid.column_range, empty=(0.0, -1.0))
    texture.use(location=unit)
    return texture


def repeat_top_parity(words: np.ndarray, end: int, footprint: Footprint) -> None:
    """Solid words above ``end`` (past the geometry's depth): every crossing lies below them,
    so each column repeats the parity of its slice ``32 end - 1``."""
    if 0 < end < len(words):
        rows, cols = slice(footprint[1], footprint[3]), slice(footprint[0], footprint[2])
        top = words[end - 1, rows, cols] >> np.uint32(WORD_BITS - 1)
        words[end:, rows, cols] = top * np.uint32(0xFFFFFFFF)
