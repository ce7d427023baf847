"""Culled and clamped shadow volumes (Lloyd, Wendt, Govindaraju & Manocha 2004, "CC shadow
volumes"), driven by a slicemap of the receivers seen from the light.

Shadow volumes are exact but expensive in fill: every caster's volume runs to infinity and is
rasterized even where nothing can receive its shadow. This module builds each caster's volume,
culls the volumes that cannot change the image and clamps the others to the light depths where
receivers are. The per-pixel counting and the fill measurement run on GL (``cull.gl``); all the
geometry here is numpy, vectorized over triangles.

Light space
-----------
Everything light-side happens in the coordinates of the receiver slicemap's grid: u, v are its
columns and s is the third coordinate ``grid_to_world`` takes (the slice coordinate for an
orthographic grid, projective depth for a perspective one, see ``Grid.for_perspective``). In
(u, v, s) light rays are the lines u, v = const and planes stay planes, so "project along the
light" is "set s", for directional and point lights alike.

Volumes
-------
A caster's *chain* S is its triangles that face the light, wound so that they face it:

* ``silhouette`` (closed, consistently wound meshes): the faces with n . L > 0. Their boundary
  is the silhouette; every light ray behind the caster crosses S once per entry into the mesh.
* ``per-triangle`` (anything else, the fallback for open meshes): every face that is not edge-on,
  flipped to face the light. This is the sum of the per-triangle volumes of the faces; side faces
  that two neighbouring volumes share with opposite orientation cancel, so what is left is the
  mesh's borders and its lit/unlit folds (twice).

The volume is S swept away from the light: S (near cap), one quad per boundary edge of S (the
sides) and, for a point light, S again at infinity, reversed (far cap; a directional light's far
cap is a single point at infinity). Its winding number at a point is the number of times the
light ray to that point crosses S: > 0 exactly where the point is in the caster's shadow. The
unclamped volume uses homogeneous points at infinity (w = 0).

Clamping and culling
--------------------
For each caster the footprint is the set of light columns whose closed square its projection
touches. The receivers' voxels in those columns, at slices behind the caster's nearest point,
are OR-ed into one column mask; its runs of set slices are the receiver intervals. Rules:

(a) no receiver voxel behind the caster in its footprint: culled.
(c) the clamped volume misses the camera's view frustum (all its vertices outside one plane).
(b) every footprint column is covered, over its whole square, by other casters nearer than the
    caster's nearest point (a light-space depth map of the casters' chains, see ``occluders``).

A kept volume is cut to each interval (one piece per interval, closed with caps on the cut
planes); with ``tiles=N`` the footprint is first split into N x N tiles, each with its own
intervals. Cutting a closed surface M by a plane and closing it with the projection (along the
light) of the part that was cut away gives a closed surface whose winding number equals M's on
the kept side and is 0 on the other, so counting through the clamped volumes gives the same
shadow on every receiver.

The receiver slicemap is conservative (``voxelize(mode='conservative')``: every voxel a receiver
triangle touches) on regular orthographic grids, so every receiver point lies in a set voxel;
intervals get half a slice of margin so that no cap plane comes near a receiver. Perspective and
fitted grids (``voxelize.fit_grid``: each column its own slices) have only the sampled surface
mode: the footprint is dilated by one column and each set voxel's interval padded by the depth
slope of the receiver triangles in its column (``sampled_pad``); a receiver triangle that covers
no column centre near a point of it can then still escape, so raise the resolution for fine
receivers.

Depths are compared on planes, never on interpolated depth (see ``cull.gl``): every volume face
carries the world plane it lies in, shared bit for bit by the faces of the unclamped and the
clamped volume that lie in one plane, so both count the same way at a receiver on that plane.

Modules, in the order a run goes through them: ``objects`` (casters and receivers by name),
``lightspace`` (the light grid and (u, v, s) coordinates), ``receivers`` (the receiver map and its
intervals), ``geometry`` (triangle soups: planes, splits, boundaries), ``volumes`` (chains and
unclamped volumes), ``clamp`` (the rules and the clamped pieces; ``results`` holds what they
find), ``occluders`` (rule b), ``gl`` (counting and fill on GL), ``report`` (the JSON report and
the files), ``run`` (the command as one call).

numpy only at import; GL is imported by the functions that need it (``cull.gl`` is imported on
its own).
"""
from __future__ import annotations

from .clamp import clamp_caster, cull_casters
from .geometry import boundary_edges, clip_closed, split_triangles, triangle_planes
from .lightspace import (
    CULL_LIGHTS, DEFAULT_LIGHT_DIRECTION, MAX_POINT_FOV, columns_touched, from_light_space, light_grid, light_plane,
    to_light_space,
)
from .objects import object_faces, select_objects, split_patterns
from .receivers import (
    INTERVAL_MARGIN, RECEIVER_GRIDS, ReceiverMap, build_receiver_map, receiver_mode, sampled_pad, wrap_receiver_map,
)
from .report import VOLUME_FORMATS, interval_report, report, write_volumes
from .results import RULES, CasterResult, CullResult, Piece
from .run import CameraOptionsError, CullRun, cull_light, read_receiver_map, run_cull, run_report
from .volumes import VOLUME_KINDS, Chain, Volume, build_chain, build_chains, full_volume

__all__ = [
    "CULL_LIGHTS", "DEFAULT_LIGHT_DIRECTION", "INTERVAL_MARGIN", "MAX_POINT_FOV", "RECEIVER_GRIDS", "RULES",
    "VOLUME_FORMATS", "VOLUME_KINDS", "CameraOptionsError", "CasterResult", "Chain", "CullResult", "CullRun", "Piece", "ReceiverMap", "Volume",
    "boundary_edges", "build_chain", "build_chains", "build_receiver_map", "clamp_caster", "clip_closed",
    "columns_touched", "cull_casters", "cull_light", "from_light_space", "full_volume", "interval_report", "light_grid",
    "light_plane", "object_faces", "read_receiver_map", "receiver_mode", "report", "run_cull", "run_report", "sampled_pad", "select_objects", "split_patterns",
    "split_triangles", "to_light_space", "triangle_planes", "write_volumes", "wrap_receiver_map",
]
