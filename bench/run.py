"""`make bench`: slicemap beside the voxelizers people use, in one run, on the same grids.

    .venv-bench/bin/python bench/run.py            # everything (10-11 min on 2 shared cores)
    BENCH_QUICK=1 .venv-bench/bin/python bench/run.py   # dragon only, no trimesh, fewer points (~2.5 min)
    .venv-bench/bin/python bench/run.py --parts side,e2e     # a subset (side, scaling, e2e, startup, extras, anim, attributes, batch, scatter, sdf)

What it measures (see bench/README.md for the caveats):

* side by side at 512^3 per mesh (Stanford bunny, igea, dragon from ../shared/scenes/classic,
  or a generated bumpy icosphere): slicemap --mode solid (gl, cpu) against VTK's
  vtkPolyDataToImageStencil and cuda_voxelizer's CPU solid path (the CudaVox wheel, in its own
  venv with numpy 1.x); slicemap --mode conservative (gl, cpu) against Open3D's
  create_from_triangle_mesh_within_bounds, cuda_voxelizer's CPU surface path and trimesh's
  voxelized; trimesh voxelized + fill beside solid; slicemap surface at 512^3 and 1024^3 on the
  dragon. Every mesh is translated and scaled so its bounding box starts at 0 and its longest
  side spans R; every tool gets the same R x R x R grid of unit voxels [0, R]^3.
* scoring: solid results against slicemap's CPU solid (parity at voxel centres), conservative and
  surface results against slicemap_cli.voxelize.conservative_cpu (closed voxel box meets triangle):
  IoU, recall, precision.
* scaling: time against triangle count (generated icospheres, 20k to 5.2M) at 512^3 and against
  resolution (128^3 to 2048^3) on the dragon, slicemap gl and cpu, surface and solid; a table and
  bench/scaling.png.
* end to end: `slicemap voxelize dragon_vrip.ply --resolution 512 -o d.exr`, process start to file,
  with its -v stage lines and a `python -X importtime` summary.
* start-up: whole processes as a user runs them (bench/startup.py): --version, --help, a small
  glTF on both backends, the dragon solid and conservative beside VTK's and Open3D's own whole
  processes (their reader, their voxelizer, a numpy write), the dragon's load, numba's compile
  time on a first run; each ratio printed beside the kernel-only ratio of the side part.
* batch: whole libraries (bench/batch.py): 405 generated assets in every scene format at 64^3 and
  128^3 to .binvox, one process per asset against voxelize --jobs 2 and slicemap batch on a Dask
  LocalCluster of 1 and 2 workers.
* extras, when their scripts are here and import: bench/volume_refract.py, bench/scale.py,
  bench/cull.py.

Every measurement runs in a fresh child process (`run.py --worker SPEC`), so its peak RSS is its
own; the timed part is the voxelization call only (mesh arrays already in memory in the tool's
own types), median of 3 runs (trimesh: 1) after one untimed warm-up for slicemap (shader
compilation, numba caches). Results, the machine and the load average go to bench/results.json.
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
CLASSIC = REPO.parent / "shared" / "scenes" / "classic"
CLASSIC_MESHES = [("bunny", "stanford-bunny.obj"), ("igea", "igea_tris.ply"), ("dragon", "dragon_vrip.ply")]
#: Generated meshes are cached here between runs (deterministic, keyed by this version).
MESH_CACHE = REPO / "out" / "bench-meshes"
MESH_VERSION = 1
CUDAVOX_VENV = Path(os.environ.get("CUDAVOX_VENV", REPO / ".venv-cudavox"))
SIDE_R = 512
PEER_TIMEOUT = 600

#: The issue's targets (issue 9).
TARGET_SOLID = 10.0  # x faster than VTK stencil and cuda_voxelizer CPU solid
TARGET_CONSERVATIVE = 3.0  # x faster than Open3D, recall 1.0
TARGET_SURFACE_1024 = 0.5  # s, dragon at 1024^3
TARGET_E2E = 3.0  # s, slicemap voxelize dragon --resolution 512 -o d.exr


def say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def peak_rss_mb() -> float:
    """This process's peak resident set in MiB.

    /proc's VmHWM, not ru_maxrss: Linux carries ru_maxrss across fork and exec, so a worker
    started from this (large) bench process would report the parent's size as its own.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def load_average() -> list[float]:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


# ------------------------------------------------------------------------------------ meshes
def bumpy_icosphere(subdivisions: int):
    """(V, 3) float64, (F, 3) int64: an icosphere with 16 smooth bumps (20 * 4**n triangles)."""
    import numpy as np
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(16, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    bump = np.zeros(len(vertices))
    for d in directions:  # a loop, not (V, 16): 5M vertices would need 650 MB
        bump += np.exp(8 * (vertices @ d - 1))
    return vertices * (1 + 0.3 * bump)[:, None], np.asarray(mesh.faces, dtype=np.int64)


def unit_box(vertices):
    """(N, 3) float64 ``vertices`` translated to start at 0 and divided by their longest side."""
    import numpy as np

    vertices = np.asarray(vertices, dtype=np.float64)
    low = vertices.min(axis=0)
    return (vertices - low) / float((vertices.max(axis=0) - low).max())


def save_unit_mesh(path: Path, vertices, faces, source: str) -> None:
    """Store the mesh translated to start at 0 and divided by its longest side.

    Workers multiply by R (a power of two here, so exactly): the longest side then spans exactly
    [0, R] and the mesh touches the grid's far face, as the issue's protocol has it.
    """
    import numpy as np

    unit = unit_box(vertices)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, vertices=unit, faces=np.asarray(faces, dtype=np.int64), source=np.array(source))
    tmp.replace(path)


def prepare_meshes(folder: Path, quick: bool) -> list[dict]:
    """The side-by-side meshes as unit .npz files in ``folder``: [{name, path, triangles, source}]."""
    import numpy as np
    import trimesh

    out = []
    wanted = [("dragon", "dragon_vrip.ply")] if quick else CLASSIC_MESHES
    for name, file in wanted:
        source = CLASSIC / file
        if not source.exists():
            continue
        mesh = trimesh.load(source, process=False, force="mesh")
        path = folder / f"{name}.npz"
        save_unit_mesh(path, mesh.vertices, mesh.faces, str(source))
        check = mesh.copy()
        check.merge_vertices()
        out.append({"name": name, "path": str(path), "triangles": int(len(mesh.faces)), "source": str(source),
                    "watertight": bool(check.is_watertight)})
    if not out:
        # No shared scenes: the same >= 1M-triangle bumpy icosphere as before.
        path = generated_mesh(8)
        faces = int(np.load(path)["faces"].shape[0])
        out.append({"name": "generated", "path": str(path), "triangles": faces,
                    "source": "bumpy icosphere, 8 subdivisions", "watertight": True})
    return out


def generated_mesh(subdivisions: int) -> Path:
    path = MESH_CACHE / f"ico{subdivisions}-v{MESH_VERSION}.npz"
    if not path.exists():
        say(f"bench: generating a bumpy icosphere with {20 * 4 ** subdivisions} triangles (cached in {MESH_CACHE})")
        vertices, faces = bumpy_icosphere(subdivisions)
        save_unit_mesh(path, vertices, faces, f"bumpy icosphere, {subdivisions} subdivisions")
    return path


# ------------------------------------------------------------------------------------ workers
# Each runs in its own process; only the standard library is imported at the top of this file
# so the CudaVox venv (numpy 1.x, nothing else) can run it too.

