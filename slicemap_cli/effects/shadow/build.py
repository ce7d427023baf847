"""Building the light maps: the light grid (its columns focused where shadows can fall) and
one surface voxelization per opacity layer on it."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from ...errors import GridError, SlicemapError
from ...grid import WORD_BITS, Grid
from ...scene import Scene
from ...slicemap import Slicemap, popcount
from ...timings import Timings
from ...voxelize import voxelize
from ..defaults import SHADOW_LIGHT_FITS as LIGHT_FITS
from ..light import Light
from .layers import META_KEY, SHADOW_LIGHTS, Layer, LightMaps, opacity_classes, sub_scene

#: Columns added round the shadow box on each side (a blocker's edge between two columns).
FOCUS_PAD_COLUMNS = 2

#: The shadow box is used only when its longer side is at most the scene grid's over this.
FOCUS_MIN_GAIN = 1.25

#: The sample scene's suggested light: from above, a little from the front right (+Y up).
DEFAULT_LIGHT_DIRECTION = (-0.4, -1.0, -0.3)


def light_grid(
    scene: Scene, light: Light, resolution: int = 512, slices: int | None = None, points: np.ndarray | None = None
) -> Grid:
    """The light grid, fitted to the scene's vertices (or to ``points`` (N, 3) where given: the
    one grid of an animated sequence covers every frame's box).

    Directional: orthographic along ``light.direction``, ``resolution`` voxels on the longest
    side (cubic voxels); ``slices`` overrides the depth, stretching the voxels along the light.
    Spot: the light's square frustum, ``resolution`` x ``resolution`` columns and as many slices
    (or ``slices``), uniform in distance along the axis between the nearest and farthest vertex.
    """
    light.require(SHADOW_LIGHTS, "a transmittance shadow")
    if points is not None:
        used = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    else:
        used = scene.used_vertices() if len(scene.faces) else scene.vertices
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
    points: np.ndarray | None = None,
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
    return _fit_light_grid(scene, light, resolution, slices, fit, opacity, scope, backend, ctx, timings, points)[0]


def _fit_light_grid(scene: Scene, light: Light, resolution: int, slices: int | None, fit: str,
                    opacity: float | None, scope: str, backend: str, ctx: Any,
                    timings: Timings | None, points: np.ndarray | None = None,
                    voxels: Any = None) -> tuple[Grid, Slicemap | None]:
    """``fit_light_grid``, and its first voxelization when the grid is the one it was made on
    (so that a single opacity layer need not be voxelized again), else None."""
    if fit not in LIGHT_FITS:
        raise SlicemapError(f"unknown light grid fit {fit!r} (known: {', '.join(LIGHT_FITS)})")
    base = light_grid(scene, light, resolution, slices, points)
    if fit == "scene":
        return base, None
    blocking = [o for alpha, objects in opacity_classes(scene, opacity, scope) for o in objects]
    if not blocking:
        return base, None
    probe = (voxels(blocking, base) if voxels is not None else
             voxelize(sub_scene(scene, blocking), base, mode="surface", backend=backend, ctx=ctx, timings=timings))
    box = shadow_columns(probe)
    if box is None:
        return base, probe
    lo, hi = box
    if float(np.max(hi - lo)) * FOCUS_MIN_GAIN > max(base.width, base.height):
        return base, probe
    used = scene.used_vertices() if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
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
    points: np.ndarray | None = None,
    voxels: Any = None,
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
    points : (N, 3) array, optional
        What the light grid covers instead of the scene's vertices (``light_grid``).
    voxels : callable(objects, grid) -> Slicemap, optional
        Voxelizes an opacity layer's objects (surface mode) instead of ``voxelize`` of their
        sub-scene: an animated frame's resident geometry (``effects.sequence.effects``).
    """
    probe = None
    if grid is None:
        grid, probe = _fit_light_grid(scene, light, resolution, slices, fit, opacity, scope, backend, ctx, timings,
                                      points, voxels)
    if grid.is_affine != (light.kind == "directional"):
        raise GridError("a directional light needs an orthographic grid, a spot light a perspective one")
    classes = opacity_classes(scene, opacity, scope)
    layers = []
    for index, (alpha, objects) in enumerate(classes):
        if probe is not None and len(classes) == 1:
            sm = probe  # the first pass voxelized exactly this layer's objects on this grid
        elif voxels is not None:
            sm = voxels(objects, grid)
        else:
            sm = voxelize(sub_scene(scene, objects), grid, mode="surface", backend=backend, ctx=ctx, timings=timings)
        sm.meta[META_KEY] = {"layer": index, "layers": len(classes), "alpha": alpha, "light": light.to_metadata()}
        layers.append(Layer(alpha, sm, [o.name for o in objects]))
    return LightMaps(light, grid, layers)

