"""Refraction through a closed object, and thickness maps, from a solid slicemap on GL.

The paper's "local refinement": exact geometry where it is known, the voxels for the rest.

1. **Surfaces (exact).** The object's triangles are rasterized from the camera and depth-peeled
   into ``layers`` layers: per pixel, the distance and interpolated vertex normal of the nearest
   surface, of the next one beyond it, and so on. Layer 0 is the entry point and normal.
2. **Refraction in.** Snell's law with ``ior``; Schlick's Fresnel term sends part of the light
   to the reflected direction (``fresnel=True``).
3. **March (voxels).** The refracted ray walks the solid slicemap voxel by voxel (Amanatides &
   Woo), the bits fetched from an RGBA32UI array texture (4 words = 128 slices per texel). It
   leaves the object at the first clear voxel after a set one; the exit is then refined to the
   1/2 level of a smoothed density within one voxel length (bisection). This voxel exit is the
   one reported in ``RefractResult.exit_points``.
4. **Exit normal.** Where the exit can be matched to the exact surface (a peeled layer seen
   through the exit's pixel, within a few voxels of it and of its tangent plane), the exit moves
   to the ray's crossing of that tangent plane and takes the layer's exact normal. Elsewhere
   (``layers=0``, or surfaces not in the layers) the normal is ``-grad rho`` of the density
   ``rho = sum occ(c) K(|p - c|)`` over voxel centres, ``K(r) = (1 - r^2/R^2)^2`` with R =
   ``kernel_radius`` voxels (3: the bits of a 6 x 6 x 6 neighbourhood).
5. **Refraction out**, or total internal reflection: the reflected ray marches on inside, up to
   ``max_exits`` exits; after the last one the ray leaves as it is.
6. **Background.** A backdrop plane facing the camera behind the object (``Backdrop``): a
   checkerboard, or an image stretched over what the camera sees of the plane.
7. **Absorption.** Beer-Lambert ``exp(-sigma * L)``, L the path length inside (all segments).

If the refracted ray finds no set voxel within ``SKIP_CELLS`` cells of the entry (a part thinner
than the voxels), it leaves with the view direction, as through a sheet of parallel faces.

The thickness map is the inside length of each view ray through the set voxels (exact over the
voxel boxes, from the same traversal).

The camera is ``effects.camera.Camera`` (``default_camera`` frames an object's box). Pixel (x, y)
of a W x H image looks along ``normalize(forward + sx tan(fov/2) aspect right + sy tan(fov/2) up)``
with ``sx = 2 (x + 0.5) / W - 1`` and ``sy = 1 - 2 (y + 0.5) / H``, (right, up, forward) =
``Camera.frame()``: GL renders row 0 at the bottom (``Camera.pixel_rays``), and the read-back
flips it.

GL through ``slicemap_cli.gl``; no click. Images are (H, W, ...) with row 0 at the top.

Modules: ``backdrop`` (the default camera and the plane behind the object), ``render`` (the GL
render and the thickness map), ``files`` (PNG and EXR), ``run`` (the command as one call). The
shaders sit beside them (``refract.gbuffer.*.glsl``, ``refract.march.frag.glsl``); the
fullscreen vertex shader is ``effects.fullscreen``'s.
"""
from __future__ import annotations

from .backdrop import DEFAULT_FOV, DEFAULT_VIEW_DIRECTION, FRAMING_MARGIN, Backdrop, default_camera, load_background
from .files import write_channels_exr, write_thickness_exr
from .render import (
    DEFAULT_KERNEL_RADIUS, DEFAULT_LAYERS, DENSITY_RADIUS, MATCH_PLANE_VOXELS, MATCH_RADIUS_VOXELS, MAX_LAYERS,
    SKIP_CELLS, RefractRenderer, RefractResult, render_refraction, thickness_map, vertex_normals,
)
from .run import RefractRun, check_match, object_solid, refract_camera, report, run_refract

__all__ = [
    "DEFAULT_FOV", "DEFAULT_KERNEL_RADIUS", "DEFAULT_LAYERS", "DEFAULT_VIEW_DIRECTION", "DENSITY_RADIUS",
    "FRAMING_MARGIN", "MATCH_PLANE_VOXELS", "MATCH_RADIUS_VOXELS", "MAX_LAYERS", "SKIP_CELLS", "Backdrop",
    "RefractRenderer", "RefractResult", "RefractRun", "check_match", "default_camera",
    "load_background", "object_solid", "refract_camera", "render_refraction", "report", "run_refract", "thickness_map",
    "vertex_normals", "write_channels_exr", "write_thickness_exr",
]
