"""Meshes of the set voxels: ``.obj``, ``.glb`` and (with ``--mesh``) ``.ply``.

``boxes`` (the default): the surface of the union of the voxel cubes. Only faces between a set
and an empty voxel are kept (no interior faces), two triangles per face, vertices shared, all
faces wound outward, in world coordinates (``grid_to_world`` of the lattice points, so rotated
and perspective grids give their own boxes). The mesh is closed and its volume is exactly the
set voxels' count times the voxel volume (affine grids).

Where two set voxels touch only along an edge, four faces meet there. So that every edge still
belongs to exactly two triangles (``trimesh``'s ``is_watertight``), each cube keeps its own copy
of that edge: the faces touching it are fanned from their centre through the edge's midpoint,
one midpoint vertex per cube. The two copies coincide in space, so a reader that welds vertices
by position (``trimesh.load`` with its default ``process=True``) merges them back into one
four-face edge; ``trimesh.load(..., process=False)`` keeps the mesh as written.

``marching-cubes``: a smooth surface through the voxel centres at level 0.5, by scikit-image's
marching cubes (Lorensen's table) on the occupancy padded with one empty voxel all round, so
that it is closed. Needs the optional ``scikit-image`` (``make bootstrap-dev``, or ``.venv/bin/pip install -e '.[mesh]'``).

Files: .obj (text, 17 significant digits), .glb (glTF 2.0 binary, float32 positions, via trimesh; glTF
readers assume y is up, and the coordinates are the slicemap's world coordinates as they are),
.ply (binary little-endian, float64 x, y, z and int32 triangles).
"""
from __future__ import annotations

import importlib.util
import logging
from typing import Any, Callable, Optional

import numpy as np

from ..errors import SlicemapError
from ..slicemap import Slicemap
from .base import Decoder, Meter, Options, blocks
from .dense import occupancy
from .grids import natural_edge, prepare, resample

log = logging.getLogger(__name__)


