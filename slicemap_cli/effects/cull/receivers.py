"""Receivers: their slicemap on the light grid, and the light-depth intervals it holds.

The receiver slicemap is conservative on regular orthographic grids (every voxel a receiver
triangle touches), so every receiver point lies in a set voxel. Perspective and fitted grids have
only sampled surface voxels: footprints are dilated by a column and each set voxel's interval is
padded by the depth slope of the receiver triangles in its column (``sampled_pad``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...errors import SlicemapError
from ...grid import Grid
from ...scene import Scene
from ...slicemap import Slicemap
from ..defaults import CULL_RECEIVER_GRIDS as RECEIVER_GRIDS
from .lightspace import columns_touched, gradients, to_light_space

#: Receiver intervals get this much margin (in slices) on both sides, so that no cap plane lies
#: within half a slice of a receiver.
INTERVAL_MARGIN = 0.5


@dataclass(eq=False)
class ReceiverMap:
    """The receivers' slicemap and how far to trust it.

    Attributes
    ----------
    slicemap : Slicemap
        On the light grid; slice 0 nearest the light.
    dilation : int
        Columns to grow a footprint by before reading it (0 for conservative maps).
    pad : float
        Light depth (s units) by which a set voxel may miss the receiver points it stands for
        (0 for conservative maps): the largest of ``pad_map``.
    pad_map : (H * W,) float64, optional
        The same per column (a set voxel in column c is padded by ``pad_map[c]``); None: ``pad``
        everywhere.
    """

    slicemap: Slicemap
    dilation: int = 0
    pad: float = 0.0
    pad_map: np.ndarray | None = None  # (H * W,) per-column pad; ``pad`` is its maximum

    @property
    def grid(self) -> Grid:
        return self.slicemap.grid

    @property
    def conservative(self) -> bool:
        return self.slicemap.mode == "conservative"

    def column_bits(self, columns: np.ndarray) -> np.ndarray:
        """(D,) bool: OR of the receiver voxels over flat column indices (j * W + i)."""
        words = self.slicemap.words.reshape(self.slicemap.words.shape[0], -1)
        if len(columns) == 0:
            return np.zeros(self.grid.depth, bool)
        ored = np.bitwise_or.reduce(words[:, columns], axis=1).astype("<u4")
        return np.unpackbits(ored.view(np.uint8), bitorder="little").astype(bool)

    def intervals(self, columns: np.ndarray, s_near: float, max_intervals: int) -> list[tuple[float, float]]:
        """Light-depth (s) intervals holding every receiver point behind ``s_near`` in ``columns``.

        Each set voxel stands for [its slice - margin, its slice + 1 + margin] (in its own column's
        slices on a fitted grid), widened by ``pad``; overlapping ones are merged, and then the
        closest until at most ``max_intervals`` remain.
        """
        grid = self.grid
        columns = np.asarray(columns, dtype=np.int64)
        if len(columns) == 0:
            return []
        pads = self.pad_map[columns] if self.pad_map is not None else np.full(len(columns), self.pad)
        if grid.column_range is None:
            # one slice depth for all columns: OR the columns, then take the runs of set slices
            pad = float(pads.max())
            bits = self.column_bits(columns)
            if math.isfinite(s_near):
                w_near = float(grid.slice_coordinate(np.array([s_near - pad]))[0])
                if math.isfinite(w_near):
                    bits[: int(max(0, math.floor(w_near) - 1))] = False
            edges = np.diff(np.r_[0, bits.astype(np.int8), 0])
            starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
            lo = grid.projective_depth(starts - INTERVAL_MARGIN) - pad
            hi = grid.projective_depth(stops + 1 + INTERVAL_MARGIN) + pad
        else:
            # a fitted grid: every column has its own slices, so each set voxel is its own interval
            words = self.slicemap.words.reshape(self.slicemap.words.shape[0], -1)[:, columns]
            as_bytes = np.ascontiguousarray(words.T.astype("<u4")).view(np.uint8)
            bits = np.unpackbits(as_bytes, axis=1, bitorder="little")
            which, k = np.nonzero(bits)
            near, far = (grid.column_range[r].reshape(-1)[columns[which]].astype(np.float64) for r in (0, 1))
            step = (far - near) / grid.depth
            lo = grid.projective_depth(near + (k - INTERVAL_MARGIN) * step) - pads[which]
            hi = grid.projective_depth(near + (k + 1 + INTERVAL_MARGIN) * step) + pads[which]
        keep = np.isfinite(lo) & np.isfinite(hi) & (hi > s_near)
        lo, hi = lo[keep], hi[keep]
        if len(lo) == 0:
            return []
        order = np.argsort(lo, kind="stable")
        lo, hi = lo[order], hi[order]
        reach = np.maximum.accumulate(hi)
        first = np.r_[True, lo[1:] > reach[:-1]]  # a new interval starts past all before it
        merged = [[float(a), float(b)] for a, b in zip(lo[first], np.maximum.reduceat(hi, np.nonzero(first)[0]))]
        while len(merged) > max(1, max_intervals):
            gaps = [merged[k + 1][0] - merged[k][1] for k in range(len(merged) - 1)]
            k = int(np.argmin(gaps))
            merged[k][1] = max(merged[k][1], merged[k + 1][1])
            del merged[k + 1]
        return [(a, b) for a, b in merged]


def receiver_mode(grid: Grid) -> str:
    """'conservative' on orthographic grids, else the sampled 'surface'."""
    return "conservative" if grid.is_affine else "surface"


def sampled_pad(receivers: Scene, grid: Grid) -> np.ndarray:
    """Per-column light-depth pad (H * W,) for a sampled (surface) receiver map.

    A receiver point p in column c is sampled (if at all) at a column centre within one column of
    it, by the triangle it lies on: their depths differ by at most the triangle's s slope times
    the distance (under 2.13 columns), and by at most its s extent. Each column gets the largest
    such bound of the triangles touching it, so a set voxel's own column bounds its error.
    Triangles that cover no column centre near their points are not seen at all (raise the
    resolution for such fine receivers).
    """
    pad = np.zeros(grid.width * grid.height)
    if not len(receivers.faces):
        return pad
    tris = to_light_space(grid, receivers.vertices[receivers.faces].reshape(-1, 3)).reshape(-1, 3, 3)
    tris = tris[np.all(np.isfinite(tris), axis=(1, 2))]
    if not len(tris):
        return pad
    slope, extent = gradients(tris)
    bound = np.minimum(slope * 2.13, extent) * (1 + 1e-6) + 1e-9
    tri, col = columns_touched(tris[:, :, :2], grid.width, grid.height)
    np.maximum.at(pad, col, bound[tri])
    # a sample one column away stands for p too: grow each column's pad over its neighbours
    grown = pad.reshape(grid.height, grid.width)
    out = grown.copy()
    out[1:] = np.maximum(out[1:], grown[:-1])
    out[:-1] = np.maximum(out[:-1], grown[1:])
    final = out.copy()
    final[:, 1:] = np.maximum(final[:, 1:], out[:, :-1])
    final[:, :-1] = np.maximum(final[:, :-1], out[:, 1:])
    return final.reshape(-1)


def build_receiver_map(
    receivers: Scene,
    grid: Grid,
    ctx: Any = None,
    backend: str = "gl",
    timings: Any = None,
    kind: str = "regular",
) -> ReceiverMap:
    """Voxelize ``receivers`` into ``grid`` and wrap it.

    ``kind='regular'``: the grid as given, conservative voxels where it allows (orthographic).
    ``kind='fitted'``: each column's slices fitted to the receivers' depth there
    (``voxelize.fit_grid``; surface voxels, so footprints are dilated and intervals padded).
    """
    from ...voxelize import voxelize

    if kind not in RECEIVER_GRIDS:
        raise SlicemapError(f"unknown receiver grid {kind!r} (known: {', '.join(RECEIVER_GRIDS)})")
    if kind == "fitted":
        from ...voxelize import fit_grid

        grid = fit_grid(receivers, grid, mode="surface")
        mode = "surface"
    else:
        mode = receiver_mode(grid)
    slicemap = voxelize(receivers, grid, mode=mode, backend=backend, ctx=ctx, timings=timings)
    return wrap_receiver_map(slicemap, receivers)


def wrap_receiver_map(slicemap: Slicemap, receivers: Scene) -> ReceiverMap:
    """A ``ReceiverMap`` for a slicemap of ``receivers`` made elsewhere (e.g. read from a file)."""
    if slicemap.mode == "conservative":
        return ReceiverMap(slicemap, 0, 0.0)
    pad = sampled_pad(receivers, slicemap.grid)
    return ReceiverMap(slicemap, 1, float(pad.max()), pad)
