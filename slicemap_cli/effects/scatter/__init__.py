"""Single scattering through a closed object (wax, jade, milk, smoke-like volumes) from two
solid slicemaps, on GL: the paper's "refraction and scattering effects" of the filled voxels.

For a pixel whose view ray enters the object:

1. **Entry (exact).** The object's triangles are rasterized from the camera: the distance to
   the nearest surface along the pixel ray (``scatter.entry.frag.glsl``).
2. **March (voxels).** From there the ray walks the object's solid slicemap voxel by voxel
   (``refract``'s traversal, ``refract.voxels.glsl``; any affine grid, regular or fitted) until
   it leaves the grid or meets the rest of the scene. Its inside segments are the set voxels,
   and the clear cells right after the exact entry (up to ``refract.SKIP_CELLS``) when a set one
   follows: the voxel-centre boundary lies up to about a voxel inside the exact surface.
   ``d_cam`` at a point is the inside length walked from the entry to it.
3. **Light.** ``d_light(x)`` is the inside length of the light ray reaching x: the masked
   popcount of x's column in the object's solid slicemap *from the light* (orthographic along a
   directional light, a spot's eye-linear frustum), times the slice length along that ray
   (``shadow.solid.glsl``; ``shadow.solid_depth_at`` on the CPU).
4. **Scattering.** Each inside segment [t0, t1] (midpoint x) adds
   ``sigma_s * (pi E phase(theta) exp(-sigma_t d_light(x)) + A) * exp(-sigma_t d_cam(t0))
   * (1 - exp(-sigma_t (t1 - t0))) / sigma_t`` per colour channel: sigma_t = sigma_s + sigma_a,
   ``phase`` Henyey-Greenstein with asymmetry g and theta the angle between the light's travel
   and the direction towards the camera, E the light's intensity (1 lights a white diffuse face
   to white, as ``shadow`` shades) and A the ambient light (arriving unattenuated). A spot
   lights its frustum only. The rest of the scene behind the exit adds through
   exp(-sigma_t d_cam).
5. **The rest of the scene** is ``shadow``'s render of the other objects (``render_shadows``
   with their opacity layers) with, as a ``SolidLayer``, the object's coloured shadow
   exp(-sigma_t d_light). An object alone gets a floor to cast it on.

Not modelled: refraction at the surface (the medium's index is 1), multiple scattering, and the
rest of the scene's shadows *inside* the object (the light reaching x is absorbed by the object
only).

Modules: ``medium`` (the coefficients, checked), ``render`` (the GL render), ``run`` (the
command as one call: scene split, slicemaps read or voxelized, files). Shaders beside them.
"""
from __future__ import annotations

from .medium import MAX_ABS_G, PRESETS, Medium
from .render import ScatterResult, check_slicemaps, render_scatter
from .run import META_KEY, ScatterRun, floor_scene, light_solid_slicemap, report, run_scatter, scatter_camera, split_scene

__all__ = [
    "MAX_ABS_G", "META_KEY", "PRESETS", "Medium", "ScatterResult", "ScatterRun", "check_slicemaps", "floor_scene",
    "light_solid_slicemap", "render_scatter", "report", "run_scatter", "scatter_camera", "split_scene",
]
