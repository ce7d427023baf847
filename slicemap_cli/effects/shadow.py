"""Transmittance shadows from light-space slicemaps (Eisemann & Decoret 2006, "shadow maps").

The scene is voxelized once from the light: into an orthographic grid along a directional
light's direction (``Grid.for_view``), or into a spot light's perspective frustum
(``Grid.for_perspective``, slices uniform in distance along its axis). Slice 0 is nearest the
light, so the set bits of a column before a point are the surfaces a light ray crosses on its
way to that point. By default the grid's columns cover only the part of the light's view where
a shadow can fall (``fit_light_grid``: columns with two or more surfaces in a first, scene-wide
voxelization), several times finer under the casters of a scene on a large ground. Objects are
grouped by opacity: each opacity class (alpha) gets its own slicemap on the same grid, a *layer*.

Counting rule, for a receiver p with light-grid coordinates (u, v, w) (slice coordinates: slice
k is w in [k, k+1]):

* its column is (floor(u), floor(v)); outside the grid's columns (or behind a spot's eye)
  nothing blocks it, and a spot light does not light it at all;
* the blockers of layer l are the set slices k of that column with ``k < floor(w' - bias)``.
  w' is w, except with the receiver-plane correction (the default): the grid stores p's own
  surface where it crosses the column's *centre line*, not at p, so on a surface steep to the
  light that bit can lie several slices before p's own. w' is then the depth where p's plane
  meets the centre line, if that is nearer the light, by at most ``RECEIVER_PLANE_MAX_SLICES``.
  For an integer bias b and w' = w this is slices 0 .. k_p - b - 1 with k_p = floor(w) p's own
  slice: b = 0 counts exactly the slices strictly before p's, b = 1 (the default) also skips
  the one just before it;
* T = prod_l (1 - alpha_l) ** n_l; an opaque layer (alpha 1) with any blocker gives T = 0, and a
  layer of alpha 0 blocks nothing (its objects are not voxelized at all).

Two surfaces in one slice of a column are one bit, so n undercounts surfaces closer together
than a slice; a thin or steep triangle that covers no column centre is not seen at all
(surface voxelization, see ``slicemap_cli.voxelize``); and blockers are sampled on the
column's centre line, so within half a column of a blocker's edge the count can be off by one.

The per-pixel work runs on GL (``render_shadows``): the camera pass rasterizes the scene with a
depth buffer, and the fragment shader maps each visible point through the grid's matrix, fetches
its column words from RGBA32UI array textures, popcounts them and shades. ``transmittance_at``
does the same lookup on the CPU, for arbitrary points.

Files: ``save_light_maps`` writes one slicemap file per layer (``light.exr``,
``light.layer1.exr``, ...), each carrying ``meta["shadow"]`` (layer index, layer count, alpha,
objects, the light); ``load_light_maps`` reads them back and refuses files made from another
scene.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from .. import gl
from ..errors import FormatError, GridError, SlicemapError
from ..grid import WORD_BITS, Grid
from ..scene import Scene, SceneObject
from ..slicemap import Slicemap, popcount
from ..timings import Timings
from ..voxelize import voxelize
from . import scene_pass
from .camera import Camera, vector3 as _vector

#: Where the light grid's columns go (``fit_light_grid``): over the part of the light's view
#: where a shadow can fall, or over the whole scene.
LIGHT_FITS = ("shadows", "scene")

#: Columns added round the shadow box on each side (a blocker's edge between two columns).
FOCUS_PAD_COLUMNS = 2

#: The shadow box is used only when its longer side is at most the scene grid's over this.
FOCUS_MIN_GAIN = 1.25

#: Which objects ``--opacity`` overrides: only the non-opaque ones, or every object.
OPACITY_SCOPES = ("transparent", "all")

#: The sample scene's suggested light: from above, a little from the front right (+Y up).
DEFAULT_LIGHT_DIRECTION = (-0.4, -1.0, -0.3)

#: Default camera: from above-front (+Y up, +Z front), a little from the right.

#: Shadow classes of ``ShadowRender.fractions``: T at most this is "full" shadow (black in 8 bits).
FULL_SHADOW_T = 1.0 / 255.0

#: T at least this is "no" shadow (float32 rounding of products of ones).
NO_SHADOW_T = 1.0 - 1e-6

#: Most slices the receiver-plane correction may move a receiver towards the light: beyond it a
#: surface is so steep to the light (grazing, N.L near 0) that it is barely lit anyway.
RECEIVER_PLANE_MAX_SLICES = 8.0

#: Background colour of the render (linear RGB, before gamma).
BACKGROUND = (0.82, 0.87, 0.93)

META_KEY = "shadow"


# -- light and camera ------------------------------------------------------------------------


LIGHT_KINDS = ("directional", "spot")

#: Widest spot a perspective light grid can fit; a light inside the scene needs --light-fov.
MAX_SPOT_FOV = 170.0


@dataclass(frozen=True, eq=False)
class Light:
    """A directional light, or a spot light at a point.

    Attributes
    ----------
    direction : (3,) float64
        Unit vector: the direction a directional light travels; a spot light's axis (from
        ``position`` towards ``target``).
    kind : {'directional', 'spot'}
    position, target : (3,) float64 or None
        Spot lights: where the light is and the point its axis goes through.
    fov : float or None
        Spot lights: the full angle of its square frustum, degrees. Outside it no light arrives.

    Build spot lights with ``Light.spot``.
    """

    direction: np.ndarray
    kind: str = "directional"
    position: np.ndarray | None = None
    target: np.ndarray | None = None
    fov: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in LIGHT_KINDS:
            raise SlicemapError(f"unknown light kind {self.kind!r} (known: {', '.join(LIGHT_KINDS)})")
        vector = _vector(self.direction, "light direction")
        length = float(np.linalg.norm(vector))
        if not length > 0:
            raise SlicemapError(f"light direction must not be zero: {vector.tolist()}")
        object.__setattr__(self, "direction", vector / length)
        if self.kind == "spot":
            if self.position is None or self.target is None or self.fov is None:
                raise SlicemapError("a spot light needs a position, a target and a field of view")
            object.__setattr__(self, "position", _vector(self.position, "light position"))
            object.__setattr__(self, "target", _vector(self.target, "light target"))
            if not 0.0 < float(self.fov) <= MAX_SPOT_FOV:
                raise SlicemapError(f"light field of view must be in 0..{MAX_SPOT_FOV:g} degrees, got {self.fov:.4g}")
            object.__setattr__(self, "fov", float(self.fov))

    @classmethod
    def spot(
        cls,
        position: Sequence[float],
        target: Sequence[float] | None = None,
        fov: float | None = None,
        points: np.ndarray | None = None,
    ) -> "Light":
        """A spot light at ``position``.

        ``target`` defaults to the centre of the bounding box of ``points`` (N, 3); ``fov`` to the
        narrowest square frustum around the axis that holds every point, plus 2% (a light inside
        the points' box cannot hold them all: give ``target`` and ``fov``).
        """
        eye = _vector(position, "light position")
        pts = None if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if target is None:
            if pts is None or len(pts) == 0:
                raise SlicemapError("a spot light needs a target, or points to aim at")
            target = (pts.min(axis=0) + pts.max(axis=0)) / 2
        aim = _vector(target, "light target")
        axis = aim - eye
        if not np.linalg.norm(axis) > 0:
            raise SlicemapError("light position and target are the same point")
        axis = axis / np.linalg.norm(axis)
        if fov is None:
            if pts is None or len(pts) == 0:
                raise SlicemapError("a spot light needs a field of view, or points to fit it to")
            # The frustum is square: the half-angle must cover the largest |x|/z and |y|/z of
            # the points in the light's frame (any frame about the axis; take a generous one).
            rel = pts - eye
            depth = rel @ axis
            if np.any(depth <= 0):
                raise SlicemapError(
                    "the light is inside or in front of part of the scene, which no single spot "
                    "frustum can hold; give --light-target and --light-fov")
            lateral = np.linalg.norm(rel - depth[:, None] * axis, axis=1)
            fov = 2 * math.degrees(math.atan(float(np.max(lateral / depth)) * 1.02))
            if fov > MAX_SPOT_FOV:
                raise SlicemapError(
                    f"the scene spans {fov:.0f} degrees seen from the light (more than "
                    f"{MAX_SPOT_FOV:g}); move the light out or give --light-target and --light-fov")
        return cls(axis, "spot", eye, aim, float(fov))

    def to_light_at(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit vectors from each world point towards the light."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.kind == "directional":
            return np.tile(-self.direction, (len(pts), 1))
        assert self.position is not None
        toward = self.position - pts
        return toward / np.linalg.norm(toward, axis=1, keepdims=True)

    @property
    def to_light(self) -> np.ndarray:
        """(3,) unit vector from a receiver towards a directional light (for a spot light: the
        reverse of its axis; see ``to_light_at``)."""
        return -self.direction

    def describe(self) -> str:
        if self.kind == "directional":
            return "directional light along (" + ", ".join(f"{x:.3g}" for x in self.direction) + ")"
        assert self.position is not None
        return f"spot light at ({', '.join(f'{x:.3g}' for x in self.position)}), {self.fov:.3g} degrees"

    def to_metadata(self) -> dict[str, Any]:
        meta: dict[str, Any] = {"kind": self.kind, "direction": [float(x) for x in self.direction]}
        if self.kind == "spot":
            assert self.position is not None and self.target is not None
            meta.update(position=[float(x) for x in self.position], target=[float(x) for x in self.target],
                        fov=self.fov)
        return meta

    @classmethod
    def from_metadata(cls, meta: dict[str, Any]) -> "Light":
        try:
            kind = str(meta.get("kind", "directional"))
            if kind == "spot":
                return cls.spot(meta["position"], meta["target"], float(meta["fov"]))
            return cls(np.asarray(meta["direction"], dtype=np.float64), kind)
        except (KeyError, TypeError, ValueError) as exc:
            raise SlicemapError(f"light metadata is incomplete or malformed ({exc})") from None

    @classmethod
    def from_grid(cls, grid: Grid) -> "Light":
        """The light a slicemap's grid sees from: directional along an orthographic grid's w
        axis (slice 0 nearest the light), or a spot at a perspective grid's eye."""
        if grid.is_affine:
            return cls(grid.grid_to_world[:3, 2].copy())
        view = grid.view
        try:
            return cls.spot(view["eye"], view["target"], float(view["fov"]))
        except (KeyError, TypeError, ValueError):
            raise SlicemapError("a perspective slicemap without its eye, target and fov cannot light a scene") from None


# -- opacity layers --------------------------------------------------------------------------


@dataclass
class Layer:
    """One opacity class voxelized from the light.

    Attributes
    ----------
    alpha : float
        Opacity of every surface in this layer (1 = opaque).
    slicemap : Slicemap
        Surface voxels of the layer's objects on the light grid.
    objects : list of str
        Names of the objects in the layer.
    """

    alpha: float
    slicemap: Slicemap
    objects: list[str] = field(default_factory=list)


@dataclass
class LightMaps:
    """The light and its opacity layers, all on one grid.

    Attributes
    ----------
    light : Light
    grid : Grid
        Orthographic, w along the light's direction.
    layers : list of Layer
        Possibly empty (nothing casts a shadow).
    """

    light: Light
    grid: Grid
    layers: list[Layer] = field(default_factory=list)

    def __post_init__(self) -> None:
        for layer in self.layers:
            if not layer.slicemap.grid.same_as(self.grid):
                raise SlicemapError("every opacity layer must lie on the light grid")
            if not 0.0 <= layer.alpha <= 1.0:
                raise SlicemapError(f"layer opacity must be in 0..1, got {layer.alpha}")

    @property
    def alphas(self) -> list[float]:
        return [layer.alpha for layer in self.layers]

    def with_opacity(self, opacity: float | None, scope: str = "transparent") -> "LightMaps":
        """A copy whose non-opaque layers (scope 'transparent') or every layer ('all') have
        alpha ``opacity``; None changes nothing."""
        if opacity is None:
            return self
        _check_opacity(opacity, scope)
        layers = [
            Layer(float(opacity) if (scope == "all" or layer.alpha < 1.0) else layer.alpha,
                  layer.slicemap, list(layer.objects))
            for layer in self.layers
        ]
        return LightMaps(self.light, self.grid, layers)


def _check_opacity(opacity: float | None, scope: str) -> None:
    if scope not in OPACITY_SCOPES:
        raise SlicemapError(f"unknown opacity scope {scope!r} (known: {', '.join(OPACITY_SCOPES)})")
    if opacity is not None and not 0.0 <= float(opacity) <= 1.0:
        raise SlicemapError(f"opacity must be in 0..1, got {opacity}")


def opacity_classes(
    scene: Scene, opacity: float | None = None, scope: str = "transparent"
) -> list[tuple[float, list[SceneObject]]]:
    """Group the scene's objects by the alpha they cast shadows with.

    Parameters
    ----------
    opacity : float, optional
        Replaces ``SceneObject.opacity`` of the non-opaque objects (``scope='transparent'``) or
        of every object (``scope='all'``).

    Returns
    -------
    list of (alpha, objects)
        Opaque first, then by decreasing alpha. Objects of alpha 0 (and objects without faces)
        block no light and are left out.
    """
    _check_opacity(opacity, scope)
    groups: dict[float, list[SceneObject]] = {}
    for obj in scene.objects:
        alpha = float(np.clip(obj.opacity, 0.0, 1.0))
        if opacity is not None and (scope == "all" or alpha < 1.0):
            alpha = float(opacity)
        if alpha <= 0.0 or obj.face_count == 0:
            continue
        # Round the key: alphas read from 8-bit colours differ in the last bits.
        groups.setdefault(round(alpha, 6), []).append(obj)
    return sorted(groups.items(), key=lambda item: -item[0])


def sub_scene(scene: Scene, objects: Iterable[SceneObject]) -> Scene:
    """The scene restricted to ``objects`` (by id; names are not globs here)."""
    keep = list(objects)
    rows = [np.arange(o.first_face, o.first_face + o.face_count) for o in keep]
    faces = scene.faces[np.concatenate(rows)] if rows else np.zeros((0, 3), np.int64)
    face_object = scene.face_object[np.concatenate(rows)] if rows else np.zeros(0, np.int32)
    renumbered, start = [], 0
    for o in keep:
        renumbered.append(SceneObject(o.id, o.name, start, o.face_count, o.base_color, o.opacity,
                                      o.alpha_mode, o.watertight))
        start += o.face_count
    return Scene(scene.vertices, faces, face_object, renumbered, scene.source, scene.sha256, list(scene.warnings))


def light_grid(
    scene: Scene, light: Light, resolution: int = 512, slices: int | None = None
) -> Grid:
    """The light grid, fitted to the scene's vertices.

    Directional: orthographic along ``light.direction``, ``resolution`` voxels on the longest
    side (cubic voxels); ``slices`` overrides the depth, stretching the voxels along the light.
    Spot: the light's square frustum, ``resolution`` x ``resolution`` columns and as many slices
    (or ``slices``), uniform in distance along the axis between the nearest and farthest vertex.
    """
    used = scene.vertices[np.unique(scene.faces)] if len(scene.faces) else scene.vertices
    if slices is not None and (int(slices) != slices or slices < WORD_BITS or slices % WORD_BITS):
        raise GridError(f"--slices must be a positive multiple of {WORD_BITS}, got {slices}")
    if light.kind == "spot":
        assert light.position is not None and light.target is not None and light.fov is not None
        size = None if slices is None else (int(resolution), int(resolution), int(slices))
        return Grid.for_perspective(light.position, light.target, light.fov, points=used,
                                    resolution=int(resolution), size=size, spacing="linear")
    grid = Grid.for_view(used, light.direction, resolution=resolution)
    if slices is None:
        return grid
    return Grid.for_view(used, light.direction, size=(grid.width, grid.height, int(slices)))


def shadow_columns(slicemap: Slicemap, pad: int = FOCUS_PAD_COLUMNS) -> tuple[np.ndarray, np.ndarray] | None:
    """The box of columns of a light slicemap where a shadow can fall, or None where none can.

    A receiver's blockers are set slices before its own, so only a column holding two or more
    set slices can shadow anything. Returns (lo, hi): int64 (u, v) corners of the smallest box
    of columns holding every such column, grown by ``pad`` columns on each side (a blocker's
    edge between two columns) and clipped to the grid.
    """
    grid = slicemap.grid
    two_or_more = popcount(slicemap.words).sum(axis=0, dtype=np.int64) >= 2  # (H, W)
    if not two_or_more.any():
        return None
    rows = np.flatnonzero(two_or_more.any(axis=1))
    columns = np.flatnonzero(two_or_more.any(axis=0))
    lo = np.maximum(np.array([columns[0], rows[0]]) - pad, 0)
    hi = np.minimum(np.array([columns[-1], rows[-1]]) + 1 + pad, [grid.width, grid.height])
    return lo.astype(np.int64), hi.astype(np.int64)


def focused_grid(base: Grid, light: Light, lo: np.ndarray, hi: np.ndarray, resolution: int,
                 points: np.ndarray) -> Grid:
    """A light grid over the columns [lo, hi) of ``base`` only, ``resolution`` columns on its
    longer side, with ``base``'s slices.

    Directional: the orthographic box of those columns over the whole depth of ``base``, so the
    columns get finer and the slices stay. Spot: the square frustum from the light round the rays
    through the box's corners, its near and far fitted to ``points`` (the scene's vertices).
    """
    extent = (hi - lo).astype(np.float64)
    if light.kind == "directional":
        corners = np.array([[u, v, w] for u in (lo[0], hi[0]) for v in (lo[1], hi[1]) for w in (0.0, base.depth)],
                           dtype=np.float64)
        width, height = (int(max(1, math.ceil(resolution * e / extent.max() - 1e-9))) for e in extent)
        return Grid.for_view(base.to_world(corners), light.direction, up=base.view.get("up"),
                             size=(width, height, base.depth))
    assert light.position is not None
    eye = light.position
    # Rays through the box's corners and centre: any two depths along them give the directions.
    uv = np.array([[u, v] for u in (lo[0], hi[0]) for v in (lo[1], hi[1])] + [(lo + hi) / 2], dtype=np.float64)
    ends = base.to_world(np.c_[uv, np.full(len(uv), base.depth / 2)])
    rays = ends - eye
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    axis = rays[-1]
    # The square frustum about that axis holding the corner rays, in the frame for_perspective
    # gives it (any depth along a ray projects to the same column).
    frame = Grid.for_view(np.zeros((1, 3)), axis, resolution=1).grid_to_world[:3, :3]
    local = rays[:-1] @ (frame / np.linalg.norm(frame, axis=0))
    fov = 2 * math.degrees(math.atan(float(np.max(np.abs(local[:, :2]) / local[:, 2:3]))))
    return Grid.for_perspective(eye, eye + axis, fov, points=points,
                                size=(int(resolution), int(resolution), base.depth), spacing="linear")


def fit_light_grid(
    scene: Scene,
    light: Light,
    resolution: int = 512,
    slices: int | None = None,
    fit: str = "shadows",
    opacity: float | None = None,
    scope: str = "transparent",
    backend: str = "gl",
    ctx: Any = None,
    timings: Timings | None = None,
) -> Grid:
    """The light grid for ``build_light_maps``: ``light_grid``, focused where shadows can fall.

    ``fit='scene'`` is ``light_grid(scene, light, resolution, slices)``, its columns over the
    whole scene. ``fit='shadows'`` (the default) first voxelizes every surface that blocks light
    onto that grid, finds the columns where a shadow can fall (``shadow_columns``: two or more
    set slices) and, when they cover less than ``1 / FOCUS_MIN_GAIN`` of its longer side, spends
    the same ``resolution`` columns on just those (``focused_grid``). A scene on a large ground
    gets columns several times finer under its casters at the same cost, and every shadow the
    scene grid holds is still inside.
    """
    return _fit_light_grid(scene, light, resolution, slices, fit, opacity, scope, backend, ctx, timings)[0]


def _fit_light_grid(scene: Scene, light: Light, resolution: int, slices: int | None, fit: str,
                    opacity: float | None, scope: str, backend: str, ctx: Any,
                    timings: Timings | None) -> tuple[Grid, Slicemap | None]:
    """``fit_light_grid``, and its first voxelization when the grid is the one it was made on
    (so that a single opacity layer need not be voxelized again), else None."""
    if fit not in LIGHT_FITS:
        raise SlicemapError(f"unknown light grid fit {fit!r} (known: {', '.join(LIGHT_FITS)})")
    base = light_grid(scene, light, resolution, slices)
    if fit == "scene":
        return base, None
    blocking = [o for alpha, objects in opacity_classes(scene, opacity, scope) for o in objects]
    if not blocking:
        return base, None
    probe = voxelize(sub_scene(scene, blocking), base, mode="surface", backend=backend, ctx=ctx, timings=timings)
    box = shadow_columns(probe)
    if box is None:
        return base, probe
    lo, hi = box
    if float(np.max(hi - lo)) * FOCUS_MIN_GAIN > max(base.width, base.height):
        return base, probe
    used = scene.vertices[np.unique(scene.faces)]
    return focused_grid(base, light, lo, hi, resolution, used), None


def build_light_maps(
    scene: Scene,
    light: Light,
    grid: Grid | None = None,
    resolution: int = 512,
    slices: int | None = None,
    opacity: float | None = None,
    scope: str = "transparent",
    backend: str = "gl",
    ctx: Any = None,
    timings: Timings | None = None,
    fit: str = "shadows",
) -> LightMaps:
    """Voxelize each opacity class of ``scene`` from ``light`` into its own layer.

    Parameters
    ----------
    grid : Grid, optional
        Default ``fit_light_grid(scene, light, resolution, slices, fit, ...)``.
    opacity, scope
        See ``opacity_classes``.
    backend, ctx, timings
        Passed to ``slicemap_cli.voxelize.voxelize`` ('surface' mode).
    fit : {'shadows', 'scene'}
        See ``fit_light_grid``.
    """
    probe = None
    if grid is None:
        grid, probe = _fit_light_grid(scene, light, resolution, slices, fit, opacity, scope, backend, ctx, timings)
    if grid.is_affine != (light.kind == "directional"):
        raise GridError("a directional light needs an orthographic grid, a spot light a perspective one")
    classes = opacity_classes(scene, opacity, scope)
    layers = []
    for index, (alpha, objects) in enumerate(classes):
        if probe is not None and len(classes) == 1:
            sm = probe  # the first pass voxelized exactly this layer's objects on this grid
        else:
            sm = voxelize(sub_scene(scene, objects), grid, mode="surface", backend=backend, ctx=ctx, timings=timings)
        sm.meta[META_KEY] = {"layer": index, "layers": len(classes), "alpha": alpha, "light": light.to_metadata()}
        layers.append(Layer(alpha, sm, [o.name for o in objects]))
    return LightMaps(light, grid, layers)


# -- CPU lookup ------------------------------------------------------------------------------


def receiver_depth(grid: Grid, points: np.ndarray, normals: np.ndarray | None,
                   max_shift: float = RECEIVER_PLANE_MAX_SLICES) -> np.ndarray:
    """(N,) slice coordinate w each receiver counts its blockers from.

    Without ``normals`` this is the point's own w. With them (N, 3, any orientation) it is w
    moved towards the light to where the point's own plane crosses its column's centre line,
    by at most ``max_shift`` slices (of the base grid, on a fitted one); see the module docstring.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    w = grid.to_grid(pts)[:, 2]
    if normals is None or max_shift <= 0:
        return w
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    base = grid.base()
    # The plane n.x = n.p in homogeneous grid coordinates: pi_grid = grid_to_world^T pi_world.
    planes = np.c_[n, -np.sum(n * pts, axis=1)] @ base.grid_to_world
    with np.errstate(invalid="ignore", divide="ignore"):
        uvw = base.to_grid(pts)
        uv = np.floor(uvw[:, :2]) + 0.5
        s = -(planes[:, 0] * uv[:, 0] + planes[:, 1] * uv[:, 1] + planes[:, 3]) / planes[:, 2]
        centre = base.slice_coordinate(np.where(np.isfinite(s), s, -1e30))
        most = np.full(len(pts), float(max_shift))
        if grid.is_fitted:
            # Both depths into the column's own slices; the cap stays max_shift base slices
            # (how far a steep surface's centre-line crossing lies is geometric).
            near, far, _ = grid._column_of(uvw)
            scale = grid.depth / (far - near)
            centre = (centre - near) * scale
            most = np.nan_to_num(most * scale, nan=0.0)
        shift = np.clip(np.nan_to_num(w - centre, nan=0.0, posinf=np.inf), 0.0, most)
    return w - shift


def transmittance_at(
    maps: LightMaps,
    points: np.ndarray,
    bias: float = 1.0,
    normals: np.ndarray | None = None,
    max_shift: float = RECEIVER_PLANE_MAX_SLICES,
) -> tuple[np.ndarray, np.ndarray]:
    """T and the blocker counts at world points, on the CPU (the same rule as the shader).

    Parameters
    ----------
    points : (N, 3) float
    bias : float
        Slices skipped before each point's own; see the module docstring.
    normals : (N, 3) float, optional
        The receivers' surface normals, for the receiver-plane correction (``receiver_depth``);
        without them the rule uses the points' own depth, as ``render_shadows(receiver_plane=False)``.

    Returns
    -------
    T : (N,) float64
    counts : (L, N) int64
        Blockers per layer.
    """
    _check_bias(bias)
    grid = maps.grid
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    uvw = grid.to_grid(pts)
    n_points = len(uvw)
    counts = np.zeros((len(maps.layers), n_points), dtype=np.int64)
    # behind a perspective grid's eye the division flips the columns: such points are outside
    front = pts @ grid.world_to_grid[3, :3] + grid.world_to_grid[3, 3] > 0
    w = receiver_depth(grid, pts, normals, max_shift)
    with np.errstate(invalid="ignore"):
        inside = front & (uvw[:, 0] >= 0) & (uvw[:, 1] >= 0) & (uvw[:, 0] < grid.width) & (uvw[:, 1] < grid.height)
        limit = np.clip(np.floor(w - bias), 0, grid.depth)
    limit = np.where(np.isfinite(limit), limit, 0).astype(np.int64)
    sel = np.nonzero(inside)[0]
    i = np.floor(uvw[sel, 0]).astype(np.int64)
    j = np.floor(uvw[sel, 1]).astype(np.int64)
    # mask[q] keeps the bits of word q below the point's limit: all, some or none of them.
    first = np.arange(grid.words)[:, None] * WORD_BITS
    keep = np.clip(limit[sel][None, :] - first, 0, WORD_BITS).astype(np.uint64)
    masks = ((np.uint64(1) << keep) - np.uint64(1)).astype(np.uint32)
    for index, layer in enumerate(maps.layers):
        words = layer.slicemap.words[:, j, i]  # (Q, n)
        counts[index, sel] = popcount(words & masks).sum(axis=0, dtype=np.int64)
    t = np.ones(n_points, dtype=np.float64)
    for index, alpha in enumerate(maps.alphas):
        n = counts[index]
        t *= np.where(n > 0, (1.0 - alpha) ** n if alpha < 1.0 else 0.0, 1.0)
    return t, counts


def _check_bias(bias: float) -> None:
    if not (math.isfinite(bias) and bias >= 0):
        raise SlicemapError(f"bias must be a number of slices >= 0, got {bias}")


# -- GL render -------------------------------------------------------------------------------


@dataclass
class ShadowRender:
    """What ``render_shadows`` computes, per camera pixel. Row 0 is the top of the image.

    Attributes
    ----------
    image : (H, W, 3) uint8
        Shaded picture, gamma 2.2.
    transmittance : (H, W) float32
        T at the visible point; 1 on the background.
    blockers : (H, W) float32
        n, blockers summed over the layers; 0 on the background.
    depth : (H, W) float32
        Distance of the visible point along the camera's viewing direction; inf on the background.
    covered : (H, W) bool
        Pixels that show the scene.
    position : (H, W, 3) float64
        World position of the visible point; NaN on the background (computed on access).
    normal : (H, W, 3) float32
        Unit face normal there, turned towards the camera; NaN on the background (on access).
    """

    image: np.ndarray
    transmittance: np.ndarray
    blockers: np.ndarray
    depth: np.ndarray
    covered: np.ndarray
    local_position: np.ndarray = field(repr=False)  # (H, W, 3) float32, world minus origin
    raw_normal: np.ndarray = field(repr=False)  # (H, W, 3) float32, garbage on the background
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def position(self) -> np.ndarray:
        world = self.local_position.astype(np.float64) + self.origin
        world[~self.covered] = np.nan
        return world

    @property
    def normal(self) -> np.ndarray:
        normal = np.array(self.raw_normal, dtype=np.float32)
        normal[~self.covered] = np.nan
        return normal

    def fractions(self) -> dict[str, float]:
        """Of the pixels that show the scene: the fraction in full shadow (T <= 1/255), partial
        shadow, and no shadow (T = 1)."""
        t = self.transmittance[self.covered]
        total = max(int(t.size), 1)
        full = int(np.count_nonzero(t <= FULL_SHADOW_T))
        none = int(np.count_nonzero(t >= NO_SHADOW_T))
        return {
            "covered": float(t.size) / max(self.covered.size, 1),
            "full_shadow": full / total,
            "partial_shadow": (t.size - full - none) / total,
            "no_shadow": none / total,
        }


def spot_frustum(light: Light) -> np.ndarray:
    """(4, 4) world -> homogeneous (u, v, ., q) of a spot light's own square frustum: a point is
    lit when q > 0 and 0 <= u, v <= q (the frame of ``light_grid``'s spot grid, one column)."""
    assert light.position is not None and light.target is not None and light.fov is not None
    frustum = Grid.for_perspective(light.position, light.target, light.fov, near=1.0, far=2.0, size=(1, 1, WORD_BITS))
    return frustum.world_to_grid


def _texels(maps: LightMaps) -> tuple[np.ndarray, int]:
    """Words of every layer as RGBA32UI array-texture data: ((layers*texels, H, W, 4), texels),
    layer l's texels (``gl.word_texture_data``) one after another."""
    grid = maps.grid
    texels = -(-grid.words // 4)
    if not maps.layers:
        return np.zeros((texels, grid.height, grid.width, 4), dtype=np.uint32), texels
    data = [gl.word_texture_data(layer.slicemap.words)[0] for layer in maps.layers]
    return (data[0] if len(data) == 1 else np.concatenate(data)), texels


def render_shadows(
    scene: Scene,
    maps: LightMaps,
    camera: Camera,
    bias: float = 1.0,
    ambient: float = 0.25,
    receiver_plane: bool = True,
    ctx: Any = None,
    timings: Timings | None = None,
) -> ShadowRender:
    """Render ``scene`` from ``camera`` with transmittance shadows from ``maps``, on GL.

    Every visible surface is drawn opaque (depth test on, no culling) in its base colour:
    ``colour = base * (ambient + (1 - ambient) * T * max(N . L, 0))`` with the face normal N
    turned towards the camera and L towards the light.

    Parameters
    ----------
    bias : float
        Slices; see the module docstring.
    ambient : float
        Light that reaches every surface, 0..1.
    receiver_plane : bool
        Count from where the receiver's own plane crosses its column's centre line (see the
        module docstring); False counts from the receiver's own depth only.
    ctx : moderngl context, optional
        Made (and released) here when not given.
    """
    _check_bias(bias)
    if not 0.0 <= ambient <= 1.0:
        raise SlicemapError(f"ambient must be in 0..1, got {ambient}")
    if len(scene.faces) == 0:
        raise SlicemapError(f"{scene.source or 'scene'}: no triangles to render")
    timings = timings if timings is not None else Timings()
    if ctx is None:
        with gl.context() as own:
            return _render(own, scene, maps, camera, bias, ambient, receiver_plane, timings)
    return _render(ctx, scene, maps, camera, bias, ambient, receiver_plane, timings)


def _render(ctx: Any, scene: Scene, maps: LightMaps, camera: Camera, bias: float, ambient: float,
            receiver_plane: bool, timings: Timings) -> ShadowRender:
    grid = maps.grid
    with timings.timed("prepare"):
        attributes, origin = scene_pass.corner_attributes(scene)
        near, far = camera.depth_range(scene.vertices[np.unique(scene.faces)])
        clip = camera.projection_matrix(near, far) @ camera.view_matrix(origin)
        # The grid matrix takes local coordinates: world = local + origin.
        shift = np.eye(4)
        shift[:3, 3] = origin
        local_to_grid = grid.world_to_grid @ shift
        texels = -(-grid.words // 4)
        layers_needed = max(len(maps.layers), 1) * texels
        most_layers = int(ctx.info.get("GL_MAX_ARRAY_TEXTURE_LAYERS", 256))
        most_size = gl.limits(ctx)["max_texture_size"]
        if layers_needed > most_layers or max(grid.width, grid.height) > most_size:
            raise SlicemapError(
                f"the light grid ({grid.width}x{grid.height}x{grid.depth}, {len(maps.layers)} layers) needs "
                f"{layers_needed} texture layers of {grid.width}x{grid.height}; this GL allows {most_layers} "
                f"of at most {most_size}x{most_size}: use fewer --slices or a lower --light-resolution")
        texture_data, texels = _texels(maps)
    with timings.timed("compile"):
        program = ctx.program(
            vertex_shader=scene_pass.vertex_shader(),
            fragment_shader=gl.shader_source(
                Path(__file__).parent, "shadow.render.frag.glsl",
                {"N_LAYERS": len(maps.layers), "WORDS": grid.words, "TEXELS": texels, "FITTED": int(grid.is_fitted)},
            ),
        )
    resources: list[Any] = [program]
    try:
        with timings.timed("upload"):
            vbo = ctx.buffer(attributes)
            resources.append(vbo)
            vao = ctx.vertex_array(program, [(vbo, *scene_pass.ATTRIBUTES)])
            resources.append(vao)
            bits = ctx.texture_array((grid.width, grid.height, texture_data.shape[0]), 4,
                                     np.ascontiguousarray(texture_data), dtype="u4")
            # Integer textures are incomplete (read as 0) with a linear filter.
            bits.filter = (ctx.NEAREST, ctx.NEAREST)
            resources.append(bits)
            range_tex = gl.column_range_texture(ctx, grid.column_range)
            resources.append(range_tex)
            w, h = camera.width, camera.height
            color = ctx.texture((w, h), 4, dtype="f1")
            values = ctx.texture((w, h), 4, dtype="f4")
            position = ctx.texture((w, h), 4, dtype="f4")
            facing = ctx.texture((w, h), 4, dtype="f4")
            depth = ctx.depth_renderbuffer((w, h))
            resources += [color, values, position, facing, depth]
            fbo = ctx.framebuffer(color_attachments=[color, values, position, facing], depth_attachment=depth)
            resources.append(fbo)
        _set(program, "u_clip", clip)
        _set(program, "u_local_to_grid", local_to_grid)
        _set(program, "u_bits", 0)
        _set(program, "u_range", 1)
        _set(program, "u_grid", (grid.width, grid.height, grid.depth))
        _set(program, "u_bias", float(bias))
        _set(program, "u_to_light", tuple(float(x) for x in maps.light.to_light))
        spot = maps.light.kind == "spot"
        _set(program, "u_spot", int(spot))
        position = maps.light.position - origin if spot and maps.light.position is not None else np.zeros(3)
        _set(program, "u_light_position", tuple(float(x) for x in position))
        _set(program, "u_local_to_spot", spot_frustum(maps.light) @ shift if spot else np.eye(4))
        _set(program, "u_eye_ratio", float(grid.eye_linear_ratio))
        _set(program, "u_grid_to_local", np.linalg.inv(local_to_grid))
        _set(program, "u_plane_shift", RECEIVER_PLANE_MAX_SLICES if receiver_plane else 0.0)
        _set(program, "u_eye", tuple(float(x) for x in camera.eye - origin))
        _set(program, "u_forward", tuple(float(x) for x in camera.forward))
        _set(program, "u_ambient", float(ambient))
        if maps.layers:
            _set(program, "u_alpha", [float(a) for a in maps.alphas])
        with timings.timed("render"):
            fbo.use()
            ctx.viewport = (0, 0, w, h)
            ctx.disable(ctx.CULL_FACE | ctx.BLEND)
            ctx.enable(ctx.DEPTH_TEST)
            # One clear value for every target: alpha 0 marks the background in all of them.
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            bits.use(location=0)
            range_tex.use(location=1)
            vao.render(ctx.TRIANGLES)
            ctx.finish()
            ctx.disable(ctx.DEPTH_TEST)
        with timings.timed("readback"):
            rgba = np.frombuffer(fbo.read(components=4, attachment=0, dtype="f1"), np.uint8).reshape(h, w, 4)
            maps_px = np.frombuffer(fbo.read(components=4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)
            pos_px = np.frombuffer(fbo.read(components=4, attachment=2, dtype="f4"), np.float32).reshape(h, w, 4)
            normal_px = np.frombuffer(fbo.read(components=4, attachment=3, dtype="f4"), np.float32).reshape(h, w, 4)
    finally:
        gl.release(ctx, resources)
    with timings.timed("assemble"):
        return _assemble(rgba, maps_px, pos_px, normal_px, origin)


def _assemble(rgba: np.ndarray, maps_px: np.ndarray, pos_px: np.ndarray, normal_px: np.ndarray,
              origin: np.ndarray) -> ShadowRender:
    # GL rows run bottom-up; images run top-down. Masked assignment into one copy each: at
    # 1920x1080 np.where over all of these costs more than the render itself.
    covered = np.ascontiguousarray(maps_px[::-1, :, 3] > 0.5)
    background = ~covered
    image = np.ascontiguousarray(rgba[::-1, :, :3])
    image[background] = np.round(255 * np.asarray(BACKGROUND) ** (1 / 2.2)).astype(np.uint8)
    channels = []
    for index, fill in ((0, 1.0), (1, 0.0), (2, np.inf)):
        channel = np.ascontiguousarray(maps_px[::-1, :, index])
        channel[background] = fill
        channels.append(channel)
    return ShadowRender(image, channels[0], channels[1], channels[2], covered,
                        pos_px[::-1, :, :3], normal_px[::-1, :, :3], np.asarray(origin, dtype=np.float64))


def _set(program: Any, name: str, value: Any) -> None:
    """Set a uniform; (4, 4) arrays go in as float32, column-major as GL expects."""
    # The GLSL compiler drops uniforms a variant does not use (no layers: no bias, no texture).
    if name not in program:
        return
    uniform = program[name]
    if isinstance(value, np.ndarray):
        uniform.write(np.ascontiguousarray(value.T, dtype=np.float32).tobytes())
    elif isinstance(value, list):
        uniform.write(np.asarray(value, dtype=np.float32).tobytes())
    else:
        uniform.value = value


# -- files -----------------------------------------------------------------------------------


def write_maps_exr(render: ShadowRender, path: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> Path:
    """Write T, n and depth as FLOAT channels of an OpenEXR image (row 0 at the top), atomically.

    ``meta`` goes to a ``slicemapShadow`` string attribute as JSON (light, camera, ...).
    """
    from ..io.atomic import write_atomically

    try:
        import OpenEXR
    except ImportError:
        raise FormatError(f"{path}: writing .exr needs the OpenEXR python package "
                          "(pip install 'OpenEXR>=3.3')") from None
    channels = {
        "T": np.ascontiguousarray(render.transmittance, dtype=np.float32),
        "n": np.ascontiguousarray(render.blockers, dtype=np.float32),
        "depth": np.ascontiguousarray(render.depth, dtype=np.float32),
    }
    header: dict[str, Any] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if meta:
        header["slicemapShadow"] = json.dumps(meta, sort_keys=True)

    def fill(fp: Any) -> None:
        try:
            OpenEXR.File(header, dict(channels)).write(fp)
        except Exception as exc:  # noqa: BLE001 - OpenEXR raises RuntimeError/ValueError/TypeError
            raise FormatError(f"{path}: OpenEXR could not write the maps ({exc})") from None

    return write_atomically(Path(path), fill)


def layer_paths(path: str | os.PathLike[str], count: int) -> list[Path]:
    """Files of a ``count``-layer set: ``light.exr``, ``light.layer1.exr``, ``light.layer2.exr``..."""
    first = Path(path)
    return [first] + [first.with_name(f"{first.stem}.layer{i}{first.suffix}") for i in range(1, count)]


def save_light_maps(maps: LightMaps, path: str | os.PathLike[str], format: str | None = None) -> list[Path]:
    """Write every layer as a slicemap file (see ``layer_paths``); returns the paths written.

    With no layers (nothing casts a shadow) an empty slicemap marked with 0 layers is written,
    so that the set still carries its grid, light and scene.
    """
    from .. import formats

    layers = maps.layers or [Layer(0.0, Slicemap.empty(maps.grid, meta={}), [])]
    written = []
    for index, (layer, target) in enumerate(zip(layers, layer_paths(path, len(layers)))):
        sm = Slicemap(layer.slicemap.words, maps.grid, layer.slicemap.mode, dict(layer.slicemap.meta))
        sm.meta[META_KEY] = {
            "layer": index,
            "layers": len(maps.layers),
            "alpha": float(layer.alpha),
            "objects": list(layer.objects),
            "light": maps.light.to_metadata(),
        }
        written.append(formats.write(sm, target, format=format))
    return written


def check_belongs(slicemap: Slicemap, scene: Scene, path: str | os.PathLike[str]) -> None:
    """Refuse a slicemap that was not made from ``scene``'s file (by sha256)."""
    name = Path(os.fspath(path)).name
    scene_name = Path(scene.source).name if scene.source else "this scene"
    made_from = slicemap.meta.get("source_sha256") or ""
    if not made_from:
        raise SlicemapError(f"{name} does not say which scene it was made from; make it again from {scene_name}")
    if scene.sha256 and made_from != scene.sha256:
        source = slicemap.meta.get("source") or "another scene"
        if Path(str(source)).name == scene_name:
            raise SlicemapError(f"{name} was made from a different version of {scene_name} "
                                "(sha256 differs); make it again")
        raise SlicemapError(f"{name} was made from {source}, not {scene_name}")


def load_light_maps(
    path: str | os.PathLike[str],
    scene: Scene,
    opacity: float | None = None,
    scope: str = "transparent",
    format: str | None = None,
) -> LightMaps:
    """Read a layer set written by ``save_light_maps``, or any orthographic slicemap.

    A plain slicemap (from ``slicemap voxelize``) is one layer of alpha ``opacity`` (default 1)
    with the light along its grid's w axis. Every file must come from ``scene``'s file
    (``check_belongs``) and the layers of a set must share one grid and light.
    """
    from .. import formats

    _check_opacity(opacity, scope)
    first = formats.read(path, format=format)
    check_belongs(first, scene, path)
    light = Light.from_grid(first.grid)
    info = first.meta.get(META_KEY)
    if not isinstance(info, dict):
        alpha = 1.0 if opacity is None else float(opacity)
        layer = Layer(alpha, first, list(first.meta.get("objects") or []))
        return LightMaps(light, first.grid, [layer] if alpha > 0 else [])
    count = info.get("layers")
    if not isinstance(count, int) or count < 0 or info.get("layer") != 0:
        raise FormatError(f"{path}: not the first file of a shadow layer set "
                          f"(layer {info.get('layer')!r} of {count!r})")
    light = Light.from_metadata(info.get("light") or {})
    layers = []
    for index, target in enumerate(layer_paths(path, max(count, 1))):
        sm = first if index == 0 else _read_layer(target, format)
        if index:
            check_belongs(sm, scene, target)
        if count == 0:
            break
        part = sm.meta.get(META_KEY)
        if not isinstance(part, dict) or part.get("layer") != index or part.get("layers") != count:
            raise FormatError(f"{target}: not layer {index} of the {count}-layer set {Path(path).name}")
        if not sm.grid.same_as(first.grid):
            raise FormatError(f"{target}: its grid differs from {Path(path).name}'s")
        try:
            alpha = float(part["alpha"])
        except (KeyError, TypeError, ValueError):
            raise FormatError(f"{target}: layer without a valid alpha") from None
        layers.append(Layer(alpha, sm, list(part.get("objects") or [])))
    return LightMaps(light, first.grid, layers).with_opacity(opacity, scope)


def _read_layer(target: Path, format: str | None) -> Slicemap:
    from .. import formats

    if not target.exists():
        raise FormatError(f"{target}: missing layer file of the shadow set")
    return formats.read(target, format=format)
