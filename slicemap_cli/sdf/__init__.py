"""Signed distance fields: exact to a scene's triangles (numba or GL compute), or the exact
Euclidean distance transform of a slicemap's bits. ``field`` holds the entry points; the
numba kernels (``exact_cpu``) and the GL one (``gl_exact``) load when used."""
from .field import DistanceField, check_grid, distance_from_bits, signed_distance, unsigned_band

__all__ = ["DistanceField", "check_grid", "distance_from_bits", "signed_distance", "unsigned_band"]
