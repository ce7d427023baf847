"""Animated frames voxelized one after another on one grid, the geometry resident.

``FrameVoxelizer(rig, grid, mode, backend, ctx)`` keeps a rig's rest geometry where its backend
works: on GL, storage buffers uploaded once (rest positions and joint weights, joint indices
and morph ranges, morph deltas, the faces) and a pose compute shader (``pose.comp.glsl``) that
writes each frame's grid coordinates into the vertex buffer both GL paths read; on the CPU, the
numba posing kernel (``scene.posing``). Per frame only the matrix table (each entry already
multiplied by the grid's world -> grid matrix, float32 3x4 rows; in a uniform block where it
fits) and the morph weights go to the GPU: ``bytes_per_frame`` says how many. The frame's box
(the voxelizers' footprint and word span) comes from its known world extent (the sequence's
bounds), grown by the float32 error bound; without one, the pose pass reduces it on the GPU
(24 bytes reset, read back before the voxelizers run), so no vertex is posed on the CPU per
frame either way. A frame where an
object's node starts or stops mirroring (its determinant changes sign: ``Rig.faces_at``) also
rewrites that object's faces, winding reversed, in the resident face buffer (counted too).

A frame whose geometry reaches outside the grid's columns (``inside`` False: it must be
clipped), and grids the resident path does not cover (fitted), take the static route instead:
the posed ``Scene`` through ``voxelize``. Perspective grids are resident on GL when nothing needs
clipping at the eye: the matrix table then has the grid's 4th row too, and the pose pass divides
by it; the frame's box comes from its world extent where every corner of that lies in front of
the eye, else from the pose pass's reduction, which then also finds the least q (a frame with
a vertex nearer than half the grid's near distance takes the static route). Results equal voxelizing the posed
mesh as a static scene (outside the tie mask: float32 posing on the GPU).

``objects`` (rig object indices) voxelizes only those objects' faces (their faces alone go up,
in that order: an opacity layer of ``shadow``, the selected objects of ``refract``), and
``frame(pose, grid=...)`` takes another grid of the same kind for one frame (a light that moves
with its node gives a light grid per frame): the rig stays resident, only the matrices change.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..grid import Grid
from ..scene.rig import Pose, Rig
from ..slicemap import Slicemap
from ..timings import Timings
from .api import check_request, voxelize
from .gl_common import shader
from .gl_voxelizer import GLVoxelizer
from .prepare import CLIP_MARGIN


_EMPTY_BOUNDS = np.array([0xFFFFFFFF] * 3 + [0] * 3, dtype=np.uint32).tobytes()


def _from_ordered(values: np.ndarray) -> np.ndarray:
    """The floats whose order-preserving uint images (``ordered`` in pose.comp.glsl) these are."""
    values = np.asarray(values, dtype=np.uint32)
    bits = np.where(values & 0x80000000, values & 0x7FFFFFFF, ~values)
    return bits.astype(np.uint32).view(np.float32).astype(np.float64)


class FrameVoxelizer:
    """Frames of one rig on one grid (see the module doc)."""

    def __init__(self, rig: Rig, grid: Grid, mode: str, backend: str, ctx: Any = None,
                 timings: Timings | None = None, objects: Sequence[int] | None = None) -> None:
        check_request(grid, mode, backend)
        self.rig, self.grid, self.mode, self.backend, self.ctx = rig, grid, mode, backend, ctx
        self.timings = timings if timings is not None else Timings()
        self.resident = _resident_grid(grid, backend)
        self.objects = list(range(len(rig.objects))) if objects is None else [int(k) for k in objects]
        self._subset = objects is not None
        spans = [(rig.objects[k].first_face, rig.objects[k].face_count) for k in self.objects]
        self.faces = (rig.faces if not self._subset else
                      np.concatenate([rig.faces[a:a + n] for a, n in spans] + [np.zeros((0, 3), rig.faces.dtype)]))
        self._offsets = np.cumsum([0] + [n for _, n in spans])[:-1]  # each object's first row in self.faces
        self.bytes_once = 0
        self.bytes_per_frame = 0
        self.resident_frames = 0
        self._gl: dict[str, Any] = {}
        self._flips = np.zeros(len(rig.objects), dtype=bool)  # the winding the face buffer holds
        self._reach: tuple[float, float] | None = None  # |rest| and |delta| at most (the error bound)
        if backend == "gl" and self.resident and ctx is not None and ctx.version_code >= 430:
            self._upload()

    def _upload(self) -> None:
        rig, ctx = self.rig, self.ctx
        n = len(rig.rest)
        floats = np.empty((n, 11), dtype=np.float32)
        floats[:, :3], floats[:, 3:] = rig.rest, rig.influence
        ints = np.empty((n, 11), dtype=np.int32)
        ints[:, :8], ints[:, 8:] = rig.joints, rig.morph
        deltas = rig.deltas.astype(np.float32) if len(rig.deltas) else np.zeros((1, 3), np.float32)
        faces = np.ascontiguousarray(self.faces, dtype=np.uint32)
        with self.timings.timed("upload"):
            self._gl = {
                "posed": ctx.buffer(reserve=max(12 * n, 12)),
                "floats": ctx.buffer(floats), "ints": ctx.buffer(ints), "deltas": ctx.buffer(deltas),
                "faces": ctx.buffer(faces if len(faces) else np.zeros((1, 3), np.uint32)),
                "matrices": ctx.buffer(reserve=max(64 * len(rig.slots), 64)),
                "weights": ctx.buffer(reserve=max(4 * rig.morph_target_count, 4)),
                "bounds": ctx.buffer(reserve=28),  # min x, y, z, max x, y, z (+ min q, perspective)
            }
        used = np.flatnonzero((rig.influence != 0).any(axis=0))
        self._influences = int(used[-1]) + 1 if len(used) else 1
        self.bytes_once = floats.nbytes + ints.nbytes + deltas.nbytes + faces.nbytes

    def _program(self, projective: bool) -> tuple[Any, bool]:
        """(the pose pass for an orthographic or a perspective grid, compiled on first use; does
        it read the matrix table from a uniform block?) The table goes in a uniform block where
        it fits this GL's limit (faster loads)."""
        key = "program_projective" if projective else "program"
        rows = (4 if projective else 3) * max(len(self.rig.slots), 1)
        uniform = 16 * rows <= int(self.ctx.info.get("GL_MAX_UNIFORM_BLOCK_SIZE", 16384))
        if key not in self._gl:
            defines = {"UNIFORM_MATRICES": int(uniform), "MATRIX_ROWS": rows, "PROJECTIVE": int(projective)}
            self._gl[key] = self.ctx.compute_shader(shader("pose.comp.glsl", defines))
        return self._gl[key], uniform

    def release(self) -> None:
        for value in self._gl.values():
            value.release()
        self._gl = {}

    def grid_matrices(self, pose: Pose, grid: Grid | None = None) -> np.ndarray:
        """(M, 4, 4) float64: the pose's matrix table followed by world -> grid."""
        return np.einsum("ij,mjk->mik", (grid or self.grid).world_to_grid, pose.matrices)

    def frame(self, pose: Pose, extent: np.ndarray | None = None, grid: Grid | None = None) -> Slicemap:
        """The voxels of ``pose`` on ``grid`` (default the voxelizer's). ``extent`` (2, 3): the
        frame's exact world bounds where known (``sequence_bounds``); on GL the frame's box then
        comes from it (grown by the float32 posing's error bound), else the pose pass reduces it
        on the GPU and it is read back (a sync before the voxelizers); the CPU backend needs it
        (None: the static route)."""
        grid = self.grid if grid is None else grid
        check_request(grid, self.mode, self.backend)
        resident = _resident_grid(grid, self.backend)
        words = None
        if resident and self._gl and np.isfinite(pose.matrices).all() and np.isfinite(pose.weights).all():
            words = self._gl_frame(pose, grid, extent)
        elif self.backend == "cpu" and resident and extent is not None and self._grid_extent(extent, grid) is not None:
            words = self._cpu_frame(pose, grid)
        if words is None:
            return voxelize(self.static_scene(pose), grid, self.mode, self.backend, self.ctx, self.timings)
        self.resident_frames += 1
        meta = {"source": self.rig.source.rsplit("/", 1)[-1], "source_sha256": self.rig.sha256,
                "objects": [self.rig.objects[k].name for k in self.objects], "backend": self.backend,
                "time": pose.time}
        return Slicemap(words, grid, self.mode, meta)

    def static_scene(self, pose: Pose) -> Any:
        """The posed ``Scene`` of the voxelizer's objects (what the static route voxelizes)."""
        scene = self.rig.scene_at(pose)
        if not self._subset:
            return scene
        from ..scene.model import Scene, SceneObject

        objects, rows, start = [], [], 0
        for k in self.objects:
            o = scene.objects[k]
            rows.append(np.arange(o.first_face, o.first_face + o.face_count))
            objects.append(SceneObject(o.id, o.name, start, o.face_count, o.base_color, o.opacity, o.alpha_mode,
                                       o.watertight))
            start += o.face_count
        keep = np.concatenate(rows + [np.zeros(0, np.int64)])
        return Scene(scene.vertices, scene.faces[keep], scene.face_object[keep], objects, scene.source,
                     scene.sha256, [])

    def _grid_extent(self, extent: np.ndarray, grid: Grid) -> np.ndarray | None:
        """Grid-space bounds (2, 3) of the world box ``extent``; None when it reaches outside
        the columns' clip margin (that frame must be clipped: the static route)."""
        lo, hi = np.asarray(extent, dtype=np.float64)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        uvw = grid.to_grid(corners)
        return self._inside(uvw.min(axis=0), uvw.max(axis=0), grid)

    def _inside(self, low: np.ndarray, high: np.ndarray, grid: Grid) -> np.ndarray | None:
        """(2, 3) float32 grid-space box, or None when it is not finite or reaches outside the
        columns' clip margin."""
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            return None
        margin = CLIP_MARGIN * 0.5
        if (low[:2] < -margin).any() or high[0] > grid.width + margin or high[1] > grid.height + margin:
            return None
        return np.stack([low, high]).astype(np.float32)

    def _gl_frame(self, pose: Pose, grid: Grid, extent: np.ndarray | None = None) -> np.ndarray | None:
        gl_state, ctx = self._gl, self.ctx
        projective = not grid.is_affine
        known = self._known_box(pose, grid, extent) if extent is not None else None
        near = float(grid.view.get("near", 0.0)) if projective else 0.0
        if known is None and projective and not near > 0.0:
            return None  # the static route's clipping distance depends on every vertex
        self.bytes_per_frame = self._pose_pass(pose, self.grid_matrices(pose, grid), projective, reduce=known is None)
        n = len(self.rig.rest)
        if known is not None:
            box = known
        else:  # the box the pose pass reduced (and, perspective, its least q: nothing to clip?)
            with self.timings.timed("bounds"):
                ordered = _from_ordered(np.frombuffer(gl_state["bounds"].read(28 if projective else 24), dtype=np.uint32))
            if projective and not ordered[6] >= 0.5 * near * (1.0 + 1e-5):  # (float32 q: a hair's margin)
                return None
            box = self._inside(*ordered[:6].reshape(2, 3), grid)
        if box is None:
            return None
        voxelizer = GLVoxelizer.of(ctx)
        return voxelizer.run_resident((gl_state["posed"], gl_state["faces"]), (n, len(self.faces)), box,
                                      grid, self.mode, self.timings)

    def _pose_pass(self, pose: Pose, table: np.ndarray, projective: bool, reduce: bool) -> int:
        """Upload ``table`` ((M, 4, 4): the pose's matrices followed by a map) and the morph
        weights, bring the resident faces' winding to ``pose`` and pose every vertex into the
        posed buffer; ``reduce``: also the box, into the bounds buffer (24 bytes reset). Returns
        the bytes uploaded."""
        gl_state, ctx = self._gl, self.ctx
        table = table[:, :4 if projective else 3, :].astype(np.float32)
        weights = pose.weights.astype(np.float32)
        with self.timings.timed("upload"):
            gl_state["matrices"].write(table.tobytes())
            if len(weights):
                gl_state["weights"].write(weights.tobytes())
        reset = _EMPTY_BOUNDS + (_EMPTY_BOUNDS[:4] if projective else b"")  # + min q
        sent = table.nbytes + weights.nbytes + (len(reset) if reduce else 0) + self._sync_winding(pose)
        n = len(self.rig.rest)
        program, uniform_matrices = self._program(projective)
        for binding, key in enumerate(("posed", "floats", "ints", "deltas", "matrices", "weights")):
            if key == "matrices" and uniform_matrices:
                gl_state[key].bind_to_uniform_block(0)
            else:
                gl_state[key].bind_to_storage_buffer(binding)
        if reduce:
            gl_state["bounds"].write(reset)
        gl_state["bounds"].bind_to_storage_buffer(6)
        program["u_pick"].value = 0 if reduce else 2  # 2: pose only, the box is known
        program["u_count"].value = n
        program["u_influences"].value = self._influences
        groups = -(-n // 64)
        with self.timings.timed("pose"), self.timings.gpu_timed(ctx, "pose"):
            program.run(min(groups, 65535), -(-groups // 65535))
            ctx.memory_barrier()
        return sent

    def pose_world(self, pose: Pose, matrix: np.ndarray) -> tuple[Any, Any] | None:
        """Pose every vertex through ``matrix`` (4, 4) affine (e.g. world minus a centre) into
        the posed buffer, the faces' winding that of ``pose``: (posed buffer, face buffer), valid
        until the next pose; None where there is no resident geometry (no GL 4.3) or the pose
        is not finite. A camera pass reads them (``effects.sequence.effects.ResidentCorners``)."""
        if not self._gl or not (np.isfinite(pose.matrices).all() and np.isfinite(pose.weights).all()):
            return None
        # counted with the frame's voxels (this pass follows them in a frame)
        self.bytes_per_frame += self._pose_pass(pose, np.einsum("ij,mjk->mik", matrix, pose.matrices), False,
                                                reduce=False)
        return self._gl["posed"], self._gl["faces"]

    def _known_box(self, pose: Pose, grid: Grid, extent: np.ndarray) -> np.ndarray | None:
        """The grid-space box of the world box ``extent``, grown by twice the float32 posing's
        error bound so it holds every vertex the pose pass writes; None as ``_inside`` says.
        On a perspective grid also None where a corner of ``extent`` is nearer the eye than
        half the near distance (the static route's clipping may apply): with every corner in
        front, the divided corners' box holds every divided vertex (the box is convex)."""
        if self._reach is None:
            rest, deltas = self.rig.rest, self.rig.deltas
            self._reach = (float(np.abs(rest).max()) if len(rest) else 0.0,
                           float(np.abs(deltas).max()) if len(deltas) else 0.0)
        in_grid = Pose(pose.time, self.grid_matrices(pose, grid), pose.weights, pose.node_world)
        if grid.is_affine:
            box = self._grid_extent(extent, grid)
            if box is None:
                return None
            tol = 2.0 * _error_bound(self.rig, in_grid, *self._reach)
            return np.stack([box[0] - tol, box[1] + tol]).astype(np.float32)
        lo, hi = np.asarray(extent, dtype=np.float64)
        corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        h = corners @ grid.world_to_grid.T
        q = h[:, 3]
        near = float(grid.view.get("near", 0.0)) or float(np.abs(q).max()) * 1e-3
        if not np.isfinite(h).all() or q.min() < 0.5 * near:
            return None
        uvw = h[:, :3] / q[:, None]
        box = self._inside(uvw.min(axis=0), uvw.max(axis=0), grid)
        if box is None:
            return None
        error = 2.0 * _error_bound(self.rig, in_grid, *self._reach, rows=4)  # of x, y, z and q, before dividing
        tol = error * (1.0 + float(np.abs(uvw).max())) / (float(q.min()) - error) * 4.0
        return np.stack([box[0] - tol, box[1] + tol]).astype(np.float32)

    def _sync_winding(self, pose: Pose) -> int:
        """Rewrite the resident faces of the objects whose mirroring changed; the bytes written."""
        flips = self.rig.mirrored(pose)
        written = 0
        for k, obj in enumerate(self.objects):
            if flips[obj] == self._flips[obj]:
                continue
            o = self.rig.objects[obj]
            faces = self.rig.faces[o.first_face:o.first_face + o.face_count]
            data = np.ascontiguousarray(faces[:, [0, 2, 1]] if flips[obj] else faces, dtype=np.uint32).tobytes()
            with self.timings.timed("upload"):
                if data:
                    self._gl["faces"].write(data, offset=12 * int(self._offsets[k]))
            written += len(data)
        self._flips = flips
        return written

    def _cpu_frame(self, pose: Pose, grid: Grid) -> np.ndarray:
        from ..scene.posing import pose_vertices
        from .api import _run_cpu

        with self.timings.timed("pose"):
            vertices = pose_vertices(self.rig, self.grid_matrices(pose, grid), pose.weights).astype(np.float32)
        faces = self.rig.faces_at(pose)
        if self._subset:
            faces = np.concatenate([faces[self.rig.objects[k].first_face:][:self.rig.objects[k].face_count]
                                    for k in self.objects] + [np.zeros((0, 3), faces.dtype)])
        self.bytes_per_frame = 0
        return _run_cpu(vertices, np.ascontiguousarray(faces, dtype=np.uint32), grid, self.mode, None,
                        self.timings, None)


def _resident_grid(grid: Grid, backend: str = "gl") -> bool:
    """Grids the resident path covers: orthographic (regular, or fitted on GL: the ranges ride
    with the grid), or regular perspective on GL (the pose pass divides)."""
    if grid.column_range is not None:
        return grid.is_affine and backend == "gl"
    return grid.is_affine or backend == "gl"


def _error_bound(rig: Rig, pose: Pose, radius: float, delta: float, rows: int = 3) -> float:
    """A bound on |float32 pose - float64 pose| of any vertex (generous: 1e-5 ~ 170 float32
    ulps of the largest term a posed coordinate sums); ``rows`` 4: of q too (perspective)."""
    linear = np.abs(pose.matrices[:, :rows, :3]).sum(axis=2).max(axis=1)
    shift = np.abs(pose.matrices[:, :rows, 3]).max(axis=1)
    reach = radius + float(np.abs(pose.weights).sum()) * delta
    return 1e-5 * float((linear * reach + shift).max()) + 1e-30


def posed_bounds(rig: Rig, poses: list[Pose], ctx: Any) -> list[np.ndarray] | None:
    """Per pose, the exact world bounds (2, 3) float64 of the vertices the faces use, as posing
    every vertex on the CPU gives them, from the pose pass on the GPU: the rig goes up once (the
    used vertices only); per pose the matrix table and weights go up, the pass reduces a float32
    box, a second pass lists the vertices within the float32 error bound of its faces, and only
    those are posed on the CPU (numba, the same kernel) for the exact min and max. None where
    the GPU path does not apply (no GL 4.3, a non-finite pose)."""
    from ..scene.posing import pose_vertices

    if ctx is None or ctx.version_code < 430 or not poses:
        return None
    used = np.zeros(len(rig.rest), dtype=bool)
    used[rig.faces.ravel()] = True
    rows = np.flatnonzero(used)
    n = len(rows)
    floats = np.empty((n, 11), dtype=np.float32)
    floats[:, :3], floats[:, 3:] = rig.rest[rows], rig.influence[rows]
    ints = np.empty((n, 11), dtype=np.int32)
    ints[:, :8], ints[:, 8:] = rig.joints[rows], rig.morph[rows]
    deltas = rig.deltas.astype(np.float32) if len(rig.deltas) else np.zeros((1, 3), np.float32)
    radius = float(np.abs(rig.rest).max())
    delta = float(np.abs(rig.deltas).max()) if len(rig.deltas) else 0.0
    capacity = max(1024, n // 16)
    buffers = {"posed": ctx.buffer(reserve=12 * n), "floats": ctx.buffer(floats), "ints": ctx.buffer(ints),
               "deltas": ctx.buffer(deltas), "matrices": ctx.buffer(reserve=max(48 * len(rig.slots), 48)),
               "weights": ctx.buffer(reserve=max(4 * rig.morph_target_count, 4)),
               "bounds": ctx.buffer(reserve=24), "picked": ctx.buffer(reserve=4 * (capacity + 1))}
    program = ctx.compute_shader(shader("pose.comp.glsl", {"UNIFORM_MATRICES": 0, "MATRIX_ROWS": 1, "PROJECTIVE": 0}))
    try:
        for binding, key in enumerate(("posed", "floats", "ints", "deltas", "matrices", "weights", "bounds", "picked")):
            buffers[key].bind_to_storage_buffer(binding)
        used_influences = np.flatnonzero((rig.influence != 0).any(axis=0))
        program["u_count"].value = n
        program["u_influences"].value = int(used_influences[-1]) + 1 if len(used_influences) else 1
        program["u_capacity"].value = capacity
        groups = -(-n // 64)
        out = []
        for pose in poses:
            if not (np.isfinite(pose.matrices).all() and np.isfinite(pose.weights).all()):
                return None
            buffers["matrices"].write(pose.matrices[:, :3, :].astype(np.float32).tobytes())
            if len(pose.weights):
                buffers["weights"].write(pose.weights.astype(np.float32).tobytes())
            buffers["bounds"].write(_EMPTY_BOUNDS)
            program["u_pick"].value = 0
            program.run(min(groups, 65535), -(-groups // 65535))
            ctx.memory_barrier()
            low, high = _from_ordered(np.frombuffer(buffers["bounds"].read(), dtype=np.uint32)).reshape(2, 3)
            if not (np.isfinite(low).all() and np.isfinite(high).all()):
                return None
            tol = 2.0 * _error_bound(rig, pose, radius, delta)
            buffers["picked"].write(np.zeros(1, dtype=np.uint32).tobytes())
            program["u_pick"].value = 1
            program["u_low"].value = tuple(float(x) for x in low + tol)
            program["u_high"].value = tuple(float(x) for x in high - tol)
            program.run(min(groups, 65535), -(-groups // 65535))
            ctx.memory_barrier()
            count = int(np.frombuffer(buffers["picked"].read(4), dtype=np.uint32)[0])
            if count > capacity:  # too many near the faces: pose them all
                picked = rows
            else:
                picked = rows[np.frombuffer(buffers["picked"].read(4 * count, offset=4), dtype=np.uint32)]
            v = pose_vertices(rig, pose.matrices, pose.weights, np.sort(picked))
            if not np.isfinite(v).all() or not len(v):
                return None
            exact = np.stack([v.min(axis=0), v.max(axis=0)])
            if (np.abs(exact - np.stack([low, high])) > tol).any():  # the bound failed: not exact
                return None
            out.append(exact)
        return out
    finally:
        for value in buffers.values():
            value.release()
        program.release()