def _mesh_at(path: str, resolution: int):
    import numpy as np

    data = np.load(path)
    return data["vertices"] * float(resolution), data["faces"]


def _save_bits(path: str | None, bits) -> None:
    """bits: (W, H, D/8) uint8, np.packbits of dense[x, y, z] along z, little bit order."""
    if path:
        import numpy as np

        np.save(path, bits)


def _dense_to_bits(dense):
    import numpy as np

    return np.packbits(np.asarray(dense, dtype=bool), axis=2, bitorder="little")


def _indices_to_bits(indices, resolution: int):
    """(N, 3) integer voxel indices (x, y, z) -> bits; those outside [0, R)^3 are dropped."""
    import numpy as np

    indices = np.asarray(indices, dtype=np.int64).reshape(-1, 3)
    inside = np.all((indices >= 0) & (indices < resolution), axis=1)
    dense = np.zeros((resolution,) * 3, dtype=bool)
    dense[tuple(indices[inside].T)] = True
    return _dense_to_bits(dense), int((~inside).sum())


def _timed_runs(call, repeats: int, budget: float = float("inf")):
    """Run ``call`` up to ``repeats`` times (at least once, fewer once ``budget`` seconds are
    spent); returns (median seconds, all seconds, last result)."""
    times, result = [], None
    while len(times) < repeats and (not times or sum(times) < budget):
        start = time.perf_counter()
        result = call()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times, result


def work_slicemap(spec: dict) -> list[dict]:
    """slicemap-gl / slicemap-cpu: one row per (mesh, resolution) in spec['cases']."""
    import numpy as np

    from slicemap_cli import gl
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import Scene
    from slicemap_cli.timings import Timings
    from slicemap_cli.voxelize import SCAN_ENV, GLVoxelizer, voxelize

    # slicemap-gl: the GL backend as it chooses its surface/solid path on this driver;
    # slicemap-gl-raster / -compute: that path forced (voxelize.scan_path).
    backend, _, scan = spec["tool"].split("-", 1)[1].partition("-")
    if scan:
        os.environ[SCAN_ENV] = scan
    mode = spec["mode"]
    if backend == "cpu":
        # The numba kernels, as a process runs them once it has started numba: a fresh process's
        # first jobs may run in the numpy rules instead (cpu_numpy), whose cost the whole-process
        # rows of the start-up part measure.
        import slicemap_cli.voxelize.cpu  # noqa: F401
    ctx = gl.create_context() if backend == "gl" else None
    renderer = gl.renderer(ctx) if ctx is not None else None
    gl_path = GLVoxelizer.of(ctx).scan if ctx is not None else None
    rows = []
    for case in spec["cases"]:
        r = case["resolution"]
        vertices, faces = _mesh_at(case["mesh"], r)
        scene = Scene.from_arrays(vertices, faces)
        grid = Grid.for_bounds([[0, 0, 0], [r, r, r]], resolution=r)
        assert grid.shape == (r, r, r), grid.shape
        if spec.get("warmup") == "thin":
            # Same depth, so the same GL programs and passes, and the same numba kernels, on an
            # 8 x 8 column grid: compiles everything without a second full-size run.
            thin = Grid.for_bounds([[0, 0, 0], [r, r, r]], size=(8, 8, r))
            voxelize(scene, thin, mode=mode, backend=backend, ctx=ctx)
        else:
            voxelize(scene, grid, mode=mode, backend=backend, ctx=ctx)  # warm-up: shaders, JIT, caches
        stages = []

        def call():
            timings = Timings()
            out = voxelize(scene, grid, mode=mode, backend=backend, ctx=ctx, timings=timings)
            stages.append(timings.stages)
            return out

        seconds, all_seconds, result = _timed_runs(call, spec["repeats"], spec.get("budget", float("inf")))
        row = {"tool": spec["tool"], "mode": mode, "resolution": r, "mesh_file": case["mesh"],
               "triangles": int(len(faces)), "seconds": seconds, "all_seconds": all_seconds,
               "stages": {k: statistics.median(s.get(k, 0.0) for s in stages) for k in stages[0]},
               "voxels_set": result.count(), "renderer": renderer}
        if gl_path and mode != "conservative":
            row["gl_path"] = gl_path
        if case.get("ties") and backend == "cpu" and mode in ("surface", "solid"):
            # Voxels two correct implementations of the sampling rules may set differently
            # (pixel centres on edges, depths at slice centres): GL is compared outside them.
            from slicemap_cli.voxelize.ties import ambiguous_cpu
            from slicemap_cli.voxelize import grid_triangles

            tri_v, tri_f = grid_triangles(scene, grid)
            ties = ambiguous_cpu(tri_v.astype(np.float64)[tri_f], r, r, r, mode)
            _save_bits(case["ties"], np.ascontiguousarray(ties.transpose(2, 1, 0)).view(np.uint8))
            del ties
        if case.get("bits"):
            # words (D/32, H, W) uint32 -> (W, H, D/8) bytes: little-endian words are the bits
            # of slices 32q..32q+31, LSB first, i.e. packbits(..., bitorder="little") along z.
            _save_bits(case["bits"], np.ascontiguousarray(result.words.transpose(2, 1, 0)).view(np.uint8))
        del result
        rows.append(row)
    if ctx is not None:
        gl.release_context(ctx)
    return rows


def work_vtk(spec: dict) -> list[dict]:
    """VTK vtkPolyDataToImageStencil (what PyVista's voxelize_binary_mask calls): solid, sampled at
    voxel centres (output origin 0.5). Timed: the stencil's Update; the conversion to an image is
    recorded beside it."""
    import numpy as np
    import vtk
    from vtk.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy

    case = spec["cases"][0]
    r = case["resolution"]
    vertices, faces = _mesh_at(case["mesh"], r)
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(np.ascontiguousarray(vertices), deep=True))
    cells = vtk.vtkCellArray()
    offsets = np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64)
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(faces.ravel(), dtype=np.int64), deep=True))
    poly = vtk.vtkPolyData()
    poly.SetPoints(points)
    poly.SetPolys(cells)
    made = []

    def call():
        stencil = vtk.vtkPolyDataToImageStencil()
        stencil.SetInputData(poly)
        stencil.SetOutputOrigin(0.5, 0.5, 0.5)
        stencil.SetOutputSpacing(1.0, 1.0, 1.0)
        stencil.SetOutputWholeExtent(0, r - 1, 0, r - 1, 0, r - 1)
        stencil.Update()
        made.append(stencil)
        return stencil

    seconds, all_seconds, stencil = _timed_runs(call, spec["repeats"])
    start = time.perf_counter()
    to_image = vtk.vtkImageStencilToImage()
    to_image.SetInputConnection(stencil.GetOutputPort())
    to_image.SetInsideValue(1)
    to_image.SetOutsideValue(0)
    to_image.SetOutputScalarTypeToUnsignedChar()
    to_image.Update()
    image_seconds = time.perf_counter() - start
    dense_zyx = vtk_to_numpy(to_image.GetOutput().GetPointData().GetScalars()).reshape(r, r, r)
    dense = dense_zyx.transpose(2, 1, 0) != 0  # VTK images run x fastest
    _save_bits(case.get("bits"), _dense_to_bits(dense))
    return [{"tool": "vtk", "mode": "solid", "resolution": r, "mesh_file": case["mesh"],
             "triangles": int(len(faces)), "seconds": seconds, "all_seconds": all_seconds,
             "to_image_seconds": image_seconds, "voxels_set": int(dense.sum()),
             "version": vtk.vtkVersion.GetVTKVersion()}]


