"""voxelize.cpu_numpy (small CPU jobs without numba) gives the numba kernels' words bit for bit.

The kernels themselves are checked against independent oracles in test_raster_cpu.py; here the
numpy rules must equal them exactly, ties included: random triangles snapped to half-pixel
coordinates (centres on edges and vertices, depths on slice boundaries), triangles wider than the
kernel's row-span threshold and reaching outside the grid, perspective slice mappings, and real
scenes through the CLI.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from slicemap_cli.voxelize import cpu_numpy
from slicemap_cli.voxelize.cpu import voxelize_cpu

from conftest import SAMPLE_SCENES, SHARED_SCENES


class _Grid:
    """The fields voxelize_numpy reads, for triangles given in grid coordinates."""

    def __init__(self, width, height, depth, ratio=1.0):
        self.width, self.height, self.depth, self.eye_linear_ratio = width, height, depth, ratio
        self.is_fitted = False


def _triangles(seed: int, count: int, size: tuple[int, int, int], snap: float | None, spread: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w, h, d = size
    centres = rng.uniform([-2, -2, -4], [w + 2, h + 2, d + 4], size=(count, 1, 3))
    tris = centres + rng.normal(0, spread, size=(count, 3, 3))
    if snap:
        tris = np.round(tris / snap) * snap
    return tris


CASES = [
    # seed, count, grid, snap, spread, eye-linear ratio
    (1, 300, (24, 20, 64), 0.5, 3.0, 1.0),
    (2, 300, (24, 20, 64), 0.25, 6.0, 1.0),
    (3, 60, (40, 33, 32), None, 20.0, 1.0),    # wide: the kernel narrows rows, numpy does not
    (4, 200, (17, 31, 96), 0.5, 4.0, 0.35),    # slices uniform in eye depth
    (5, 400, (8, 8, 32), 1.0, 2.0, 1.0),       # integer corners: ties everywhere
]


@pytest.mark.parametrize("mode", ["surface", "solid"])
@pytest.mark.parametrize("seed,count,size,snap,spread,ratio", CASES)
def test_numpy_rules_equal_the_kernels(mode, seed, count, size, snap, spread, ratio):
    tris = _triangles(seed, count, size, snap, spread)
    w, h, d = size
    vertices = tris.reshape(-1, 3).astype(np.float32)
    faces = np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)
    expected = voxelize_cpu(vertices.astype(np.float64)[faces], w, h, d, mode, ratio)
    got = cpu_numpy.voxelize_numpy(vertices, faces, _Grid(w, h, d, ratio), mode)
    assert expected.any()
    np.testing.assert_array_equal(got, expected)


def test_numpy_rules_in_blocks(monkeypatch):
    """Candidates split over several blocks (and one triangle bigger than a block)."""
    monkeypatch.setattr(cpu_numpy, "BLOCK_CANDIDATES", 97)
    tris = _triangles(6, 120, (30, 30, 64), 0.5, 5.0)
    tris[0] = [[-5, -5, 3], [40, -5, 10], [-5, 40, 20]]  # ~900 centres alone
    monkeypatch.setattr(cpu_numpy, "TRIANGLE_BLOCK", 50)
    vertices = tris.reshape(-1, 3).astype(np.float32)
    faces = np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3)
    for mode in ("surface", "solid"):
        expected = voxelize_cpu(vertices.astype(np.float64)[faces], 30, 30, 64, mode)
        np.testing.assert_array_equal(cpu_numpy.voxelize_numpy(vertices, faces, _Grid(30, 30, 64), mode), expected)


@pytest.mark.parametrize("band", [1 << 16, 7])
def test_prefix_xor_equals_the_kernel(monkeypatch, band):
    monkeypatch.setattr(cpu_numpy, "BLOCK_CANDIDATES", band)  # 7: one row per band
    from slicemap_cli.voxelize.cpu import _prefix_xor

    rng = np.random.default_rng(8)
    words = rng.integers(0, 2**32, size=(5, 7, 9), dtype=np.uint32)
    words[:, 0, 0] = 0
    words[2, 1, 1] = 0x80000000
    expected = words.copy()
    _prefix_xor(expected)
    cpu_numpy.prefix_xor(words)
    np.testing.assert_array_equal(words, expected)


def test_small_enough_picks_only_what_it_can_do():
    """In a process without numba (as a command starts); with numba loaded the kernels win."""
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from slicemap_cli.voxelize import cpu_numpy\n"
        "class G:\n    width = height = 8; depth = 32; is_fitted = False; eye_linear_ratio = 1.0\n"
        "v = np.array([[0, 0, 1], [4, 0, 1], [0, 4, 1]], np.float32); f = np.array([[0, 1, 2]], np.uint32)\n"
        "bad = v.copy(); bad[0, 0] = np.nan\n"
        "fitted = G(); fitted.is_fitted = True\n"
        "big = np.array([[-1e4, -1e4, 1], [1e4, -1e4, 1], [-1e4, 1e4, 1]], np.float32)\n"
        "class Large(G):\n    width = height = 4096\n"
        "print(cpu_numpy.small_enough(v, f, G(), 'surface'), cpu_numpy.small_enough(v, f, G(), 'solid'),\n"
        "      cpu_numpy.small_enough(v, f, G(), 'conservative'), cpu_numpy.small_enough(bad, f, G(), 'surface'),\n"
        "      cpu_numpy.small_enough(v, f, fitted, 'surface'), cpu_numpy.small_enough(big, f, Large(), 'surface'))\n"
        "import slicemap_cli.jit\n"
        "print(cpu_numpy.small_enough(v, f, G(), 'surface'))\n"
    )
    assert _printed(code) == ["True", "True", "False", "False", "False", "False", "False"]


def _printed(code: str) -> list[str]:
    """What ``code`` prints, word by word, run in a fresh interpreter (no numba loaded yet)."""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    return run.stdout.split()


def test_a_process_that_keeps_voxelizing_moves_to_the_kernels():
    """The numpy rules run a fresh process's small jobs until it has spent NUMBA_START_SECONDS
    in them; later jobs start numba, and the words are the same either way."""
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from slicemap_cli.grid import Grid\n"
        "from slicemap_cli.scene import Scene\n"
        "from slicemap_cli.voxelize import cpu_numpy, voxelize\n"
        "rng = np.random.default_rng(3)\n"
        "scene = Scene.from_arrays(rng.uniform(0, 1, (30, 3)), rng.integers(0, 30, (40, 3)))\n"
        "grid = Grid.for_bounds([[0, 0, 0], [1, 1, 1]], resolution=32)\n"
        "first = voxelize(scene, grid, mode='solid', backend='cpu').words\n"
        "print('numba' in sys.modules, cpu_numpy._numpy_seconds > 0)\n"
        "cpu_numpy._numpy_seconds = cpu_numpy.NUMBA_START_SECONDS  # as if it had run that long\n"
        "later = voxelize(scene, grid, mode='solid', backend='cpu').words\n"
        "print('numba' in sys.modules, np.array_equal(first, later), int(np.count_nonzero(first)) > 0)\n"
    )
    assert _printed(code) == ["False", "True", "True", "True", "True"]


SCENES = [p for p in (SHARED_SCENES / "gltf" / "Duck.glb", SAMPLE_SCENES / "creature.obj") if p.is_file()]


@pytest.mark.parametrize("mode", ["surface", "solid"])
@pytest.mark.parametrize("scene", SCENES, ids=[p.name for p in SCENES])
def test_cli_small_cpu_job_runs_without_numba_and_equals_the_kernels(tmp_path, scene, mode):
    """`voxelize --backend cpu` of a small scene imports no numba, and writes the kernels' bits."""
    out = tmp_path / "numpy.npy"
    code = (
        "import sys\n"
        "from slicemap_cli.cli.main import cli\n"
        f"args = ['-q', 'voxelize', {str(scene)!r}, '-r', '48', '--mode', {mode!r}, '--backend', 'cpu', '-o', {str(out)!r}]\n"
        "try:\n    cli(args)\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
        "print('numba' in sys.modules)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "False"
    from slicemap_cli.formats import read
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize.cpu import voxelize_cpu_indexed
    from slicemap_cli.voxelize.prepare import grid_triangles

    written = read(out)
    scene_data = load_scene(scene, compute_watertight=False)
    vertices, faces = grid_triangles(scene_data, written.grid)
    np.testing.assert_array_equal(written.words, voxelize_cpu_indexed(vertices, faces, written.grid, mode))
