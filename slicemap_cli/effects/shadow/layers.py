"""Opacity layers: the scene's objects grouped by the alpha they cast shadows with, each group
voxelized from the light into its own slicemap on one grid (``LightMaps``)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from ...errors import SlicemapError
from ...grid import Grid
from ...scene import Scene, SceneObject
from ...slicemap import Slicemap
from ..defaults import SHADOW_OPACITY_SCOPES as OPACITY_SCOPES
from ..light import Light

#: The lights transmittance shadows are made for.
SHADOW_LIGHTS = ("directional", "spot")

#: Key of the layer description in each light slicemap's metadata.
META_KEY = "shadow"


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
        self.light.require(SHADOW_LIGHTS, "a transmittance shadow")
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
        check_opacity(opacity, scope)
        layers = [
            Layer(float(opacity) if (scope == "all" or layer.alpha < 1.0) else layer.alpha,
                  layer.slicemap, list(layer.objects))
            for layer in self.layers
        ]
        return LightMaps(self.light, self.grid, layers)


def check_opacity(opacity: float | None, scope: str) -> None:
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
    check_opacity(opacity, scope)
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



@dataclass
class SolidLayer:
    """A closed object that absorbs light by its optical depth instead of casting an opacity
    layer's shadow (``slicemap scatter``): T = exp(-sigma * d_light) per colour channel, d_light
    the inside length of the light ray (``lookup.solid_depth_at``, ``shadow.solid.glsl``).

    Attributes
    ----------
    slicemap : Slicemap
        ``mode='solid'`` voxels of the object on a light grid of the same light as the
        ``LightMaps`` it goes with (its own grid: orthographic along a directional light, or a
        spot's eye-linear frustum; not fitted).
    sigma : (3,) float
        Extinction (scattering + absorption) per world unit, R G B.
    """

    slicemap: Slicemap
    sigma: tuple[float, float, float]

    def __post_init__(self) -> None:
        check_solid_light_grid(self.slicemap.grid)
        sigma = np.asarray(self.sigma, dtype=np.float64).reshape(-1)
        if sigma.shape != (3,) or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            raise SlicemapError(f"extinction needs three non-negative numbers (R G B), got {list(self.sigma)}")
        self.sigma = (float(sigma[0]), float(sigma[1]), float(sigma[2]))


def check_solid_light_grid(grid: Grid) -> None:
    """Refuse a grid the solid light lookup cannot read: fitted, or perspective without
    eye-linear slices."""
    if grid.is_fitted:
        raise SlicemapError("a light-space solid slicemap must be on a regular grid, not a fitted one")
    if not grid.is_affine and grid.slice_mapping != "eye_linear":
        raise SlicemapError("a perspective light slicemap needs slices uniform in depth (--slice-spacing linear)")
