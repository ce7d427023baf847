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

Modules: ``layers`` (opacity classes and the light maps), ``build`` (the light grid and the
voxelization of each layer), ``lookup`` (the rule on the CPU), ``render`` (the GL render),
``files`` (the PNG, the maps EXR and the light slicemap files), ``run`` (the command as one call).
A ``SolidLayer`` (a closed object's solid slicemap from the light, ``shadow.solid.glsl``) adds
the coloured shadow of an absorbing object: exp(-sigma * d_light), d_light its inside length
along the light ray (``solid_depth_at`` on the CPU); ``slicemap scatter`` uses it. Lights are ``effects.light.Light``
(directional or spot here).
"""
from __future__ import annotations

from .build import (
    DEFAULT_LIGHT_DIRECTION, FOCUS_MIN_GAIN, FOCUS_PAD_COLUMNS, LIGHT_FITS, build_light_maps, fit_light_grid,
    focused_grid, light_grid, shadow_columns,
)
from .files import check_belongs, layer_paths, load_light_maps, save_light_maps, write_maps_exr
from .layers import (
    META_KEY, OPACITY_SCOPES, SHADOW_LIGHTS, Layer, LightMaps, SolidLayer, check_solid_light_grid, opacity_classes,
    sub_scene,
)
from .lookup import RECEIVER_PLANE_MAX_SLICES, receiver_depth, solid_depth_at, solid_slice_length, transmittance_at
from .render import (
    BACKGROUND, FULL_SHADOW_T, NO_SHADOW_T, ShadowRender, layers_defines, layers_texture, layers_uniforms, render_shadows,
    solid_texture, solid_uniforms, spot_frustum,
)
from .run import ShadowRun, describe_layers, report, run_shadow, shadow_light

__all__ = [
    "BACKGROUND", "DEFAULT_LIGHT_DIRECTION", "FOCUS_MIN_GAIN", "FOCUS_PAD_COLUMNS", "FULL_SHADOW_T", "LIGHT_FITS",
    "META_KEY", "NO_SHADOW_T", "OPACITY_SCOPES", "RECEIVER_PLANE_MAX_SLICES", "SHADOW_LIGHTS", "Layer",
    "LightMaps", "ShadowRender", "ShadowRun", "build_light_maps", "check_belongs", "fit_light_grid", "focused_grid",
    "describe_layers", "layer_paths", "layers_defines", "layers_texture", "layers_uniforms", "light_grid", "load_light_maps", "opacity_classes", "receiver_depth", "render_shadows", "report", "run_shadow",
    "save_light_maps", "SolidLayer", "check_solid_light_grid", "solid_depth_at", "solid_slice_length",
    "solid_texture", "solid_uniforms", "shadow_columns", "shadow_light", "spot_frustum", "sub_scene", "transmittance_at", "write_maps_exr",
]
