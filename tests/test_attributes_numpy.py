"""The attribute pass in numpy (``attributes_numpy``) against the numba kernels, its oracle.

The numpy twin runs where numba is not loaded (small jobs, and the GL path's ranks and normals);
its records must be bit-identical to the kernels'. The 8-bit sRGB table is checked against the
encoding written out here with Python's own power (the formula of docs/FORMAT.md section 7).
"""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = next((p for p in (REPO.parent / "shared" / "scenes", REPO.parent.parent / "shared" / "scenes")
               if p.is_dir()), None)
NAMES = ("color", "material", "normal")


def encode(x: float) -> int:
    """Linear [0, 1] -> 8-bit sRGB as the kernels compute it: IEC 61966-2-1, rounded half up."""
    s = x * 12.92 if x <= 0.0031308 else 1.055 * x ** (1.0 / 2.4) - 0.055
    return math.floor(s * 255.0 + 0.5)


def test_srgb_table_equals_the_power_formula_at_and_around_every_step():
    from slicemap_cli.voxelize.attributes_numpy import srgb8, srgb8_thresholds

    steps = srgb8_thresholds()
    near = [np.nextafter(t, direction) for t in steps for direction in (0.0, 2.0)] + list(steps)
    rng = np.random.default_rng(7)
    x = np.concatenate([near, rng.random(20000), rng.random(5000) ** 8, [0.0, 1.0, 0.0031308]])
    assert np.array_equal(srgb8(x), [encode(float(v)) for v in x])


def test_srgb_table_in_the_kernel_equals_the_numpy_table():
    from slicemap_cli.jit import njit
    from slicemap_cli.voxelize.attributes_cpu import srgb8 as kernel
    from slicemap_cli.voxelize.attributes_numpy import srgb8, srgb8_table

    @njit
    def encode_all(x, thresholds, base):
        out = np.empty(len(x), np.int64)
        for n in range(len(x)):
            out[n] = kernel(x[n], thresholds, base, len(base) - 1)
        return out

    thresholds, base, _ = srgb8_table()
    x = np.concatenate([np.random.default_rng(3).random(20000), thresholds[:-1], [0.0, 1.0]])
    assert np.array_equal(encode_all(x, thresholds, base), srgb8(x))


def test_record_ranks_in_numpy_equal_the_kernels(monkeypatch):
    from slicemap_cli.voxelize import attributes_cpu, attributes_numpy

    rng = np.random.default_rng(5)
    for shape in [(1, 3, 4), (3, 5, 7), (4, 1, 1), (2, 6, 3)]:
        words = (rng.integers(0, 2**32, shape, dtype=np.uint64) & rng.integers(0, 2**32, shape, dtype=np.uint64))
        words = words.astype(np.uint32)
        words[:, ::2] = 0
        expected = attributes_cpu.record_ranks(words)
        with monkeypatch.context() as patch:
            patch.delitem(sys.modules, "numba")
            got = attributes_numpy.record_ranks(words)
        assert got[2] == expected[2] and got[0].dtype == expected[0].dtype
        assert np.array_equal(got[0], expected[0]) and np.array_equal(got[1], expected[1])


def _records(monkeypatch, scene, slicemap, names, numpy_path: bool):
    from functools import partial

    from slicemap_cli.voxelize import attributes_numpy
    from slicemap_cli.voxelize.attributes import voxel_attributes

    original = attributes_numpy.records_numpy
    taken = []

    def records(*args, **kwargs):
        found = original(*args, **kwargs) if numpy_path else None
        taken.append(found is not None)
        return found

    with monkeypatch.context() as patch:
        patch.setattr(attributes_numpy, "records_numpy", partial(records, even_with_numba=True))
        out = voxel_attributes(scene, slicemap, names)
    assert taken == [numpy_path]
    return out


@pytest.mark.skipif(SHARED is None, reason="shared scenes not found")
@pytest.mark.parametrize("name", ["Duck.glb", "BoxTextured/BoxTextured.gltf", "CesiumMilkTruck.glb"])
def test_numpy_records_equal_the_kernels_on_real_assets(monkeypatch, name):
    import slicemap_cli.jit  # noqa: F401 - the kernels' path
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import voxelize

    scene = load_scene(SHARED / "gltf" / name, attributes=True)
    for mode, axis, resolution, names in [("surface", "z", 64, NAMES), ("solid", "x", 48, NAMES),
                                          ("surface", "y", 40, ("color",)), ("solid", "z", 40, ("material",))]:
        grid = Grid.for_bounds(scene.bounds(), axis=axis, resolution=resolution)
        slicemap = voxelize(scene, grid, mode, "cpu")
        a = _records(monkeypatch, scene, slicemap, names, numpy_path=True)
        b = _records(monkeypatch, scene, slicemap, names, numpy_path=False)
        for field in ("coverage", "color", "normal", "material"):
            x, y = getattr(a, field), getattr(b, field)
            assert (x is None) == (y is None), (mode, axis, field)
            if x is not None:
                assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), (name, mode, axis, field)


@pytest.mark.skipif(SHARED is None, reason="shared scenes not found")
def test_small_cpu_job_with_attributes_does_not_load_numba():
    code = ("import sys\nfrom slicemap_cli.grid import Grid\nfrom slicemap_cli.scene import load_scene\n"
            "from slicemap_cli.voxelize import voxelize\nfrom slicemap_cli.voxelize.attributes import voxel_attributes\n"
            f"scene = load_scene({str(SHARED / 'gltf' / 'Duck.glb')!r}, attributes=True)\n"
            "sm = voxelize(scene, Grid.for_bounds(scene.bounds(), axis='z', resolution=48), 'surface', 'cpu')\n"
            "a = voxel_attributes(scene, sm, ('color', 'material', 'normal'))\n"
            "assert a.coverage.min() > 0 and 'numba' not in sys.modules, sorted(m for m in sys.modules if 'numba' in m)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO)
    assert done.returncode == 0, done.stderr
