"""Pictures of slicemaps and scenes: a shaded render of the set voxels, a montage of slices.

``render_slicemap`` marches every camera ray through the voxels on GL, in one fullscreen pass
(``view.march.frag.glsl``). The ray p(t) = eye + t d goes to homogeneous grid coordinates,
H(t) = world_to_grid (eye, 1) + t world_to_grid (d, 0), a straight line also for a perspective
grid (a projective map keeps lines straight). It is clipped to the box of the set voxels, then
walks the grid's columns (u, v) with a 2D DDA (Amanatides & Woo), every boundary crossing solved
exactly in t. In each column the ray spans a range of slices; the first set bit of that range
in ray order (findLSB/findMSB over the column's words, fetched with texelFetch from an RGBA32UI
array texture, 4 words per texel) is the voxel it hits, or it goes on to the next column. Since
the slice coordinate is monotonic along the ray, a ray reads about (columns crossed + D / 32)
words, not one per voxel.

Every grid kind is drawn as it is stored: affine grids; perspective grids (their frustum voxels,
with eye-linear or projective slices); fitted grids (each column's own depth range from a float
texture of ``Grid.column_range``: the slice range of a column segment is taken in that
column's slices).

The hit face is shaded flat, Lambert plus ambient, under a light fixed to the camera (above
left, behind the viewer: ``LIGHT_IN_CAMERA``); the colour is a ramp by distance from the camera
over the set voxels' box (``color_by='depth'``) or one colour (``'fixed'``). The background is
plain (``BACKGROUND``).

``render_scene`` rasterizes a scene's triangles from the same camera, flat-shaded by face
normal under the same light, in each object's base colour. ``montage`` lays slices out as a
black-on-white grid of tiles, with numpy and Pillow only (no GL).

Cameras are ``slicemap_cli.effects.camera.Camera``: pixel (x, y) of a W x H image (row 0 at
the top) looks along ``normalize(f + sx tan(fov/2) (W/H) r + sy tan(fov/2) u)``, with
``sx = 2 (x + 0.5) / W - 1``, ``sy = 1 - 2 (y + 0.5) / H`` and (r, u, f) the camera's right, up
and forward axes (``camera_frame``); ``default_camera`` frames a grid's world box.

Modules: ``render`` (the two GL renders and the camera helpers), ``montage`` (slices side by
side), ``run`` (the command as one call); the shaders sit beside them, the fullscreen vertex
shader is ``effects.fullscreen``'s.
"""
from __future__ import annotations

from .montage import (
    MONTAGE_DEFAULT_TILES, MONTAGE_LABEL, MONTAGE_MAX_TILES, MONTAGE_PAGE, MONTAGE_TILE, Montage, default_slices,
    montage, parse_slices,
)
from .render import (
    AMBIENT, BACKGROUND, COLOR_MODES, DEPTH_COLORS, FIXED_COLOR, LIGHT_IN_CAMERA, Camera, ViewRender, camera_frame,
    default_camera, occupied_box, pixel_directions, render_scene, render_slicemap,
)
from .run import ViewRun, report, run_view

__all__ = [
    "AMBIENT", "BACKGROUND", "COLOR_MODES", "DEPTH_COLORS", "FIXED_COLOR", "LIGHT_IN_CAMERA", "MONTAGE_DEFAULT_TILES",
    "MONTAGE_LABEL", "MONTAGE_MAX_TILES", "MONTAGE_PAGE", "MONTAGE_TILE", "Camera", "Montage", "ViewRender", "ViewRun", "camera_frame", "default_camera",
    "default_slices", "montage", "occupied_box", "parse_slices", "pixel_directions", "render_scene",
    "render_slicemap", "report", "run_view",
]
