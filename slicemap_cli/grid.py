"""The voxel grid a slicemap lives on.

A grid is W x H columns (pixels) of D slices, seen along a view. Grid coordinates (u, v, w) are
continuous: voxel (i, j, k) is the box [i, i+1] x [j, j+1] x [k, k+1], pixel (i, j) is the column
(i, j, 0..D-1) and slice 0 is nearest to the viewer. ``grid_to_world`` (4x4, float64) maps
homogeneous (u, v, w, 1) to world space; a reader divides by the last component, so projective
(perspective) grids fit the same description.

numpy only: no GL, no click.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np

from .bounds import column_bounds
from .errors import GridError

#: Slices are stored 32 to a uint32 word, so D is always a multiple of this.
WORD_BITS = 32

#: For an axis-aligned view along ``axis``, the world axes that grid u, v, w follow. The
#: permutations are cyclic so the (u, v, w) frame stays right-handed.
AXIS_FRAMES = {"x": (1, 2, 0), "y": (2, 0, 1), "z": (0, 1, 2)}

#: How the third grid coordinate becomes a slice coordinate (docs/FORMAT.md, "Slice mapping").
#: linear: w is the coordinate ``grid_to_world`` takes. eye_linear: ``grid_to_world`` takes a
#: projective depth s, and w = D r t / (1 - t (1 - r)) with t = s / D and r = near / far, so
#: slices are uniform in eye depth between the view's near and far planes.
SLICE_MAPPINGS = ("linear", "eye_linear")

#: Hard ceiling on any one grid dimension: beyond it a request is refused, not attempted.
MAX_DIMENSION = 65536

#: Grid kinds ``slicemap voxelize --grid`` knows: one depth range for all columns, or one per
#: column (docs/FORMAT.md, "Fitted grids").
GRID_KINDS = ("regular", "fitted")


def round_up_depth(depth: int) -> int:
    """Smallest multiple of 32 that is >= ``depth`` (and >= 32)."""
    return max(WORD_BITS, -(-int(depth) // WORD_BITS) * WORD_BITS)


def _ceil_count(extent: float, voxel: float) -> int:
    # A tolerance on ceil so that an extent of exactly N voxels (up to float noise) gives N,
    # not N + 1: "--bounds with --resolution N on a cube gives exactly N^3".
    return max(1, int(math.ceil(extent / voxel - 1e-9)))


@dataclass(frozen=True, eq=False)
class Grid:
    """W x H x D voxels placed in the world by ``grid_to_world``.

    Attributes
    ----------
    width, height, depth : int
        Columns along u, rows along v, slices along w. ``depth`` is a multiple of 32.
    grid_to_world : (4, 4) float64
        Maps homogeneous grid coordinates (u, v, w, 1) to homogeneous world coordinates.
    view : dict
        How the grid was made, for people and for metadata (``{"kind": "axis", "axis": "z"}``).
    slice_mapping : {'linear', 'eye_linear'}
        How the third coordinate ``grid_to_world`` takes becomes the slice coordinate.
    column_range : (2, H, W) float32 or None
        None for a regular grid. For a *fitted* grid, (near, far) of every column in the base
        slice coordinate w_b (the w of the same grid without ``column_range``, in [0, D]):
        column (i, j)'s D slices span [near, far], ``w = D (w_b - near) / (far - near)``.
        Empty columns (no voxels) have near = far = NaN. Read-only.
    """

    width: int
    height: int
    depth: int
    grid_to_world: np.ndarray
    view: dict[str, Any] = field(default_factory=dict)
    slice_mapping: str = "linear"
    column_range: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.slice_mapping not in SLICE_MAPPINGS:
            raise GridError(f"unknown slice mapping {self.slice_mapping!r} (known: {', '.join(SLICE_MAPPINGS)})")
        if self.slice_mapping == "eye_linear":
            near, far = self.view.get("near"), self.view.get("far")
            if not (isinstance(near, (int, float)) and isinstance(far, (int, float)) and 0 < near < far):
                raise GridError("an eye_linear grid needs view near and far with 0 < near < far")
        for name in ("width", "height", "depth"):
            value = getattr(self, name)
            if int(value) != value or value < 1 or value > MAX_DIMENSION:
                raise GridError(f"grid {name} must be an integer in 1..{MAX_DIMENSION}, got {value}")
            object.__setattr__(self, name, int(value))
        if self.depth % WORD_BITS:
            raise GridError(f"grid depth must be a multiple of {WORD_BITS}, got {self.depth}")
        matrix = np.asarray(self.grid_to_world, dtype=np.float64)
        if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
            raise GridError("grid_to_world must be a finite 4x4 matrix")
        if abs(np.linalg.det(matrix)) < 1e-300:
            raise GridError("grid_to_world is singular")
        matrix = matrix.copy()
        matrix.setflags(write=False)
        object.__setattr__(self, "grid_to_world", matrix)
        if self.column_range is not None:
            object.__setattr__(self, "column_range", check_column_range(self.column_range, self.width, self.height))

    # -- construction ----------------------------------------------------------------------

    @classmethod
    def for_bounds(
        cls,
        bounds: np.ndarray | Sequence[Sequence[float]],
        axis: str = "z",
        resolution: int | None = 256,
        size: Sequence[int] | None = None,
        voxel_size: float | None = None,
    ) -> "Grid":
        """A regular orthographic grid over an axis-aligned world box, looking along ``axis``.

        Exactly one of ``size`` (W, H, D), ``voxel_size`` or ``resolution`` (voxels on the
        longest side) decides the voxel size; ``size`` wins over ``voxel_size`` over
        ``resolution``. With ``size`` the voxels may be non-cubic and fill the box exactly;
        otherwise voxels are cubic and W, H, D are rounded up to cover the box. D is then
        rounded up to a multiple of 32, extending the grid past the far bound; compare
        ``grid.depth`` with the requested depth to tell the user.
        """
        if axis not in AXIS_FRAMES:
            raise GridError(f"unknown axis {axis!r} (known: x, y, z)")
        box = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        if not np.all(np.isfinite(box)):
            raise GridError("bounds must be finite")
        if np.any(box[1] < box[0]):
            raise GridError(f"bounds have max < min: {box.tolist()}")
        frame = AXIS_FRAMES[axis]
        axes = np.zeros((3, 3))
        for grid_axis, world_axis in enumerate(frame):
            axes[world_axis, grid_axis] = 1.0
        extent = box[1] - box[0]
        extent_uvw = np.array([extent[a] for a in frame])
        view = {"kind": "axis", "axis": axis}
        return cls._fit(box[0], axes, extent_uvw, resolution, size, voxel_size, view)

    @classmethod
    def for_view(
        cls,
        points: np.ndarray,
        direction: Sequence[float],
        up: Sequence[float] | None = None,
        resolution: int | None = 256,
        size: Sequence[int] | None = None,
        voxel_size: float | None = None,
    ) -> "Grid":
        """An orthographic grid looking along ``direction``, fitted to ``points`` (N, 3).

        w runs along ``direction`` (slice 0 nearest the viewer), v along ``up`` made
        orthogonal to it (default: world +z, or +y when looking along z), u = v x w so the frame
        is right-handed. The box is the points' extent in that frame.
        """
        w_axis = np.asarray(direction, dtype=np.float64)
        if w_axis.shape != (3,) or not np.all(np.isfinite(w_axis)) or np.linalg.norm(w_axis) == 0:
            raise GridError(f"view direction must be three finite numbers, not all zero: {direction}")
        w_axis = w_axis / np.linalg.norm(w_axis)
        if up is None:
            up = (0.0, 0.0, 1.0) if abs(w_axis[2]) < 0.9 else (0.0, 1.0, 0.0)
        up_axis = np.asarray(up, dtype=np.float64)
        v_axis = up_axis - w_axis * float(up_axis @ w_axis)
        if not np.all(np.isfinite(v_axis)) or np.linalg.norm(v_axis) < 1e-9 * max(np.linalg.norm(up_axis), 1e-300):
            raise GridError(f"--up {list(up)} is parallel to the view direction")
        v_axis /= np.linalg.norm(v_axis)
        u_axis = np.cross(v_axis, w_axis)
        axes = np.stack([u_axis, v_axis, w_axis], axis=1)
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise GridError("cannot fit a view grid to no points or to non-finite points")
        local = pts @ axes
        lo, hi = column_bounds(local)
        view = {"kind": "ortho", "direction": w_axis.tolist(), "up": v_axis.tolist()}
        return cls._fit(axes @ lo, axes, hi - lo, resolution, size, voxel_size, view)

    @classmethod
    def for_perspective(
        cls,
        eye: Sequence[float],
        target: Sequence[float],
        fov: float,
        up: Sequence[float] | None = None,
        near: float | None = None,
        far: float | None = None,
        points: np.ndarray | None = None,
        resolution: int = 256,
        size: Sequence[int] | None = None,
        spacing: str = "linear",
    ) -> "Grid":
        """A perspective (frustum) grid: what a spot or point light at ``eye`` sees.

        Columns are the pixels of a square ``fov``-degree view (or ``size`` W x H with that
        vertical fov); slices run from ``near`` to ``far`` along the view axis, uniform in eye
        depth (``spacing='linear'``) or in projective depth (``spacing='ndc'``, the GPU depth
        buffer's spacing). Without near/far the frustum is fitted to ``points`` (N, 3). The grid
        frame follows ``for_view``: u = v x w, v along ``up``, w along the view.
        """
        eye_pt = np.asarray(eye, dtype=np.float64)
        forward = np.asarray(target, dtype=np.float64) - eye_pt
        if eye_pt.shape != (3,) or forward.shape != (3,) or not np.all(np.isfinite(forward)) or not np.any(forward):
            raise GridError("--eye and --look-at must be two different finite points")
        if not (0.0 < float(fov) < 179.0):
            raise GridError(f"--fov must be between 0 and 179 degrees, got {fov}")
        if spacing not in ("linear", "ndc"):
            raise GridError(f"unknown slice spacing {spacing!r} (known: linear, ndc)")
        frame = cls.for_view(np.zeros((1, 3)), forward, up, resolution=1)
        axes = frame.grid_to_world[:3, :3]  # unit u, v, w columns (resolution 1, zero extent)
        axes = axes / np.linalg.norm(axes, axis=0)
        if near is None or far is None:
            if points is None:
                raise GridError("a perspective grid needs --near and --far, or geometry to fit them to")
            depths = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - eye_pt) @ axes[:, 2]
            in_front = depths[depths > 0]
            if in_front.size == 0:
                raise GridError("nothing lies in front of the eye: check --eye and --look-at")
            near = float(in_front.min()) * 0.999 if near is None else near
            far = float(in_front.max()) * 1.001 if far is None else far
        near, far = float(near), float(far)
        if not (0.0 < near < far and math.isfinite(far)):
            raise GridError(f"need 0 < near < far, got near {near:g}, far {far:g}")
        if size is not None:
            width, height, depth_requested = (int(x) for x in size)
        else:
            width = height = depth_requested = int(resolution)
        if min(width, height, depth_requested) < 1 or max(width, height, depth_requested) > MAX_DIMENSION:
            raise GridError(f"perspective grid size must be within 1..{MAX_DIMENSION} per axis")
        depth = round_up_depth(depth_requested)
        tan_y = math.tan(math.radians(float(fov)) / 2.0)
        tan_x = tan_y * width / height
        # world -> eye (x_e, y_e, z_e) with z_e the distance along the view axis
        to_eye = np.eye(4)
        to_eye[:3, :3] = axes.T
        to_eye[:3, 3] = -axes.T @ eye_pt
        # eye -> homogeneous grid (u q, v q, s q, q) with q = z_e; s = A - B / z_e is 0 at near
        # and D at far (projective depth, affine in screen space).
        a = depth * far / (far - near)
        b = depth * far * near / (far - near)
        project = np.array([
            [width / (2 * tan_x), 0.0, width / 2, 0.0],
            [0.0, height / (2 * tan_y), height / 2, 0.0],
            [0.0, 0.0, a, -b],
            [0.0, 0.0, 1.0, 0.0],
        ])
        world_to_grid = project @ to_eye
        view = {
            "kind": "perspective", "eye": eye_pt.tolist(), "target": [float(x) for x in target],
            "up": axes[:, 1].tolist(), "fov": float(fov), "near": near, "far": far,
            "spacing": spacing, "requested_depth": depth_requested,
        }
        mapping = "eye_linear" if spacing == "linear" else "linear"
        return cls(width, height, depth, np.linalg.inv(world_to_grid), view, mapping)

    @classmethod
    def _fit(
        cls,
        origin: np.ndarray,
        axes: np.ndarray,
        extent_uvw: np.ndarray,
        resolution: int | None,
        size: Sequence[int] | None,
        voxel_size: float | None,
        view: dict[str, Any],
    ) -> "Grid":
        """Grid from a world origin, unit axes (3, 3) as columns u, v, w, and extents along them."""
        if size is not None:
            counts = [int(s) for s in size]
            if len(counts) != 3 or min(counts) < 1:
                raise GridError(f"--size needs three positive integers, got {list(size)}")
            if max(counts) > MAX_DIMENSION:
                raise GridError(f"--size {counts} exceeds the limit of {MAX_DIMENSION} per axis")
            positive = extent_uvw > 0
            if not np.all(positive):
                # A flat box: give its zero-extent axes the mean voxel size of the others.
                fill = float(np.mean(extent_uvw[positive] / np.array(counts)[positive])) if positive.any() else 1.0
                spacing = np.where(positive, extent_uvw / np.array(counts), fill)
            else:
                spacing = extent_uvw / np.array(counts)
            width, height, depth_requested = counts
        else:
            if voxel_size is not None:
                if not (voxel_size > 0 and math.isfinite(voxel_size)):
                    raise GridError(f"--voxel-size must be a positive number, got {voxel_size}")
                voxel = float(voxel_size)
            else:
                if resolution is None or int(resolution) < 1:
                    raise GridError(f"--resolution must be a positive integer, got {resolution}")
                if int(resolution) > MAX_DIMENSION:
                    raise GridError(f"--resolution {resolution} exceeds the limit of {MAX_DIMENSION}")
                longest = float(extent_uvw.max())
                voxel = longest / int(resolution) if longest > 0 else 1.0
            width, height, depth_requested = (_ceil_count(e, voxel) for e in extent_uvw)
            if max(width, height, depth_requested) > MAX_DIMENSION:
                raise GridError(
                    f"--voxel-size {voxel:g} gives {width}x{height}x{depth_requested} voxels, "
                    f"over the limit of {MAX_DIMENSION} per axis"
                )
            spacing = np.full(3, voxel)
        matrix = np.eye(4)
        matrix[:3, :3] = axes * spacing[None, :]
        matrix[:3, 3] = origin
        view = dict(view, requested_depth=int(depth_requested))
        return cls(width, height, round_up_depth(depth_requested), matrix, view)

    # -- derived -------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int, int]:
        """(D, H, W): the axis order of ``Slicemap.to_dense``."""
        return (self.depth, self.height, self.width)

    @property
    def words(self) -> int:
        """uint32 words per column (D / 32)."""
        return self.depth // WORD_BITS

    @property
    def world_to_grid(self) -> np.ndarray:
        """(4, 4) float64 inverse of ``grid_to_world``."""
        return np.linalg.inv(self.grid_to_world)

    @property
    def eye_linear_ratio(self) -> float:
        """near / far for eye_linear grids; 1.0 (identity mapping) otherwise."""
        if self.slice_mapping != "eye_linear":
            return 1.0
        return float(self.view["near"]) / float(self.view["far"])

    def slice_coordinate(self, s: np.ndarray) -> np.ndarray:
        """Third coordinate of ``grid_to_world`` -> slice coordinate w (slice k is [k, k+1])."""
        s = np.asarray(s, dtype=np.float64)
        r = self.eye_linear_ratio
        if r == 1.0:
            return s
        t = s / self.depth
        with np.errstate(divide="ignore", invalid="ignore"):
            denominator = 1.0 - t * (1.0 - r)
            return np.where(denominator > 0, self.depth * r * t / denominator, np.inf)

    def projective_depth(self, w: np.ndarray) -> np.ndarray:
        """Inverse of ``slice_coordinate``."""
        w = np.asarray(w, dtype=np.float64)
        r = self.eye_linear_ratio
        if r == 1.0:
            return w
        x = w / self.depth
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.depth * x / (r + x * (1.0 - r))

    @property
    def is_affine(self) -> bool:
        """True when the last row is (0, 0, 0, 1): orthographic, voxels all the same size."""
        return bool(np.array_equal(self.grid_to_world[3], [0.0, 0.0, 0.0, 1.0]))

    @property
    def voxel_size(self) -> np.ndarray:
        """(3,) float64 world lengths of a voxel's u, v, w edges (affine grids)."""
        return np.linalg.norm(self.grid_to_world[:3, :3], axis=0)

    @property
    def voxel_volume(self) -> float:
        """World volume of one voxel (affine grids)."""
        return float(abs(np.linalg.det(self.grid_to_world[:3, :3])))

    # -- fitted grids -----------------------------------------------------------------------

    @property
    def is_fitted(self) -> bool:
        """True when every column has its own depth range (``column_range``)."""
        return self.column_range is not None

    def base(self) -> "Grid":
        """The regular grid under a fitted one (``self`` when already regular)."""
        if self.column_range is None:
            return self
        return replace(self, column_range=None)

    def fitted(self, column_range: np.ndarray) -> "Grid":
        """This grid with per-column depth ranges (2, H, W) float32 (near, far) in base slices.

        See ``voxelize.fit_grid`` for ranges fitted to a scene. Raises ``GridError`` on a bad
        shape or dtype, infinite values, half-empty columns or near >= far.
        """
        return replace(self, column_range=column_range)

    @property
    def empty_columns(self) -> np.ndarray:
        """(H, W) bool: columns of a fitted grid that hold no voxels (all False when regular)."""
        if self.column_range is None:
            return np.zeros((self.height, self.width), dtype=bool)
        return np.isnan(self.column_range[0])

    def depth_scale(self) -> np.ndarray:
        """(H, W) float64: a column's slice depth over the base grid's, (far - near) / D.

        1 everywhere for a regular grid, NaN in empty columns. On an affine grid a voxel of
        column (i, j) has volume ``voxel_volume * depth_scale()[j, i]``.
        """
        if self.column_range is None:
            return np.ones((self.height, self.width))
        near, far = self.column_range.astype(np.float64)
        return (far - near) / self.depth

    def depth_gain(self) -> float:
        """Mean depth resolution gain over the regular grid: the mean over non-empty columns of
        D / (far - near). 1.0 for a regular grid; NaN when every column is empty."""
        if self.column_range is None:
            return 1.0
        scale = self.depth_scale()
        full = ~np.isnan(scale)
        return float(np.mean(1.0 / scale[full])) if full.any() else math.nan

    def corners_world(self) -> np.ndarray:
        """(8, 3) float64 world positions of the grid's corners (a fitted grid's base box)."""
        uvw = np.array(
            [[u, v, w] for u in (0, self.width) for v in (0, self.height) for w in (0, self.depth)],
            dtype=np.float64,
        )
        return self.base().to_world(uvw)

    def world_bounds(self) -> np.ndarray:
        """(2, 3) float64 axis-aligned world box around the grid."""
        corners = self.corners_world()
        return np.stack([corners.min(axis=0), corners.max(axis=0)])

    # -- mapping ---------------------------------------------------------------------------

    def to_grid(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> continuous grid coordinates (N, 3) float64 (u, v, w).

        Points behind a perspective grid's eye come out non-finite or with w < 0. On a fitted
        grid w is that of the point's column (floor(u), floor(v), closed on the far faces):
        NaN outside the grid's columns and in empty columns.
        """
        uvw = transform_points(self.world_to_grid, points)
        if self.slice_mapping != "linear":
            uvw[:, 2] = self.slice_coordinate(uvw[:, 2])
        if self.column_range is not None:
            near, far, _ = self._column_of(uvw)
            with np.errstate(invalid="ignore"):
                uvw[:, 2] = self.depth * (uvw[:, 2] - near) / (far - near)
        return uvw

    def to_world(self, uvw: np.ndarray) -> np.ndarray:
        """Grid coordinates (N, 3) -> world points (N, 3) float64.

        On a fitted grid w is taken in column (floor(u), floor(v)) (closed on the far faces);
        NaN outside the grid's columns and in empty columns.
        """
        uvw = np.array(uvw, dtype=np.float64).reshape(-1, 3)
        if self.column_range is not None:
            near, far, _ = self._column_of(uvw)
            uvw[:, 2] = near + uvw[:, 2] * ((far - near) / self.depth)
        if self.slice_mapping != "linear":
            uvw[:, 2] = self.projective_depth(uvw[:, 2])
        return transform_points(self.grid_to_world, uvw)

    def _column_of(self, uvw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(near, far, in_columns) float64, float64, bool per point, from (u, v); NaN outside."""
        assert self.column_range is not None
        u, v = uvw[:, 0], uvw[:, 1]
        with np.errstate(invalid="ignore"):
            ok = (u >= 0) & (u <= self.width) & (v >= 0) & (v <= self.height)
        i = np.minimum(np.floor(np.where(ok, u, 0)).astype(np.int64), self.width - 1)
        j = np.minimum(np.floor(np.where(ok, v, 0)).astype(np.int64), self.height - 1)
        near = np.where(ok, self.column_range[0, j, i].astype(np.float64), np.nan)
        far = np.where(ok, self.column_range[1, j, i].astype(np.float64), np.nan)
        return near, far, ok

    def voxel_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> (ijk (N, 3) int64, inside (N,) bool).

        Closed-box rule: a point on the grid's far face belongs to the last voxel.
        """
        uvw = self.to_grid(points)
        dims = np.array([self.width, self.height, self.depth])
        inside = np.all((uvw >= 0) & (uvw <= dims), axis=1) & np.all(np.isfinite(uvw), axis=1)
        ijk = np.floor(np.where(np.isfinite(uvw), uvw, 0)).astype(np.int64)
        ijk = np.clip(ijk, 0, dims - 1)
        return ijk, inside

    # -- metadata ------------------------------------------------------------------------

    def to_metadata(self) -> dict[str, Any]:
        """JSON-ready description (the keys of docs/FORMAT.md).

        A fitted grid adds ``"fitted": True``; its ``column_range`` array is not JSON (files
        store it as binary float32, see docs/FORMAT.md) and goes back in through
        ``from_metadata(meta, column_range)``.
        """
        meta: dict[str, Any] = {
            "width": self.width,
            "height": self.height,
            "slices": self.depth,
            "grid_to_world": [[float(x) for x in row] for row in self.grid_to_world],
            "view": dict(self.view),
            "slice_mapping": self.slice_mapping,
        }
        if self.column_range is not None:
            meta["fitted"] = True
        return meta

    @classmethod
    def from_metadata(cls, meta: dict[str, Any], column_range: np.ndarray | None = None) -> "Grid":
        """Inverse of ``to_metadata``; raises ``GridError`` on missing or bad fields, and when
        ``meta`` says fitted but no ``column_range`` (2, H, W) float32 is given."""
        try:
            width, height, depth = int(meta["width"]), int(meta["height"]), int(meta["slices"])
            matrix = np.array(meta["grid_to_world"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise GridError(f"grid metadata is incomplete or malformed ({exc})") from None
        view = meta.get("view") or {}
        if not isinstance(view, dict):
            raise GridError("grid metadata field 'view' must be an object")
        mapping = meta.get("slice_mapping") or "linear"
        if meta.get("fitted") and column_range is None:
            raise GridError("grid metadata says fitted but no column range was given")
        return cls(width, height, depth, matrix, view, mapping, column_range)

    def same_as(self, other: "Grid") -> bool:
        """Same dimensions, placement and column ranges (view description ignored)."""
        if (self.column_range is None) != (other.column_range is None):
            return False
        if self.column_range is not None and not np.array_equal(
            self.column_range, other.column_range, equal_nan=True
        ):
            return False
        return (
            self.shape == other.shape
            and self.slice_mapping == other.slice_mapping
            and self.eye_linear_ratio == other.eye_linear_ratio
            and np.allclose(self.grid_to_world, other.grid_to_world, rtol=1e-12, atol=0)
        )

    def describe(self) -> str:
        """One line for logs: '256x256x256 voxels of 0.01 along z'."""
        dims = f"{self.width}x{self.height}x{self.depth} voxels"
        fitted = ", depth fitted per column" if self.column_range is not None else ""
        if not self.is_affine:
            v = self.view
            return (f"{dims} in a {v.get('fov', 0):.4g} degree perspective frustum, "
                    f"depth {v.get('near', 0):.4g}..{v.get('far', 0):.4g} ({v.get('spacing', 'ndc')} slices){fitted}")
        size = self.voxel_size
        edge = f"{size[0]:.4g}" if np.allclose(size, size[0]) else "x".join(f"{s:.4g}" for s in size)
        if self.view.get("kind") == "axis":
            along = self.view["axis"]
        else:
            along = "(" + ", ".join(f"{x:.3g}" for x in self.grid_to_world[:3, 2] / size[2]) + ")"
        return f"{dims} of {edge} along {along}{fitted}"


def check_column_range(column_range: Any, width: int, height: int) -> np.ndarray:
    """Validate (near, far) column ranges; return a read-only (2, H, W) float32 copy.

    Each column is either empty (near and far both NaN) or has finite near < far (near == far
    would map the whole column to one depth). NaNs are made canonical (0x7fc00000) so that
    equal grids give equal bytes.

    Raises
    ------
    GridError
        Not a float32 array of shape (2, H, W), an infinite value, a column with one NaN, or a
        column with near >= far (the message names the first such column).
    """
    array = np.asarray(column_range)
    if array.dtype != np.float32:
        raise GridError(f"column range must be float32, got {array.dtype}")
    if array.shape != (2, height, width):
        raise GridError(f"column range must have shape (2, {height}, {width}) (near/far, H, W), got {array.shape}")
    near, far = array
    empty = np.isnan(near)
    if np.isinf(array).any():
        raise GridError("column range holds an infinite value (empty columns are NaN, NaN)")
    half = empty != np.isnan(far)
    if half.any():
        j, i = np.argwhere(half)[0]
        raise GridError(f"column range of column ({i}, {j}) has one NaN (an empty column has both near and far NaN)")
    with np.errstate(invalid="ignore"):
        bad = ~empty & ~(near < far)
    if bad.any():
        j, i = np.argwhere(bad)[0]
        raise GridError(f"column range of column ({i}, {j}) has near {near[j, i]:g} >= far {far[j, i]:g} "
                        f"({int(bad.sum())} such columns)")
    out = array.copy()
    out[:, empty] = np.float32(np.nan)
    out.setflags(write=False)
    return out


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (N, 3) through a 4x4 matrix -> (N, 3) float64, divided by the homogeneous
    coordinate unless the matrix is affine there (every last coordinate exactly 1)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    linear = matrix[:3, :3]
    if not np.any(linear[~np.eye(3, dtype=bool)] != 0) and np.isfinite(pts).all():
        # Axis-aligned (the common case): the zero products add nothing, so this equals the
        # matrix product bit for bit (+0.0 turns a -0.0 into the +0.0 the sum gives), ~10x faster.
        homo = (pts * np.diagonal(linear) + 0.0) + matrix[:3, 3]
    else:
        homo = pts @ linear.T + matrix[:3, 3]
    last = pts @ matrix[3, :3] + matrix[3, 3]
    if np.all(last == 1.0):
        return homo
    with np.errstate(divide="ignore", invalid="ignore"):
        return homo / last[:, None]


def fitted_summary(grid: Grid) -> dict[str, Any] | None:
    """What ``info``, ``voxelize --json`` and the effects' reports say about a fitted grid (None
    for a regular one): columns, empty columns, and the mean depth resolution gain over the
    regular grid (mean over non-empty columns of D / (far - near); null when every column is
    empty)."""
    if not grid.is_fitted:
        return None
    gain = grid.depth_gain()
    return {
        "columns": int(grid.width * grid.height),
        "empty_columns": int(grid.empty_columns.sum()),
        "mean_depth_gain": None if math.isnan(gain) else round(gain, 6),
    }