def work_open3d(spec: dict) -> list[dict]:
    """Open3D VoxelGrid.create_from_triangle_mesh_within_bounds on [0, R]^3, voxel size 1."""
    import numpy as np
    import open3d as o3d

    case = spec["cases"][0]
    r = case["resolution"]
    vertices, faces = _mesh_at(case["mesh"], r)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                     o3d.utility.Vector3iVector(np.asarray(faces, np.int32)))
    low, high = np.zeros(3), np.full(3, float(r))
    seconds, all_seconds, grid = _timed_runs(
        lambda: o3d.geometry.VoxelGrid.create_from_triangle_mesh_within_bounds(mesh, 1.0, low, high),
        spec["repeats"])
    indices = np.array([v.grid_index for v in grid.get_voxels()], dtype=np.int64).reshape(-1, 3)
    # grid_index counts from the grid's origin, which is min_bound here.
    offset = np.round(np.asarray(grid.origin)).astype(np.int64)
    bits, dropped = _indices_to_bits(indices + offset, r)
    _save_bits(case.get("bits"), bits)
    return [{"tool": "open3d", "mode": "conservative", "resolution": r, "mesh_file": case["mesh"],
             "triangles": int(len(faces)), "seconds": seconds, "all_seconds": all_seconds,
             "voxels_set": int(len(indices)), "outside_grid": dropped, "version": o3d.__version__}]


def work_cudavox(spec: dict) -> list[dict]:
    """cuda_voxelizer's CPU (OpenMP) path through the CudaVox wheel: surface (Schwarz-Seidel
    triangle/box test, not conservative at contacts) or solid (its parity fill)."""
    import numpy as np

    import CudaVox

    case = spec["cases"][0]
    r = case["resolution"]
    solid = spec["mode"] == "solid"
    vertices, faces = _mesh_at(case["mesh"], r)
    args = dict(Triangles=np.ascontiguousarray(faces, dtype=np.int64), Tetra=np.zeros((0, 4), np.int64),
                Greyscale=np.full((1, len(faces)), 255, np.int64), Points=vertices.astype(np.float32),
                Bbox_min=np.zeros(3, np.float32), Bbox_max=np.full(3, r, np.float32), gridsize=r,
                forceCPU=True, solid=solid, use_tetra=False)
    seconds, all_seconds, vox = _timed_runs(lambda: CudaVox.run(**args), spec["repeats"])
    dense = np.asarray(vox) != 0  # (x, y, z)
    _save_bits(case.get("bits"), _dense_to_bits(dense))
    return [{"tool": "cuda_voxelizer", "mode": "solid" if solid else "conservative", "resolution": r,
             "mesh_file": case["mesh"], "triangles": int(len(faces)), "seconds": seconds,
             "all_seconds": all_seconds, "voxels_set": int(dense.sum()), "version": "CudaVox 1.7.0 (CPU)",
             "numpy": np.__version__}]


def work_trimesh(spec: dict) -> list[dict]:
    """trimesh voxelized (subdivide) then fill, once. The mesh is shifted by -1/2 so trimesh's
    voxel centres (integer multiples of the pitch) are our voxel centres i + 1/2."""
    import numpy as np
    import trimesh

    case = spec["cases"][0]
    r = case["resolution"]
    vertices, faces = _mesh_at(case["mesh"], r)
    mesh = trimesh.Trimesh(vertices - 0.5, faces, process=False)
    start = time.perf_counter()
    surface = mesh.voxelized(pitch=1.0)
    t_surface = time.perf_counter() - start
    filled = surface.copy().fill()
    t_solid = time.perf_counter() - start
    rows = []
    for mode, vox, seconds, key in (("conservative", surface, t_surface, "bits"),
                                    ("solid", filled, t_solid, "bits_solid")):
        indices = np.round(np.asarray(vox.points)).astype(np.int64)
        bits, dropped = _indices_to_bits(indices, r)
        _save_bits(case.get(key), bits)
        rows.append({"tool": "trimesh", "mode": mode, "resolution": r, "mesh_file": case["mesh"],
                     "triangles": int(len(faces)), "seconds": seconds, "all_seconds": [seconds],
                     "voxels_set": int(len(indices)), "outside_grid": dropped, "version": trimesh.__version__,
                     "note": "voxelized" if mode == "conservative" else "voxelized + fill (both timed)"})
    return rows


WORKERS = {"slicemap-gl": work_slicemap, "slicemap-gl-raster": work_slicemap, "slicemap-cpu": work_slicemap,
           "vtk": work_vtk, "open3d": work_open3d, "cuda_voxelizer": work_cudavox, "trimesh": work_trimesh}


def worker_main(spec_text: str) -> None:
    spec = json.loads(spec_text)
    rows = WORKERS[spec["tool"]](spec)
    for row in rows:
        row["peak_rss_mb"] = peak_rss_mb()
    Path(spec["out"]).write_text(json.dumps(rows))


