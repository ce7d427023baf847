"""slicemap: voxelize 3D scenes into bit-packed slicemaps on headless OpenGL.

Library entry points::

    import slicemap_cli as sm
    scene = sm.load_scene("tree.glb")
    grid = sm.Grid.for_bounds(scene.bounds(), axis="z", resolution=256)
    slicemap = sm.voxelize(scene, grid, mode="surface")
    slicemap.write("tree.exr")
    again = sm.Slicemap.read("tree.exr")

The names below are imported on first use (PEP 562), so that ``import slicemap_cli`` (and with
it every ``slicemap`` command, ``--version`` and ``--help`` included) loads nothing heavy until
a command needs it.
"""
from __future__ import annotations

import importlib
import os
from typing import Any

__version__ = "0.1.0"

# numba's parallel kernels prefer OpenMP over TBB: numba would otherwise pick a system libtbb.so.12
# (Debian's python3-openvdb brings one) and load it process-wide, after which lagrange.volume
# (the [vdb] extra, which bundles a newer libtbb.so.12 of the same name) no longer imports.
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")

#: public name -> the module that defines it
_EXPORTS = {
    "FormatError": "errors", "GLUnavailable": "errors", "GridError": "errors", "SceneError": "errors",
    "SlicemapError": "errors",
    "Grid": "grid",
    "Scene": "scene", "SceneObject": "scene", "load_scene": "scene",
    "Slicemap": "slicemap",
    "voxelize": "voxelize",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'slicemap_cli' has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