def boxes(occupied: np.ndarray, step: Optional[Callable[[float], None]] = None) -> tuple[np.ndarray, np.ndarray]:
    """The union of the set voxels' cubes, interior faces removed.

    Parameters
    ----------
    occupied : (W, H, D) bool
        ``occupied[i, j, k]`` is voxel (i, j, k), the cube [i, i+1] x [j, j+1] x [k, k+1].
    step : callable, optional
        ``step(fraction)``, called as the work goes (fraction rising to 1).

    Returns
    -------
    vertices : (V, 3) float64
        Grid coordinates (lattice points, edge midpoints, face centres).
    faces : (F, 3) int64
        Triangles, counter-clockwise seen from outside (right-handed grid coordinates).
    """
    step = step or (lambda fraction: None)
    occupied = np.asarray(occupied, dtype=bool)
    if occupied.ndim != 3:
        raise ValueError(f"occupancy must be 3-D, got shape {occupied.shape}")
    padded = np.pad(occupied, 1)
    pinched = _pinched_edges(padded)
    step(0.15)
    corners, cells = _boundary_faces(padded, lambda f: step(0.15 + 0.45 * f))  # (F, 4, 3), (F, 3)
    if len(corners) == 0:
        step(1.0)
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)

    # Each quad edge q runs corners[:, q] -> corners[:, q + 1].
    start, end = corners, np.roll(corners, -1, axis=1)
    axis = np.argmax(start != end, axis=2)  # (F, 4): the axis the edge runs along
    low = np.minimum(start, end)  # the edge's first lattice point
    split = np.zeros(axis.shape, dtype=bool)
    for e in range(3):
        sel = axis == e
        t, m, n = low[sel][:, e], low[sel][:, (e + 1) % 3], low[sel][:, (e + 2) % 3]
        split[sel] = pinched[e][t, m, n]

    # Lattice vertices, shared by every face that has them.
    shape = np.array(occupied.shape, dtype=np.int64) + 1
    linear = corners[..., 0] + shape[0] * (corners[..., 1] + shape[1] * corners[..., 2])
    unique, corner_ids = np.unique(linear.ravel(), return_inverse=True)
    corner_ids = corner_ids.reshape(linear.shape)
    lattice = np.stack([unique % shape[0], (unique // shape[0]) % shape[1], unique // (shape[0] * shape[1])], axis=1)
    step(0.8)
    vertices = [lattice.astype(np.float64)]
    count = len(lattice)

    # One midpoint per (pinched edge, set voxel owning the face): the cube's own copy. The
    # owner is one of the edge's four voxels, told apart by two bits (its offset from the edge
    # on the two other axes), so (axis, first lattice point, bits) is one int64 key.
    mid_ids = np.full(axis.shape, -1, dtype=np.int64)
    rows = np.nonzero(split)
    if len(rows[0]):
        e = axis[rows]
        edge_low = low[rows]
        owner = cells[rows[0]]
        pick = np.arange(len(e))
        bits = (2 * (owner[pick, (e + 1) % 3] - edge_low[pick, (e + 1) % 3] + 1)
                + (owner[pick, (e + 2) % 3] - edge_low[pick, (e + 2) % 3] + 1))
        point = edge_low[:, 0] + shape[0] * (edge_low[:, 1] + shape[1] * edge_low[:, 2])
        keys, mid_index = np.unique((point * 3 + e) * 4 + bits, return_inverse=True)
        point, e = np.divmod(keys // 4, 3)
        mids = np.stack([point % shape[0], (point // shape[0]) % shape[1], point // (shape[0] * shape[1])],
                        axis=1).astype(np.float64)
        mids[np.arange(len(keys)), e] += 0.5
        mid_ids[rows] = count + mid_index.reshape(-1)
        vertices.append(mids)
        count += len(keys)

    fanned = split.any(axis=1)
    plain = corner_ids[~fanned]
    triangles = [plain[:, [0, 1, 2]], plain[:, [0, 2, 3]]]
    if fanned.any():
        centre_ids = count + np.arange(int(fanned.sum()))
        vertices.append(corners[fanned].mean(axis=1))
        a = corner_ids[fanned]
        b = np.roll(a, -1, axis=1)
        mid = mid_ids[fanned]
        cut = split[fanned]
        centre = np.broadcast_to(centre_ids[:, None], a.shape)
        triangles.append(np.stack([centre[~cut], a[~cut], b[~cut]], axis=1))
        triangles.append(np.stack([centre[cut], a[cut], mid[cut]], axis=1))
        triangles.append(np.stack([centre[cut], mid[cut], b[cut]], axis=1))
    step(1.0)
    return np.concatenate(vertices), np.concatenate(triangles).astype(np.int64)


def _pinched_edges(padded: np.ndarray) -> list[np.ndarray]:
    """Per axis e, bool [t, m, n]: is the unit edge along e at cell t, lattice (m, n) of the
    next two axes, one where exactly two diagonally opposite voxels of its four are set."""
    found = []
    for e in range(3):
        # contiguous first: the same values, and the slicing below runs several times faster
        cells = np.ascontiguousarray(np.moveaxis(padded, (e, (e + 1) % 3, (e + 2) % 3), (0, 1, 2))[1:-1])
        a, b = cells[:, :-1, :-1], cells[:, 1:, :-1]
        c, d = cells[:, :-1, 1:], cells[:, 1:, 1:]
        found.append((a & d & ~b & ~c) | (b & c & ~a & ~d))
    return found


def _boundary_faces(padded: np.ndarray, step: Callable[[float], None] = lambda fraction: None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Quads between a set and an empty voxel: corners (F, 4, 3), wound outward, and the set
    voxel (F, 3), in unpadded lattice / voxel coordinates."""
    all_corners, all_cells = [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        # contiguous: np.nonzero walks it in order (the same indices, several times faster)
        cells = np.ascontiguousarray(np.moveaxis(padded, (a, b, c), (0, 1, 2))[:, 1:-1, 1:-1])
        below, above = cells[:-1], cells[1:]  # voxels p - 1 and p on either side of plane p
        for mask, outward in ((below & ~above, 1), (above & ~below, -1)):
            p, jb, jc = np.nonzero(mask)
            # (b, c) corners (0,0) (1,0) (1,1) (0,1): counter-clockwise seen from +a, since
            # e_b x e_c = e_a for the cyclic (a, b, c)
            local = np.stack([
                np.stack([p, jb, jc], axis=1), np.stack([p, jb + 1, jc], axis=1),
                np.stack([p, jb + 1, jc + 1], axis=1), np.stack([p, jb, jc + 1], axis=1),
            ], axis=1)
            if outward < 0:
                local = local[:, [0, 3, 2, 1]]
            corners = np.zeros_like(local)
            corners[..., [a, b, c]] = local
            cell = np.zeros((len(p), 3), dtype=np.int64)
            cell[:, [a, b, c]] = np.stack([p - 1 if outward > 0 else p, jb, jc], axis=1)
            all_corners.append(corners)
            all_cells.append(cell)
        step((a + 1) / 3)
    return np.concatenate(all_corners).astype(np.int64), np.concatenate(all_cells)


def has_marching_cubes() -> bool:
    """True when scikit-image (for ``--mesh marching-cubes``) can be imported."""
    return importlib.util.find_spec("skimage") is not None


def marching_cubes(occupied: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Level-0.5 surface through the voxel centres of (W, H, D) bool ``occupied``.

    Returns vertices (V, 3) float64 in grid coordinates and faces (F, 3) int64 (winding as
    scikit-image gives it; ``mesh_of`` orients it outward).

    Raises
    ------
    SlicemapError
        scikit-image is not installed.
    """
    if not has_marching_cubes():
        raise SlicemapError(
            "--mesh marching-cubes needs scikit-image, which is not installed "
            "(in a checkout: make bootstrap-dev, or .venv/bin/pip install -e '.[mesh]'); --mesh boxes needs nothing more"
        )
    from skimage import measure

    occupied = np.asarray(occupied, dtype=bool)
    if not occupied.any():
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    volume = np.pad(occupied, 1).astype(np.float32)
    # Lorensen's table, not the default Lewiner: on 0/1 data Lewiner leaves some edges with
    # four triangles (non-manifold) where voxels touch diagonally; Lorensen's closes cleanly.
    vertices, faces, _, _ = measure.marching_cubes(volume, level=0.5, method="lorensen", allow_degenerate=False)
    # index n of the padded array is the centre of voxel n - 1, at grid coordinate n - 0.5
    return vertices.astype(np.float64) - 0.5, faces.astype(np.int64)


def mesh_of(slicemap: Slicemap, kind: str = "boxes", step: Optional[Callable[[float], None]] = None
            ) -> tuple[np.ndarray, np.ndarray]:
    """World-space mesh of a slicemap: vertices (V, 3) float64, faces (F, 3) int64, outward;
    ``step(fraction)`` is told how far it is (box meshes of regular grids in several steps).

    On a fitted grid ``boxes`` is the union of the fitted voxel boxes (``fitted_mesh``);
    ``marching-cubes`` needs one regular lattice (see ``meshable``).
    """
    if slicemap.grid.is_fitted:
        if kind != "boxes":
            raise ValueError("marching cubes needs a regular lattice: resample a fitted slicemap first")
        from .fitted_mesh import fitted_boxes

        vertices, faces = fitted_boxes(slicemap)
        world = slicemap.grid.base().to_world(vertices)
        if len(faces) and _signed_volume(world, faces) < 0:
            faces = faces[:, ::-1]
        return world, np.ascontiguousarray(faces)
    occupied = occupancy(slicemap)
    if kind == "boxes":
        vertices, faces = boxes(occupied, None if step is None else (lambda f: step(0.1 + 0.8 * f)))
    elif kind == "marching-cubes":
        vertices, faces = marching_cubes(occupied)
    else:
        raise ValueError(f"unknown mesh kind {kind!r}")
    world = slicemap.grid.to_world(vertices)
    if len(faces) and _signed_volume(world, faces) < 0:  # a left-handed grid_to_world
        faces = faces[:, ::-1]
    return world, np.ascontiguousarray(faces)


def colored_boxes(slicemap: Slicemap) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``voxelize --attributes color``: the world-space quads of the set voxels' cubes that face
    an unset voxel, each with its own four vertices in its voxel's colour (so colours do not
    bleed): (V, 3) float64, (F, 3) int64 outward, (V, 4) uint8 sRGB + alpha."""
    from .colors import record_dense, rgba

    dense = record_dense(slicemap).transpose(2, 1, 0)  # [i, j, k] -> record
    corners, cells = _boundary_faces(np.pad(dense >= 0, 1))
    colors = rgba(slicemap)[dense[cells[:, 0], cells[:, 1], cells[:, 2]]]
    vertices = slicemap.grid.to_world(corners.reshape(-1, 3).astype(np.float64))
    base = 4 * np.arange(len(corners))[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    if len(faces) and _signed_volume(vertices, faces) < 0:
        faces = faces[:, ::-1]
    return vertices, np.ascontiguousarray(faces), np.repeat(colors, 4, axis=0)


def _colored(slicemap: Slicemap, options: Options, where: str) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The coloured box mesh when the slicemap has colours and boxes are asked for (regular
    grids; a fitted grid's boxes stay uncoloured, with a warning), else None."""
    attrs = slicemap.attributes
    if attrs is None or attrs.color is None or (options.mesh or "boxes") != "boxes" or options.resample:
        return None
    if slicemap.grid.is_fitted:
        log.warning("%s: the boxes of a fitted grid are written without their colours", where)
        return None
    return colored_boxes(slicemap)


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = (vertices[faces[:, q]] for q in range(3))
    return float(np.einsum("ij,ij->", a, np.cross(b, c)) / 6.0)


def meshable(slicemap: Slicemap, options: Options, where: str) -> Slicemap:
    """``prepare``, and for marching cubes of a fitted slicemap (which needs one regular lattice
    of voxel centres) a resampling into an axis-aligned world grid, announced on stderr."""
    if slicemap.grid.is_fitted and (options.mesh or "boxes") != "boxes" and not options.resample:
        log.warning("%s: marching cubes needs one regular lattice; resampling the fitted grid into an "
                    "axis-aligned world grid (voxel size %.6g, nearest voxel centre; --mesh boxes keeps "
                    "the fitted voxels)", where, options.voxel_size or natural_edge(slicemap.grid))
        return resample(slicemap, options.voxel_size, options.axis)
    return prepare(slicemap, options, where)


def _trimesh(slicemap: Slicemap, where: str, options: Options,
             step: Optional[Callable[[float], None]] = None) -> Any:
    import trimesh

    colored = _colored(slicemap, options, where)
    if colored is not None:
        return trimesh.Trimesh(colored[0], colored[1], vertex_colors=colored[2], process=False)
    vertices, faces = mesh_of(meshable(slicemap, options, where), options.mesh or "boxes", step)
    return trimesh.Trimesh(vertices, faces, process=False)


def encode_obj(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """Wavefront OBJ text: ``v x y z`` lines (17 significant digits: the doubles exactly), then
    ``f a b c`` triangles (1-based), no normals or materials."""
    kind = options.mesh or "boxes"
    meter = Meter(options.progress, 4, 3, 2)
    colored = _colored(slicemap, options, where)
    if colored is not None:  # 'v x y z r g b': the common vertex-colour extension, 0..1
        vertices, faces, colors = colored
        rows = np.hstack([vertices, colors[:, :3] / 255.0])
        title = f"# slicemap {kind} mesh with voxel colours (v x y z r g b), world coordinates\n"
        vertex_line = "v %.17g %.17g %.17g %.6g %.6g %.6g\n"
    else:
        vertices, faces = mesh_of(meshable(slicemap, options, where), kind, lambda f: meter(0, f))
        rows, title, vertex_line = vertices, f"# slicemap {kind} mesh, world coordinates\n", "v %.17g %.17g %.17g\n"
    meter(0)
    # %-formatting one joined template per block: several times faster than trimesh's writer
    pieces = [title.encode("ascii")]
    pieces.extend(_text_lines(vertex_line, rows, lambda f: meter(1, f)))
    pieces.extend(_text_lines("f %d %d %d\n", faces + 1, lambda f: meter(2, f)))
    data = b"".join(pieces)
    meter.done()
    return data


def _text_lines(line: str, rows: np.ndarray, step: Callable[[float], None]) -> list[bytes]:
    """``line % row`` for every row, as ASCII, a block of rows at a time."""
    out = []
    for start, stop in blocks(len(rows), 4):  # text: 4x the bytes per value
        out.append(((line * (stop - start)) % tuple(rows[start:stop].ravel().tolist())).encode("ascii"))
        step(stop / len(rows))
    return out


def encode_glb(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """glTF 2.0 binary with one mesh (trimesh's exporter)."""
    from trimesh.exchange.gltf import export_glb

    meter = Meter(options.progress, 4, 3)
    data = bytes(export_glb(_trimesh(slicemap, where, options, lambda f: meter(0, f))))
    meter.done()
    return data


def encode_ply(slicemap: Slicemap, where: str, options: Options) -> bytes:
    """Binary little-endian PLY mesh with float64 vertices."""
    meter = Meter(options.progress, 4, 1)
    vertices, faces = mesh_of(meshable(slicemap, options, where), options.mesh or "boxes", lambda f: meter(0, f))
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment slicemap {options.mesh or 'boxes'} mesh, world coordinates\n"
        f"element vertex {len(vertices)}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    pieces = [header.encode("ascii"), np.ascontiguousarray(vertices, dtype="<f8").tobytes()]
    for start, stop in blocks(len(faces)):
        records = np.zeros(stop - start, dtype=[("n", "u1"), ("v", "<i4", (3,))])
        records["n"] = 3
        records["v"] = faces[start:stop]
        pieces.append(records.tobytes())
        meter(1, stop / len(faces))
    data = b"".join(pieces)
    meter.done()
    return data


writers = {"obj": encode_obj, "glb": encode_glb, "ply-mesh": encode_ply}
readers: dict[str, Decoder] = {}
