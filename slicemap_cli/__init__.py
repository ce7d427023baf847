"""slicemap: voxelize 3D scenes into bit-packed slicemaps on headless OpenGL.

Library entry points::

    import slicemap_cli as sm
    scene = sm.load_scene("tree.glb")
    grid = sm.Grid.for_bounds(scene.bounds(), axis="z", resolution=256)
    slicemap = sm.voxelize(scene, grid, mode="surface")
    slicemap.write("tree.exr")
    again = sm.Slicemap.read("tree.exr")
"""
from .errors import FormatError, GLUnavailable, GridError, SceneError, SlicemapError
from .grid import Grid
from .scene import Scene, SceneObject, load_scene
from .slicemap import Slicemap
from .voxelize import voxelize

__version__ = "0.1.0"

__all__ = [
    "FormatError", "GLUnavailable", "Grid", "GridError", "Scene", "SceneError", "SceneObject",
    "Slicemap", "SlicemapError", "load_scene", "voxelize", "__version__",
]
