"""numba, imported once for every kernel module, without the SciPy import it does not need.

On import numba checks whether SciPy's BLAS is there (``numba.np.linalg.ensure_blas``) so that
``np.dot`` and ``np.linalg`` can compile; none of our kernels uses them, and the check imports
``scipy.linalg``: 0.4 s of every process that runs a CPU kernel. While numba itself is imported,
SciPy is therefore made unimportable, unless something already imported it (then it costs
nothing more). SciPy imports normally afterwards, for trimesh and anything else.
"""
from __future__ import annotations

import os
import sys
from importlib.abc import MetaPathFinder
from typing import Any


class _NoScipyWhileNumbaImports(MetaPathFinder):
    def find_spec(self, name: str, path: Any = None, target: Any = None) -> None:
        if name == "scipy" or name.startswith("scipy."):
            raise ModuleNotFoundError(f"No module named {name!r} (skipped while numba imports)", name=name)
        return None


def _import_numba() -> Any:
    # Parallel kernels prefer OpenMP over TBB: numba would otherwise pick a system libtbb.so.12
    # (Debian's python3-openvdb brings one) and load it process-wide, after which lagrange.volume
    # (the [vdb] extra, which bundles a newer libtbb.so.12 of the same name) no longer imports.
    os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")
    if "numba" in sys.modules or "scipy" in sys.modules:
        import numba

        return numba
    blocker = _NoScipyWhileNumbaImports()
    sys.meta_path.insert(0, blocker)
    try:
        import numba
        from numba.core.registry import cpu_target

        # The BLAS check runs when the CPU target first loads numba's numpy support, which is
        # otherwise at the first kernel call: do it now, while SciPy is held back.
        cpu_target.target_context.refresh()
    finally:
        sys.meta_path.remove(blocker)
    return numba


numba = _import_numba()
njit = numba.njit
prange = numba.prange

__all__ = ["numba", "njit", "prange"]