def run_worker(spec: dict, tmp: Path, python: str | None = None, timeout: float = PEER_TIMEOUT) -> list[dict]:
    """Run one worker in a fresh process; returns its rows, or one row saying why it was skipped."""
    spec = dict(spec, out=str(tmp / f"rows-{time.monotonic_ns()}.json"))
    base = {"tool": spec["tool"], "mode": spec.get("mode"), "resolution": spec["cases"][0]["resolution"],
            "mesh_file": spec["cases"][0]["mesh"]}
    load = load_average()
    cmd = [python or sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return [dict(base, skipped=f"timed out after {timeout:.0f} s", load1=load[:1])]
    wall = time.perf_counter() - start
    if proc.returncode != 0 or not Path(spec["out"]).exists():
        lines = [x for x in proc.stderr.strip().splitlines() if x.strip()] or ["?"]
        return [dict(base, skipped=f"failed ({proc.returncode}): {lines[-1][:200]}", load1=load[:1])]
    rows = json.loads(Path(spec["out"]).read_text())
    for row in rows:
        row["load1"] = load[0] if load else None
        row["process_wall_seconds"] = wall
    return rows


# ------------------------------------------------------------------------------------ scoring
def popcount_bytes(array) -> int:
    import numpy as np

    if hasattr(np, "bitwise_count"):
        return int(np.bitwise_count(array).sum(dtype=np.int64))
    table = np.array([bin(i).count("1") for i in range(256)], dtype=np.uint8)
    return int(table[array].sum(dtype=np.int64))


def score(bits_path: str, reference_path: str, ties_path: str | None = None) -> dict:
    """Voxel-for-voxel agreement of a result with a reference (both packed bit files); with
    ``ties_path``, also the number of differing voxels outside the reference's tie mask."""
    import numpy as np

    a, b = np.load(bits_path), np.load(reference_path)
    if a.shape != b.shape:
        return {"error": f"shape {a.shape} vs reference {b.shape}"}
    both = popcount_bytes(a & b)
    na, nb = popcount_bytes(a), popcount_bytes(b)
    union = na + nb - both
    out = {"iou": both / union if union else 1.0, "recall": both / nb if nb else 1.0,
           "precision": both / na if na else 1.0, "missed": nb - both, "extra": na - both}
    if ties_path and Path(ties_path).exists():
        out["differ_outside_ties"] = popcount_bytes((a ^ b) & ~np.load(ties_path))
    return out


# ------------------------------------------------------------------------------------ parts
def cudavox_python() -> tuple[str | None, str]:
    """The CudaVox venv's python if CudaVox imports there, else (None, why)."""
    python = CUDAVOX_VENV / "bin" / "python"
    if not python.exists():
        return None, f"{CUDAVOX_VENV} does not exist (scripts/bootstrap.sh --bench makes it)"
    probe = subprocess.run([str(python), "-c", "import CudaVox, numpy; print(numpy.__version__)"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        tail = (probe.stderr.strip().splitlines() or ["?"])[-1]
        return None, f"CudaVox does not import in {CUDAVOX_VENV}: {tail}"
    return str(python), f"numpy {probe.stdout.strip()}"


def importable(module: str) -> tuple[bool, str]:
    probe = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True, text=True)
    return probe.returncode == 0, (probe.stderr.strip().splitlines() or [""])[-1]


def side_by_side(meshes: list[dict], tmp: Path, repeats: int, quick: bool) -> tuple[list[dict], dict]:
    r = SIDE_R
    rows: list[dict] = []
    notes: dict = {}
    cuda_python, cuda_why = cudavox_python()
    notes["cuda_voxelizer"] = cuda_why if cuda_python is None else f"CudaVox 1.7.0 in {CUDAVOX_VENV} ({cuda_why})"
    have = {m: importable(m) for m in ("vtk", "open3d", "trimesh")}
    for module, (ok, why) in have.items():
        if not ok:
            notes[module] = f"does not import in {sys.executable}: {why}"

    def bits(name: str) -> str:
        return str(tmp / f"{name}.npy")

    def add(spec: dict, python: str | None = None, skip: str | None = None) -> None:
        label = f"{spec['tool']} {spec.get('mode', '')} {Path(spec['cases'][0]['mesh']).stem} {spec['cases'][0]['resolution']}^3"
        if skip:
            rows.append({"tool": spec["tool"], "mode": spec.get("mode"), "resolution": spec["cases"][0]["resolution"],
                         "mesh_file": spec["cases"][0]["mesh"], "skipped": skip})
            say(f"bench: {label}: skipped ({skip})")
            return
        say(f"bench: {label} ...")
        got = run_worker(spec, tmp, python)
        for row in got:
            row["bits"] = spec["cases"][0].get("bits_solid" if row.get("mode") == "solid" and spec["tool"] == "trimesh" else "bits")
            if "skipped" in row:
                say(f"bench:   skipped: {row['skipped']}")
        rows.extend(got)

    for mesh in meshes:
        name, path = mesh["name"], mesh["path"]
        for mode in ("solid", "conservative"):
            # cpu first: it is the reference. The GL rasterizer path too where the default
            # is the compute one (llvmpipe), so both are measured on this driver.
            tools = ["slicemap-cpu", "slicemap-gl"] + (["slicemap-gl-raster"] if mode == "solid" else [])
            for tool in tools:
                add({"tool": tool, "mode": mode, "repeats": repeats,
                     "cases": [{"mesh": path, "resolution": r, "bits": bits(f"{name}-{mode}-{tool}-{r}"),
                                "ties": bits(f"{name}-{mode}-ties-{r}")}]})
        add({"tool": "vtk", "mode": "solid", "repeats": repeats,
             "cases": [{"mesh": path, "resolution": r, "bits": bits(f"{name}-solid-vtk-{r}")}]},
            skip=None if have["vtk"][0] else notes.get("vtk"))
        for mode in ("solid", "conservative"):
            add({"tool": "cuda_voxelizer", "mode": mode, "repeats": repeats,
                 "cases": [{"mesh": path, "resolution": r, "bits": bits(f"{name}-{mode}-cuda-{r}")}]},
                python=cuda_python, skip=None if cuda_python else cuda_why)
        add({"tool": "open3d", "mode": "conservative", "repeats": repeats,
             "cases": [{"mesh": path, "resolution": r, "bits": bits(f"{name}-conservative-open3d-{r}")}]},
            skip=None if have["open3d"][0] else notes.get("open3d"))
        if quick:
            rows.append({"tool": "trimesh", "mode": "solid", "resolution": r, "mesh_file": path,
                         "skipped": "BENCH_QUICK: trimesh takes ~40-70 s and 5-6 GB per mesh"})
        else:
            add({"tool": "trimesh", "mode": "solid", "repeats": 1,
                 "cases": [{"mesh": path, "resolution": r, "bits": bits(f"{name}-conservative-trimesh-{r}"),
                            "bits_solid": bits(f"{name}-solid-trimesh-{r}")}]},
                skip=None if have["trimesh"][0] else notes.get("trimesh"))
    # Surface mode (the paper's) on the largest mesh at 512^3 and 1024^3, with the exact
    # conservative reference at 1024^3 to score it.
    big = max(meshes, key=lambda m: m["triangles"])
    for res in (512, 1024):
        if res != r:
            add({"tool": "slicemap-cpu", "mode": "conservative", "repeats": 1,
                 "cases": [{"mesh": big["path"], "resolution": res,
                            "bits": bits(f"{big['name']}-conservative-slicemap-cpu-{res}")}]})
        for tool in ("slicemap-cpu", "slicemap-gl", "slicemap-gl-raster"):
            add({"tool": tool, "mode": "surface", "repeats": repeats,
                 "cases": [{"mesh": big["path"], "resolution": res, "bits": bits(f"{big['name']}-surface-{tool}-{res}"),
                            "ties": bits(f"{big['name']}-surface-ties-{res}")}]})

    by_file = {m["path"]: m for m in meshes}
    for row in rows:
        mesh = by_file.get(row.get("mesh_file"))
        row["mesh"] = mesh["name"] if mesh else "?"
        if "skipped" in row or not row.get("bits"):
            continue
        reference_mode = "solid" if row["mode"] == "solid" else "conservative"
        ref = bits(f"{row['mesh']}-{reference_mode}-slicemap-cpu-{row['resolution']}")
        if Path(ref).exists() and Path(row["bits"]).exists():
            row["score"] = score(row["bits"], ref)
            row["reference"] = ("slicemap-cpu solid (parity at voxel centres)" if reference_mode == "solid"
                                else "voxelize.conservative_cpu (closed box meets triangle)")
        if row["tool"].startswith("slicemap-gl") and row["mode"] in ("surface", "solid"):
            # GL against the CPU backend's same rules: equal outside the documented ties?
            same = bits(f"{row['mesh']}-{row['mode']}-slicemap-cpu-{row['resolution']}")
            if Path(same).exists() and Path(row["bits"]).exists():
                row["vs_cpu"] = score(row["bits"], same, bits(f"{row['mesh']}-{row['mode']}-ties-{row['resolution']}"))
    for row in rows:
        row.pop("bits", None)
    return rows, notes


def scaling(tmp: Path, repeats: int, quick: bool, side_meshes: list[dict]) -> dict:
    """Time against triangles (generated, 512^3) and against resolution (the dragon or the
    largest side-by-side mesh): slicemap gl and cpu, surface and solid."""
    levels = (5, 6, 7, 8) if quick else (5, 6, 7, 8, 9)
    resolutions = (128, 256, 512, 1024) if quick else (128, 256, 512, 1024, 2048)
    tri_meshes = [str(generated_mesh(n)) for n in levels]
    big = max(side_meshes, key=lambda m: m["triangles"])
    rows = []
    for tool in ("slicemap-gl", "slicemap-cpu"):
        for mode in ("surface", "solid"):
            cases = [{"mesh": m, "resolution": 512, "sweep": "triangles"} for m in tri_meshes]
            cases += [{"mesh": big["path"], "resolution": res, "sweep": "resolution"} for res in resolutions]
            say(f"bench: scaling {tool} {mode}: {len(tri_meshes)} meshes at 512^3, {big['name']} at "
                f"{', '.join(map(str, resolutions))} ...")
            # One process per (backend, mode) for the whole sweep; each point is warmed up on a
            # thin grid of the same depth, then timed up to `repeats` times while under 20 s in
            # all: 3 runs even at 2048^3, where a single run was noise (CPU solid: 0.8 to 3.1 s).
            got = run_worker({"tool": tool, "mode": mode, "repeats": repeats, "budget": 20.0, "warmup": "thin",
                              "cases": cases}, tmp, timeout=900)
            for row, case in zip(got, cases):
                row["sweep"] = case["sweep"]
            rows.extend(got)
    return {"rows": rows, "resolution_mesh": big["name"], "levels": list(levels),
            "check": scaling_check(rows)}


def scaling_check(rows: list[dict]) -> list[dict]:
    """Does time grow no faster than triangles (at fixed R) and voxels R^3 (at fixed mesh)?

    For each step between neighbouring points the local exponent log(t2/t1) / log(x2/x1) is
    computed (x: triangles, or R^3 voxels); linear growth is 1. A sweep passes when its largest
    exponent is at most 1.2 (the margin is the noise of this shared machine).
    """
    out = []
    groups: dict = {}
    for row in rows:
        if "seconds" in row and "sweep" in row:
            groups.setdefault((row["tool"], row["mode"], row["sweep"]), []).append(row)
    for (tool, mode, sweep), group in groups.items():
        key = (lambda x: x["triangles"]) if sweep == "triangles" else (lambda x: x["resolution"] ** 3)
        group = sorted(group, key=key)
        exponents = []
        for a, b in zip(group, group[1:]):
            if key(b) > key(a) and a["seconds"] > 0:
                exponents.append(math.log(b["seconds"] / a["seconds"]) / math.log(key(b) / key(a)))
        worst = max(exponents) if exponents else float("nan")
        out.append({"tool": tool, "mode": mode, "sweep": sweep, "exponents": exponents, "worst": worst,
                    "pass": bool(exponents) and worst <= 1.2})
    return out


def plot_scaling(result: dict, target: Path) -> str | None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        return f"matplotlib missing ({exc})"
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    styles = {("slicemap-gl", "surface"): "o-", ("slicemap-gl", "solid"): "s-",
              ("slicemap-cpu", "surface"): "o--", ("slicemap-cpu", "solid"): "s--"}
    for (tool, mode), style in styles.items():
        for ax, sweep, xkey in ((axes[0], "triangles", "triangles"), (axes[1], "resolution", "resolution")):
            pts = sorted((r[xkey], r["seconds"]) for r in result["rows"]
                         if r.get("tool") == tool and r.get("mode") == mode and r.get("sweep") == sweep
                         and "seconds" in r)
            if pts:
                ax.plot(*zip(*pts), style, label=f"{tool} {mode}")
    for ax in axes:
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylabel("seconds (voxelization call)")
    axes[0].set_xscale("log")
    axes[1].set_xscale("log", base=2)
    res = sorted({r["resolution"] for r in result["rows"] if r.get("sweep") == "resolution"})
    axes[1].set_xticks(res, [str(x) for x in res])
    axes[1].minorticks_off()
    # Linear-growth guides through the first gl surface point.
    axes[0].set_xlabel("triangles (bumpy icospheres), 512^3 grid")
    axes[1].set_xlabel(f"resolution R (R^3 grid), {result['resolution_mesh']}")
    for ax, sweep, power in ((axes[0], "triangles", 1), (axes[1], "resolution", 3)):
        xs = sorted({r["triangles" if sweep == "triangles" else "resolution"] for r in result["rows"]
                     if r.get("sweep") == sweep and "seconds" in r})
        ys = [r["seconds"] for r in result["rows"] if r.get("sweep") == sweep and "seconds" in r]
        if len(xs) >= 2 and ys:
            top = max(ys)
            ax.plot([xs[0], xs[-1]], [top * (xs[0] / xs[-1]) ** power, top], ":", color="grey",
                    label="linear in " + ("triangles" if power == 1 else "voxels (R^3)"))
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    fig.suptitle(f"slicemap voxelization time, {cpu_model()}, {os.cpu_count()} CPUs", fontsize=9)
    fig.tight_layout()
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return None


def slicemap_exe() -> Path:
    """The user's slicemap (the .venv `make demo` uses), else the bench venv's."""
    for exe in (REPO / ".venv" / "bin" / "slicemap", Path(sys.executable).parent / "slicemap"):
        if exe.exists():
            return exe
    raise FileNotFoundError("no slicemap executable in .venv or the bench venv")


def end_to_end(mesh_path: Path, resolution: int, out_dir: Path, repeats: int) -> dict:
    """`slicemap voxelize MESH --resolution R -o d.exr`: process start to file on disk, and where
    the time goes (interpreter, imports, -v stages, the rest)."""
    exe = slicemap_exe()
    python = exe.parent / "python"
    target = out_dir / "bench_e2e.exr"
    cmd = [str(exe), "-q", "voxelize", str(mesh_path), "--resolution", str(resolution), "-o", str(target)]
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        times.append(time.perf_counter() - start)
        if proc.returncode != 0:
            return {"skipped": (proc.stderr.strip().splitlines() or ["?"])[-1]}
    out = {"command": " ".join(["slicemap"] + cmd[2:]), "resolution": resolution, "seconds": statistics.median(times),
           "all_seconds": times, "executable": str(exe), "load1": load_average()[:1]}
    verbose = subprocess.run([str(exe), "-v"] + cmd[2:], capture_output=True, text=True)
    stage_line = next((x for x in verbose.stderr.splitlines() if " load " in x and " ms" in x), "")
    out["stage_line"] = stage_line.strip()
    out["stages"] = {k: float(v) / 1000 for k, v in re.findall(r"(\w+) ([\d.]+) ms", stage_line)}
    start = time.perf_counter()
    subprocess.run([str(python), "-c", "pass"], capture_output=True)
    out["interpreter_seconds"] = time.perf_counter() - start
    # Every import the command makes (lazy ones too), grouped by top-level package.
    importtime = subprocess.run(
        [str(python), "-X", "importtime", "-c",
         "import sys; from slicemap_cli.cli.main import cli; sys.exit(cli())"] + cmd[2:],
        capture_output=True, text=True)
    per_package: dict[str, float] = {}
    for line in importtime.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|( *)(\S+)", line)
        if m:
            top = m.group(4).split(".")[0]
            per_package[top] = per_package.get(top, 0.0) + int(m.group(1)) / 1e6
    out["import_seconds"] = sum(per_package.values())
    out["imports_by_package"] = dict(sorted(per_package.items(), key=lambda kv: -kv[1])[:10])
    out["other_seconds"] = out["seconds"] - out["interpreter_seconds"] - out["import_seconds"] - sum(out["stages"].values())
    target.unlink(missing_ok=True)
    return out


def extras(quick: bool, tmp: Path) -> dict:
    """The other bench scripts, each in its own process; skipped cleanly when absent."""
    out: dict = {}
    vr = HERE / "volume_refract.py"
    if vr.exists():
        say("bench: volume_refract.py ...")
        target = tmp / "volume_refract.json"
        args = ["-r", "256", "512"] + (["--render-size", "512", "--render-resolutions", "256"] if quick else
                                       ["--render-size", "1024", "--render-resolutions", "256", "512"])
        proc = subprocess.run([sys.executable, str(vr), *args, "--json", str(target)], capture_output=True,
                              text=True, timeout=900)
        out["volume_refract"] = (json.loads(target.read_text()) if proc.returncode == 0 and target.exists() else
                                 {"skipped": f"failed ({proc.returncode}): {(proc.stderr.strip().splitlines() or ['?'])[-1]}"})
        out["volume_refract_text"] = proc.stdout
    else:
        out["volume_refract"] = {"skipped": "bench/volume_refract.py is not here"}
    for name, call in (("scale", _extra_scale), ("cull", _extra_cull), ("shadow", _extra_shadow),
                       ("robust", _extra_robust)):
        path = HERE / f"{name}.py"
        if name != "robust" and not path.exists():
            out[name] = {"skipped": f"bench/{name}.py is not here"}
            continue
        say(f"bench: {name}.py ...")
        try:
            out[name] = call(quick)
        except Exception as exc:  # another engineer's script: report, do not stop the bench
            out[name] = {"skipped": f"{type(exc).__name__}: {exc}"}
    return out


def _extra_scale(quick: bool) -> dict:
    sys.path.insert(0, str(HERE))
    import scale  # bench/scale.py

    # 4096^3 (8 GiB of bits) skips itself when the disk is short
    rows = scale.rows(sizes=(1024,) if quick else scale.SIZES, modes=("surface", "solid"), backend="gl")
    return {"rows": rows, "text": scale.render(rows)}


def _extra_shadow(quick: bool) -> dict:
    proc = subprocess.run([sys.executable, str(HERE / "shadow.py"), "--json", "--repeats", "1" if quick else "3",
                           "--sample", "5000" if quick else "20000"], capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        return {"skipped": f"failed ({proc.returncode}): {(proc.stderr.strip().splitlines() or ['?'])[-1]}"}
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    sys.path.insert(0, str(HERE))
    import shadow as shadow_bench  # bench/shadow.py

    result["text"] = shadow_bench.render_text(result)
    return result


def _extra_robust(quick: bool) -> dict:
    """--mode solid --robust (three-axis parity vote) next to plain solid, at 512^3, in a fresh
    process per row."""
    code = r"""
import json, sys, time, statistics
from slicemap_cli import gl
from slicemap_cli.grid import Grid
from slicemap_cli.scene import load_scene
from slicemap_cli.voxelize import voxelize, voxelize_robust
path, backend, repeats = sys.argv[1], sys.argv[2], int(sys.argv[3])
scene = load_scene(path, compute_watertight=False)
grid = Grid.for_bounds(scene.bounds(), resolution=512)
ctx = gl.create_context() if backend == "gl" else None
voxelize_robust(scene, grid, backend=backend, ctx=ctx)
plain, robust = [], []
for _ in range(repeats):
    t = time.perf_counter(); s = voxelize(scene, grid, mode="solid", backend=backend, ctx=ctx); plain.append(time.perf_counter() - t)
    t = time.perf_counter(); r, rep = voxelize_robust(scene, grid, backend=backend, ctx=ctx); robust.append(time.perf_counter() - t)
print(json.dumps({"mesh": path.rsplit("/", 1)[-1], "backend": backend, "solid_s": statistics.median(plain),
                  "robust_s": statistics.median(robust), "odd_columns": rep.odd_columns,
                  "changed_voxels": rep.changed_voxels, "solid_voxels": s.count(), "robust_voxels": r.count()}))
"""
    rows = []
    for name in ("stanford-bunny.obj", "dragon_vrip.ply"):
        mesh = REPO.parent / "shared" / "scenes" / "classic" / name
        if not mesh.exists():
            continue
        for backend in ("cpu", "gl"):
            proc = subprocess.run([sys.executable, "-c", code, str(mesh), backend, "1" if quick else "3"],
                                  capture_output=True, text=True, timeout=900)
            rows.append(json.loads(proc.stdout.strip().splitlines()[-1]) if proc.returncode == 0 else
                        {"mesh": name, "backend": backend, "skipped": (proc.stderr.strip().splitlines() or ["?"])[-1]})
    text = "\n".join(
        f"robust solid 512^3 {r['mesh']} {r['backend']}: " + (
            f"robust {r['robust_s']:.3f} s vs solid {r['solid_s']:.3f} s; odd columns {r['odd_columns']}; "
            f"vote changed {r['changed_voxels']} voxels ({r['solid_voxels']} -> {r['robust_voxels']})"
            if "skipped" not in r else f"skipped: {r['skipped']}") for r in rows)
    return {"rows": rows, "text": text or "robust: no shared meshes here"}


def _extra_cull(quick: bool) -> dict:
    proc = subprocess.run([sys.executable, str(HERE / "cull.py"), "--json", "--repeats", "1" if quick else "3"],
                          capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        return {"skipped": f"failed ({proc.returncode}): {(proc.stderr.strip().splitlines() or ['?'])[-1]}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------ report
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ratio(theirs: float, ours: float) -> str:
    factor = theirs / ours
    return f"{factor:.1f}x faster" if factor >= 1 else f"{1 / factor:.1f}x slower"


def print_side(rows: list[dict], meshes: list[dict]) -> None:
    def find(tool, mesh, mode, r):
        return next((x for x in rows if x.get("tool") == tool and x.get("mesh") == mesh and x.get("mode") == mode
                     and x.get("resolution") == r and "seconds" in x), None)

    print(f"\nside by side: voxelization call, median of the runs shown, fresh process per row; IoU, recall, "
          f"precision, missed and extra voxels against the reference of the row's mode (solid: slicemap-cpu "
          f"solid; conservative and surface: voxelize.conservative_cpu); load: 1-min load average at the start")
    print(f"{'mesh':8} {'mode':12} {'R':>5} {'tool':18} {'seconds':>8} {'runs':>4} {'peak MB':>8} {'voxels':>10} "
          f"{'IoU':>7} {'recall':>7} {'prec':>7} {'missed':>8} {'extra':>8} {'load':>5}  slicemap-gl / slicemap-cpu is ... than this row")
    for row in rows:
        head = f"{row.get('mesh', '?'):8} {row.get('mode') or '':12} {row.get('resolution', ''):>5} {row['tool']:18}"
        if "skipped" in row:
            print(f"{head} skipped: {row['skipped']}")
            continue
        sc = row.get("score", {})
        cells = [f"{sc[k]:7.4f}" if k in sc else f"{'-':>7}" for k in ("iou", "recall", "precision")]
        cells += [f"{sc[k]:>8}" if k in sc else f"{'-':>8}" for k in ("missed", "extra")]
        ratios = []
        for ours in ("slicemap-gl", "slicemap-cpu"):
            base = find(ours, row["mesh"], row["mode"], row["resolution"])
            ratios.append(_ratio(row["seconds"], base["seconds"]) if base and base is not row else "-")
        load = row.get("load1")
        print(f"{head} {row['seconds']:8.3f} {len(row['all_seconds']):>4} {row['peak_rss_mb']:8.0f} "
              f"{row['voxels_set']:>10} {' '.join(cells)} {load if load is not None else '-':>5}  "
              f"{ratios[0]} / {ratios[1]}")
        if row.get("stages"):
            print(f"{'':28}stages: " + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in row["stages"].items())
                  + (f"; GL path: {row['gl_path']}" if row.get("gl_path") else ""))
        if row.get("vs_cpu"):
            vs = row["vs_cpu"]
            print(f"{'':28}vs slicemap-cpu {row['mode']} (same rules): {vs['missed'] + vs['extra']} voxels differ, "
                  f"{vs.get('differ_outside_ties', '?')} of them outside the tie mask")
        if row.get("outside_grid"):
            print(f"{'':28}{row['outside_grid']} voxels fell outside [0, R)^3 and were dropped")
    for mesh in meshes:
        if not mesh["watertight"]:
            print(f"note: {mesh['name']} is not watertight: solid results (parity) disagree between tools "
                  f"in the columns through its holes")


def targets(rows: list[dict], meshes: list[dict], e2e: dict, scaling_result: dict | None = None) -> list[dict]:
    def find(tool, mesh, mode, r=SIDE_R):
        return next((x for x in rows if x.get("tool") == tool and x.get("mesh") == mesh and x.get("mode") == mode
                     and x.get("resolution") == r and "seconds" in x), None)

    out = []

    def line(name, passed, detail):
        out.append({"target": name, "pass": passed, "detail": detail})

    for mesh in (m["name"] for m in meshes):
        for backend in ("gl", "cpu"):
            ours = find(f"slicemap-{backend}", mesh, "solid")
            # Exact: the reference itself (cpu), or equal to it outside the documented ties (gl).
            exact = bool(ours) and (ours.get("score", {}).get("iou") == 1.0
                                    or ours.get("vs_cpu", {}).get("differ_outside_ties") == 0)
            for peer, label in (("vtk", "VTK stencil"), ("cuda_voxelizer", "cuda_voxelizer CPU solid")):
                theirs = find(peer, mesh, "solid")
                if not ours or not theirs:
                    line(f"solid {mesh} {backend} >= {TARGET_SOLID:g}x {label}", None, "not measured")
                    continue
                factor = theirs["seconds"] / ours["seconds"]
                line(f"solid {mesh} {backend} >= {TARGET_SOLID:g}x {label}", factor >= TARGET_SOLID and bool(exact),
                     f"{factor:.1f}x ({ours['seconds']:.3f} s vs {theirs['seconds']:.3f} s); "
                     f"exact vs reference: {'yes' if exact else 'NO'}"
                     + (f" ({ours['vs_cpu']['missed'] + ours['vs_cpu']['extra']} tie voxels differ)"
                        if exact and ours.get("vs_cpu", {}).get("missed", 0) + ours.get("vs_cpu", {}).get("extra", 0) else ""))
            ours_c = find(f"slicemap-{backend}", mesh, "conservative")
            o3d_row = find("open3d", mesh, "conservative")
            if not ours_c or not o3d_row:
                line(f"conservative {mesh} {backend} >= {TARGET_CONSERVATIVE:g}x Open3D, recall 1.0", None, "not measured")
            else:
                factor = o3d_row["seconds"] / ours_c["seconds"]
                recall = ours_c.get("score", {}).get("recall")
                line(f"conservative {mesh} {backend} >= {TARGET_CONSERVATIVE:g}x Open3D, recall 1.0",
                     factor >= TARGET_CONSERVATIVE and recall == 1.0,
                     f"{factor:.1f}x ({ours_c['seconds']:.3f} s vs {o3d_row['seconds']:.3f} s); recall {recall}")
    big = max(meshes, key=lambda m: m["triangles"])["name"]
    for backend in ("gl", "cpu"):
        row = find(f"slicemap-{backend}", big, "surface", 1024)
        line(f"surface 1024^3 {big} {backend} < {TARGET_SURFACE_1024} s",
             None if row is None else row["seconds"] < TARGET_SURFACE_1024,
             "not measured" if row is None else f"{row['seconds']:.3f} s")
    if "seconds" in e2e:
        line(f"end to end `{e2e['command']}` < {TARGET_E2E:g} s", e2e["seconds"] < TARGET_E2E, f"{e2e['seconds']:.2f} s")
    else:
        line(f"end to end < {TARGET_E2E:g} s", None, e2e.get("skipped", "not measured"))
    for check in (scaling_result or {}).get("check", []):
        what = "triangles" if check["sweep"] == "triangles" else "voxels R^3"
        line(f"scaling {check['tool']} {check['mode']}: no faster than linear in {what}", check["pass"],
             f"largest local exponent {check['worst']:.2f} (limit 1.2)")
    return out


def kernel_ratios(rows: list[dict]) -> dict[str, float]:
    """Kernel-only ratios on the dragon (largest mesh) from the side part: VTK / slicemap solid and
    Open3D / slicemap conservative, the faster slicemap backend each."""
    def best(tool_prefix: str, mode: str) -> float | None:
        times = [x["seconds"] for x in rows if str(x.get("tool", "")).startswith(tool_prefix) and x.get("mode") == mode
                 and x.get("mesh") == "dragon" and x.get("resolution") == SIDE_R and "seconds" in x]
        return min(times) if times else None

    out = {}
    for mode, peer in (("solid", "vtk"), ("conservative", "open3d")):
        ours, theirs = best("slicemap-", mode), best(peer, mode)
        if ours and theirs:
            out[mode] = theirs / ours
    return out


def print_scaling(result: dict) -> None:
    print(f"\nscaling (voxelization call; median of up to 3 runs within 20 s after a warm-up on an 8x8xR grid; "
          f"one process per backend and mode, so peak RSS is not per row)")
    print(f"{'sweep':10} {'tool':13} {'mode':8} {'triangles':>9} {'R':>5} {'seconds':>8} {'runs':>4}  stages")
    for row in result["rows"]:
        if "skipped" in row:
            print(f"{row.get('sweep', ''):10} {row['tool']:13} {row.get('mode', ''):8} skipped: {row['skipped']}")
            continue
        stages = ", ".join(f"{k} {v * 1000:.0f}" for k, v in row["stages"].items())
        print(f"{row['sweep']:10} {row['tool']:13} {row['mode']:8} {row['triangles']:>9} {row['resolution']:>5} "
              f"{row['seconds']:8.3f} {len(row['all_seconds']):>4}  {stages} ms")
    for check in result["check"]:
        exps = ", ".join(f"{e:.2f}" for e in check["exponents"])
        print(f"{'PASS' if check['pass'] else 'FAIL'}  {check['tool']} {check['mode']}: time vs "
              f"{'triangles' if check['sweep'] == 'triangles' else 'voxels R^3'} grows with local exponents "
              f"[{exps}] (<= 1.2 is no faster than linear)")


def print_e2e(e2e: dict) -> None:
    if "seconds" not in e2e:
        print(f"\nend to end: skipped ({e2e.get('skipped')})")
        return
    print(f"\nend to end `{e2e['command']}`: {e2e['seconds']:.2f} s (median of {len(e2e['all_seconds'])}: "
          + ", ".join(f"{t:.2f}" for t in e2e["all_seconds"]) + ")")
    print(f"  interpreter start {e2e['interpreter_seconds']:.2f} s, imports {e2e['import_seconds']:.2f} s ("
          + ", ".join(f"{k} {v:.2f}" for k, v in e2e["imports_by_package"].items() if v >= 0.01) + ")")
    print(f"  stages (-v run): " + ", ".join(f"{k} {v:.2f}" for k, v in e2e["stages"].items())
          + f" s; the rest (GL context, CLI, exit) {e2e['other_seconds']:.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worker", metavar="SPEC", help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", default=os.environ.get("BENCH_QUICK", "") not in ("", "0"),
                        help="shorter run: the dragon only, no trimesh, fewer scaling points (also BENCH_QUICK=1)")
    parser.add_argument("--parts", default="side,scaling,e2e,startup,extras,anim,attributes,batch,scatter,sdf")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--output", default=str(HERE / "results.json"))
    parser.add_argument("--plot", default=str(HERE / "scaling.png"))
    args = parser.parse_args()
    if args.worker:
        worker_main(args.worker)
        return
    parts = set(args.parts.split(","))
    began = time.perf_counter()
    out_dir = REPO / "out"
    out_dir.mkdir(exist_ok=True)
    results: dict = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "machine": {"cpu": cpu_model(), "cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(), "load_average_start": load_average()},
        "quick": args.quick, "repeats": args.repeats, "grid": f"{SIDE_R}^3 unit voxels over [0, {SIDE_R}]^3",
    }
    with tempfile.TemporaryDirectory(prefix="bench-", dir=out_dir) as tmp_name:
        tmp = Path(tmp_name)
        meshes = prepare_meshes(tmp, args.quick)
        results["meshes"] = [{k: v for k, v in m.items() if k != "path"} for m in meshes]
        rows: list[dict] = []
        if "side" in parts:
            rows, notes = side_by_side(meshes, tmp, args.repeats, args.quick)
            results["side_by_side"] = rows
            results["notes"] = notes
            renderer = next((r["renderer"] for r in rows if r.get("renderer")), None)
            results["machine"]["gl_renderer"] = renderer
        if "scaling" in parts:
            scale_result = scaling(tmp, args.repeats, args.quick, meshes)
            results["scaling"] = scale_result
            why = plot_scaling(scale_result, Path(args.plot))
            results["scaling"]["plot"] = why or str(Path(args.plot))
        e2e: dict = {"skipped": "not run (--parts)"}
        if "e2e" in parts:
            dragon = CLASSIC / "dragon_vrip.ply"
            if not dragon.exists():
                dragon = out_dir / "bench_generated.ply"
                import numpy as np
                import trimesh

                data = np.load(generated_mesh(8))
                trimesh.Trimesh(data["vertices"], data["faces"], process=False).export(dragon)
            say("bench: end to end ...")
            e2e = end_to_end(dragon, 512, out_dir, args.repeats)
            results["end_to_end"] = e2e
        if "startup" in parts:
            import startup

            say("bench: whole processes (start-up) ...")
            results["startup"] = startup.measure(5)
        if "extras" in parts:
            results["extras"] = extras(args.quick, tmp)
        if "anim" in parts:  # issue 17: skinned dragon sequence vs OBJ-per-frame and static (bench/anim.py)
            import anim

            say("bench: animated dragon ...")
            results["anim"] = anim.measure(8 if args.quick else 120, 2 if args.quick else 5)
        if "attributes" in parts:  # issue 19: voxelize --attributes (bench/attributes.py)
            import attributes

            say("bench: voxelize --attributes ...")
            results["attributes"] = attributes.measure(256 if args.quick else 512, 128 if args.quick else 256,
                                                       args.repeats, 128 if args.quick else 256,
                                                       6 if args.quick else 8)
        if "scatter" in parts:
            import scatter

            say("bench: scatter (igea 800x600 at 256^3, against the exact reference) ...")
            results["scatter"] = scatter.measure(args.quick)
        if "sdf" in parts:
            import sdf as sdf_bench  # bench/sdf.py (issue 20)

            say("bench: signed distance fields and fog .vdb (bench/sdf.py) ...")
            results["sdf"] = sdf_bench.measure(args.quick)
        if "batch" in parts:
            import batch

            say("bench: whole libraries (batch) ...")
            results["batch"] = batch.measure(args.quick)

    results["machine"]["load_average_end"] = load_average()
    results["bench_seconds"] = time.perf_counter() - began

    print(f"\nmachine: {results['machine']['cpu']}, {results['machine']['cpus']} CPUs, "
          f"GL {results['machine'].get('gl_renderer')}; load average at start "
          f"{results['machine']['load_average_start']}, at end {results['machine']['load_average_end']} "
          f"(the machine is shared: ~20% noise, ratios under ~1.5x are not significant)")
    print("meshes: " + "; ".join(f"{m['name']} {m['triangles']} triangles{'' if m['watertight'] else ' (not watertight)'}"
                                 for m in meshes))
    if "side" in parts:
        for key, note in results.get("notes", {}).items():
            print(f"note: {key}: {note}")
        print_side(rows, meshes)
    if "scaling" in parts:
        print_scaling(results["scaling"])
        print(f"plot: {results['scaling']['plot']}")
    if "e2e" in parts:
        print_e2e(e2e)
    if "startup" in parts:
        import startup

        print("\n" + "\n".join(startup.report(results["startup"], kernel_ratios(rows))))
    if "extras" in parts:
        ex = results["extras"]
        if ex.get("volume_refract_text"):
            print("\nbench/volume_refract.py:\n" + ex["volume_refract_text"].rstrip())
        elif "skipped" in ex.get("volume_refract", {}):
            print(f"\nbench/volume_refract.py: skipped ({ex['volume_refract']['skipped']})")
        for name in ("scale", "cull", "shadow", "robust"):
            item = ex.get(name, {})
            if "skipped" in item:
                print(f"\nbench/{name}: skipped ({item['skipped']})")
            elif name in ("shadow", "robust"):
                print("\n" + item.get("text", ""))
            elif name == "scale":
                print("\nbench/scale.py (slicemap voxelize --size N N N, process wall, file written):\n" + item["text"])
            else:
                print(f"\nbench/cull.py: {item.get('scene')}: " + ", ".join(f"{k.strip()} {v} ms" for k, v in item.get("ms", {}).items()))
    if "attributes" in parts:
        import attributes

        print("\n" + "\n".join(attributes.report(results["attributes"])))
    if "scatter" in parts:
        import scatter

        print("\n" + "\n".join(scatter.report(results["scatter"])))
    if "sdf" in parts:
        import sdf as sdf_bench

        print("\n" + sdf_bench.render(results["sdf"]))
    if "batch" in parts:
        import batch

        print("\n" + "\n".join(batch.report(results["batch"])))
        results["batch_targets"] = [{"target": f"{name} (issue 18)", "pass": passed, "detail": detail}
                                    for name, passed, detail in batch.verdicts(results["batch"])]
        for t in results["batch_targets"]:
            print(f"{'PASS' if t['pass'] else 'FAIL'}  {t['target']}: {t['detail']}")
    if parts & {"side", "e2e", "scaling", "startup"}:
        results["targets"] = targets(rows, meshes, e2e, results.get("scaling"))
        if "startup" in parts:
            import startup

            results["targets"] += [{"target": f"{name} (issue 16)", "pass": passed, "detail": detail}
                                   for name, passed, detail in startup.verdicts(results["startup"])]
        print("\ntargets (issues 9 and 16):")
        for t in results["targets"]:
            flag = {True: "PASS", False: "FAIL", None: "----"}[t["pass"]]
            print(f"{flag}  {t['target']}: {t['detail']}")
    Path(args.output).write_text(json.dumps(results, indent=1, default=str))
    print(f"\nwrote {args.output} in {results['bench_seconds'] / 60:.1f} min")


if __name__ == "__main__":
    main()
