"""The compute-shader path of the GL voxelizer (GL 4.3+: storage buffers, image atomics).

One invocation per triangle tests the pixel centres (surface, solid: ``scan.comp.glsl``) or the
columns (conservative: ``conservative.comp.glsl``) of its bounding box and sets bits in an
R32UI array image with atomics; triangles too large for one invocation are queued and run
again one workgroup each (the shaders' ``LARGE`` variant). Solid mode then turns toggles into
spans (``prefix.comp.glsl``). The footprint goes through in bands of rows, each image at most
``COMPUTE_IMAGE_BYTES``; every band visits all triangles and keeps only its own rows.

``ComputePath.run`` says False, with the words all zero, when the grid or mesh exceeds the
context's limits or a run reached outside the image: ``GLVoxelizer`` then takes the
rasterizer path.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from .. import gl
from ..grid import Grid
from ..timings import Timings
from .gl_common import RANGE_UNIT, Footprint, range_texture, repeat_top_parity, shader

log = logging.getLogger(__name__)

#: Largest image the compute paths write at once: the footprint goes through in bands of
#: rows within it. The image and its readback copy are the memory beyond the words (a streamed
#: band stays near its budget); 128 MiB bands were as fast as 640 MiB ones at 2048^3.
COMPUTE_IMAGE_BYTES = 128 * 2**20


class ComputePath:
    """Compute programs of one context, and the banded run that uses them."""

    def __init__(self, ctx: Any, limits: dict[str, int]) -> None:
        self.ctx = ctx
        self.limits = limits
        self._programs: dict[tuple, Any] = {}

    def run(
        self,
        words: np.ndarray,
        vertices: np.ndarray,
        faces: np.ndarray,
        grid: Grid,
        mode: str,
        footprint: Footprint,
        span: tuple[int, int],
        timings: Timings,
        resident: tuple[Any, Any] | None = None,
    ) -> bool:
        """Voxels of words [span[0], span[1]) through compute shaders into ``words``; False
        (``words`` all zero) where the rasterizer path is to be used instead. ``resident``:
        (vertex buffer, index buffer) already on the GPU (an animated frame posed there), used
        instead of uploading ``vertices`` and ``faces``, which then only give the sizes."""
        layers = span[1] - span[0]
        size = (footprint[2] - footprint[0], footprint[3] - footprint[1])
        if min(size) <= 0:
            return True
        fitted = grid.column_range is not None  # its ranges go in one texture of the whole grid
        band = min(max(1, COMPUTE_IMAGE_BYTES // (size[0] * layers * 4)), size[1])
        if not self.fits(vertices, faces, grid, (size[0], band), layers):
            return False
        programs = self.programs(mode, fitted)
        ctx = self.ctx
        resources = []
        try:
            if fitted:
                resources.append(range_texture(ctx, grid, RANGE_UNIT))
            with timings.timed("upload"):
                if resident is None:
                    vbo = ctx.buffer(np.ascontiguousarray(vertices, dtype=np.float32))
                    ibo = ctx.buffer(faces)
                    resources += [vbo, ibo]
                else:
                    vbo, ibo = resident
                queue = ctx.buffer(reserve=4 * (2 + len(faces)))
                image = ctx.texture_array((size[0], band, layers), 1, dtype="u4")
                resources += [queue, image]
            block = None
            for v0 in range(footprint[1], footprint[3], band):
                rows = min(band, footprint[3] - v0)
                with timings.timed("upload"):
                    gl.clear_texture(image)
                    queue.write(np.zeros(2, dtype=np.uint32))
                with timings.timed("raster"):
                    overflow = self._scan_band(programs, (vbo, ibo, queue, image), faces, grid, mode,
                                               (footprint[0], v0), (size[0], rows), span, timings, fitted)
                if overflow:
                    log.debug("a compute run reached outside the image: using the rasterizer path")
                    words[:] = 0
                    return False
                with timings.timed("readback"):
                    block = self._read_band(words, image, block, grid, footprint, v0, rows, span, band)
            if mode == "solid":
                repeat_top_parity(words, span[1], footprint)
        finally:
            for resource in reversed(resources):
                resource.release()
        return True

    def fits(self, vertices: np.ndarray, faces: np.ndarray, grid: Grid, image: tuple[int, int], layers: int) -> bool:
        """True when an image of ``image`` (width, rows) x ``layers``, the mesh's storage
        buffers and (fitted) the grid's range texture are within the context's limits."""
        info = self.ctx.info
        storage = int(info.get("GL_MAX_SHADER_STORAGE_BLOCK_SIZE", 0))
        fitted = grid.column_range is not None
        return not (max(image) > self.limits["max_texture_size"]
                    or (fitted and max(grid.width, grid.height) > self.limits["max_texture_size"])
                    or layers > int(info.get("GL_MAX_ARRAY_TEXTURE_LAYERS", 0))
                    or max(faces.nbytes, vertices.nbytes, 4 * len(faces) + 8) > storage)

    def programs(self, mode: str, fitted: bool) -> list[Any]:
        """[small triangles] of ``mode``; ``large`` makes the queued large ones' program when a
        run first queues some (most scenes never do: a compile saved per process), and solid
        mode's prefix program is kept as ('prefix',)."""
        programs = [self.program(mode, 0, fitted)]
        if mode == "solid" and ("prefix",) not in self._programs:
            self._programs[("prefix",)] = self.ctx.compute_shader(shader("prefix.comp.glsl"))
        return programs

    def program(self, mode: str, large: int, fitted: bool) -> Any:
        """The scan program of ``mode`` for small (0) or queued large (1) triangles, made on first use."""
        key = ("compute", mode, large, fitted)
        if key not in self._programs:
            if mode == "conservative":
                source = shader("conservative.comp.glsl", {"LARGE": large, "FITTED": int(fitted)})
            else:
                source = shader("scan.comp.glsl",
                                {"LARGE": large, "SOLID": int(mode == "solid"), "FITTED": int(fitted)})
            self._programs[key] = self.ctx.compute_shader(source)
        return self._programs[key]

    def _scan_band(self, programs: list[Any], resources: tuple[Any, Any, Any, Any], faces: np.ndarray, grid: Grid,
                   mode: str, origin: tuple[int, int], size: tuple[int, int], span: tuple[int, int],
                   timings: Timings, fitted: bool) -> int:
        """Run every triangle over the band of ``size`` (width, rows) at ``origin``, then the
        large ones, then (solid) the prefix; returns the overflow count (0: all bits landed)."""
        ctx = self.ctx
        vbo, ibo, queue, image = resources
        v0, rows = origin[1], size[1]
        vbo.bind_to_storage_buffer(0)
        ibo.bind_to_storage_buffer(1)
        queue.bind_to_storage_buffer(2)
        image.bind_to_image(0, read=True, write=True)

        def prepared(program: Any) -> Any:
            program["u_origin"].value = origin
            program["u_size"].value = size
            program["u_layers"].value = span[1] - span[0]
            program["u_first_word"].value = span[0]
            program["u_grid"].value = (float(grid.width), float(grid.height))
            program["u_depth"].value = grid.depth
            if mode != "conservative":
                program["u_eye_ratio"].value = grid.eye_linear_ratio
            if fitted:
                program["u_range"].value = RANGE_UNIT
            return program

        small = prepared(programs[0])
        small["u_count"].value = len(faces)
        groups = -(-len(faces) // 64)
        with timings.gpu_timed(ctx, f"{mode} compute rows {v0}+{rows}"):
            gl.dispatch(small, min(groups, 65535), -(-groups // 65535))
        ctx.memory_barrier()
        overflow, large = np.frombuffer(queue.read(size=8), dtype=np.uint32)
        if large:
            queued = prepared(self.program(mode, 1, fitted))
            with timings.gpu_timed(ctx, f"{mode} compute rows {v0}+{rows}, {int(large)} large triangles"):
                gl.dispatch(queued, min(int(large), 65535), -(-int(large) // 65535))
            ctx.memory_barrier()
            overflow = np.frombuffer(queue.read(size=4), dtype=np.uint32)[0]
        if mode == "solid" and not overflow:
            prefix = self._programs[("prefix",)]
            prefix["u_size"].value = size
            prefix["u_layers"].value = span[1] - span[0]
            with timings.gpu_timed(ctx, f"prefix rows {v0}+{rows}"):
                gl.dispatch(prefix, -(-size[0] // 8), -(-rows // 8))
            ctx.memory_barrier()
        gl.finish(ctx)
        return overflow

    @staticmethod
    def _read_band(words: np.ndarray, image: Any, block: np.ndarray | None, grid: Grid, footprint: Footprint,
                   v0: int, rows: int, span: tuple[int, int], band: int) -> np.ndarray | None:
        """Copy the band's image into the words (straight in when it is the whole grid);
        returns the readback buffer, made on first use, for the next band."""
        width = footprint[2] - footprint[0]
        if (width, rows) == (grid.width, grid.height):
            image.read_into(words[span[0] : span[1]])
            return block
        if block is None:
            block = np.empty((span[1] - span[0], band, width), dtype=np.uint32)
        image.read_into(block)
        words[span[0] : span[1], v0 : v0 + rows, footprint[0] : footprint[2]] = block[:, :rows]
        return block
