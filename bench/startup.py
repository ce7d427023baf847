"""Whole processes, as a user runs them: start-up, small scenes, and the dragon beside its peers.

    .venv-bench/bin/python bench/startup.py            # ~2-3 min; prints a table, writes JSON
    .venv-bench/bin/python bench/startup.py --json out.json --repeats 5

Every row is a fresh process timed from spawn to exit (median of --repeats, default 5, run in
rounds: each round runs every row once, so a slow spell of the machine is shared out), so it
holds everything a shell loop or a Makefile pays per file: interpreter, imports, reading the
scene, GL context or numba kernels, the work, the write. Rows:

* floor: ``python -c "import numpy"`` (no Python tool that touches an array beats it);
* ``slicemap --version``, ``slicemap --help``, ``slicemap voxelize --help``;
* ``voxelize Duck.glb -r 64 -o d.npy`` on the GL and the CPU backend;
* ``voxelize dragon_vrip.ply -r 512`` solid and conservative, both backends, beside VTK's
  vtkPolyDataToImageStencil (solid) and Open3D's VoxelGrid (conservative) run the same way: a
  script that reads the PLY with the peer's own reader, voxelizes a grid of the same voxel size
  over the same box and writes the voxels with numpy;
* the same on a 512 x 512 x 512 cube (``--bounds`` the mesh's box grown to a cube from its low
  corner, ``--size 512 512 512``; the peers get the same cube): the grid of bench/run.py's side
  by side part, where issue 16's VTK time (19.6 s) comes from. VTK's work grows with the grid's
  voxels (it fills a dense image), so its ratio depends on which grid is asked for; both are
  printed;
* loading the dragon in-process (``load_scene``, surface and solid mode), best of --repeats, and
  solid mode's watertight check alone (``voxelize`` runs it on a thread beside the voxelization);
* numba's first-run compile time: the CPU commands (numba imported first, so the kernels run
  rather than voxelize/cpu_numpy.py's numpy rules) once with an empty kernel cache, then
  again with the filled one; the difference is what a fresh install pays once.

The timed numbers are never asserted anywhere; bench/run.py prints the targets beside them.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
# ../shared/scenes beside the checkout (or beside a folder above it, for a git worktree)
SCENES = next((p / "shared" / "scenes" for p in REPO.parents if (p / "shared" / "scenes").is_dir()),
              REPO.parent / "shared" / "scenes")
DRAGON = SCENES / "classic" / "dragon_vrip.ply"
DUCK = SCENES / "gltf" / "Duck.glb"

#: issue 16's targets, seconds (whole process, median)
TARGETS = {
    "version": 0.1, "help": 0.25, "voxelize-help": 0.25,
    "duck-gl": 0.3, "duck-cpu": 0.3,
    "dragon-solid": 0.6, "dragon-conservative": 0.7,
    "dragon-load": 0.1,
}
TARGET_VTK_RATIO = 25.0
#: The dragon's two grids (row prefix, label): `-r 512` over its own box (512 x 361 x 256), and
#: the 512^3 cube of the side-by-side part; every tool gets the same grid in each.
GRIDS = (("dragon", "dragon -r 512"), ("cube", "dragon 512^3 cube"))
TARGET_OPEN3D_RATIO = 7.0

# The peers' whole processes: read with their own reader, the same box and voxel size as
# slicemap's `-r 512` (longest side 512 voxels, the others rounded up), or with a fourth
# argument `cube` an r x r x r grid from the box's low corner, write with numpy.
VTK_SCRIPT = r"""
import sys, math
import numpy as np
import vtk
from vtk.util.numpy_support import vtk_to_numpy
reader = vtk.vtkPLYReader(); reader.SetFileName(sys.argv[1]); reader.Update()
poly = reader.GetOutput()
x0, x1, y0, y1, z0, z1 = poly.GetBounds()
r = int(sys.argv[2]); voxel = max(x1 - x0, y1 - y0, z1 - z0) / r
dims = [max(1, math.ceil((hi - lo) / voxel)) for lo, hi in ((x0, x1), (y0, y1), (z0, z1))]
if sys.argv[4:] == ["cube"]:
    dims = [r, r, r]
stencil = vtk.vtkPolyDataToImageStencil(); stencil.SetInputData(poly)
stencil.SetOutputOrigin(x0 + voxel / 2, y0 + voxel / 2, z0 + voxel / 2)
stencil.SetOutputSpacing(voxel, voxel, voxel)
stencil.SetOutputWholeExtent(0, dims[0] - 1, 0, dims[1] - 1, 0, dims[2] - 1)
image = vtk.vtkImageStencilToImage(); image.SetInputConnection(stencil.GetOutputPort())
image.SetInsideValue(1); image.SetOutsideValue(0); image.SetOutputScalarTypeToUnsignedChar(); image.Update()
dense = vtk_to_numpy(image.GetOutput().GetPointData().GetScalars()).reshape(dims[2], dims[1], dims[0])
np.save(sys.argv[3], np.packbits(dense != 0, axis=0))
"""
OPEN3D_SCRIPT = r"""
import sys
import numpy as np
import open3d as o3d
mesh = o3d.io.read_triangle_mesh(sys.argv[1])
low, high = mesh.get_min_bound(), mesh.get_max_bound()
voxel = float(np.max(high - low)) / int(sys.argv[2])
if sys.argv[4:] == ["cube"]:
    high = low + float(np.max(high - low))
grid = o3d.geometry.VoxelGrid.create_from_triangle_mesh_within_bounds(mesh, voxel, low, high)
np.save(sys.argv[3], np.array([v.grid_index for v in grid.get_voxels()], dtype=np.int32))
"""


def slicemap_exe() -> Path:
    """The user's slicemap (the .venv `make demo` uses), else the running venv's;
    $SLICEMAP_EXE names another (e.g. an older checkout's, to compare before and after)."""
    if os.environ.get("SLICEMAP_EXE"):
        return Path(os.environ["SLICEMAP_EXE"])
    for exe in (REPO / ".venv" / "bin" / "slicemap", Path(sys.executable).parent / "slicemap"):
        if exe.exists():
            return exe
    raise FileNotFoundError("no slicemap executable in .venv or beside this python")


def timed(cmd: list[str], repeats: int, env: dict | None = None) -> dict:
    """Median wall time of ``cmd`` from spawn to exit; the error line when it fails."""
    return timed_rounds({"row": cmd}, repeats, env)["row"]


def timed_rounds(commands: dict[str, list[str]], repeats: int, env: dict | None = None) -> dict[str, dict]:
    """``timed`` for every command, run in ``repeats`` rounds of one run each (in order) rather
    than each command ``repeats`` times in a row: this shared machine has slow spells of tens of
    seconds, which would otherwise fall on one row (or on the peers and not on us) and skew
    its median and the ratios. A command that fails is reported with its error line and not
    run again."""
    times: dict[str, list[float]] = {name: [] for name in commands}
    failed: dict[str, dict] = {}
    for _ in range(repeats):
        for name, cmd in commands.items():
            if name in failed:
                continue
            start = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
            times[name].append(time.perf_counter() - start)
            if proc.returncode != 0:
                failed[name] = {"error": (proc.stderr.strip().splitlines() or ["exit %d" % proc.returncode])[-1]}
    return {name: failed.get(name) or {"seconds": statistics.median(times[name]), "all_seconds": times[name]}
            for name in commands}


def cube_bounds(python: Path) -> list[str]:
    """``--bounds`` of the dragon's box grown to a cube from its low corner (the peers' cube
    grid), as exact decimal strings."""
    code = ("import sys\nfrom slicemap_cli.scene import load_scene\n"
            "lo, hi = load_scene(sys.argv[1], compute_watertight=False).bounds()\n"
            "side = float((hi - lo).max())\n"
            "print(' '.join(repr(float(x)) for x in [*lo, *(lo + side)]))\n")
    proc = subprocess.run([str(python), "-c", code, str(DRAGON)], capture_output=True, text=True, check=True)
    return proc.stdout.split()


def load_times(python: Path, repeats: int) -> dict:
    """load_scene of the dragon in one process after its imports, best of ``repeats``, and the
    watertight check alone (solid mode's part of the load)."""
    code = (
        "import sys, time, json\n"
        "from slicemap_cli.scene import load_scene\n"
        "out = {}\n"
        "for mode, tight in (('surface', False), ('solid', True)):\n"
        "    best = 1e9\n"
        f"    for _ in range({repeats}):\n"
        "        t = time.perf_counter(); load_scene(sys.argv[1], compute_watertight=tight)\n"
        "        best = min(best, time.perf_counter() - t)\n"
        "    out[mode] = best\n"
        "from slicemap_cli.scene.checks import is_watertight\n"
        "scene = load_scene(sys.argv[1], compute_watertight=False)\n"
        "best = 1e9\n"
        f"for _ in range({repeats}):\n"
        "    t = time.perf_counter(); is_watertight(scene.vertices, scene.faces)\n"
        "    best = min(best, time.perf_counter() - t)\n"
        "out['watertight'] = best\n"
        "print(json.dumps(out))\n"
    )
    proc = subprocess.run([str(python), "-c", code, str(DRAGON)], capture_output=True, text=True)
    if proc.returncode:
        return {"error": proc.stderr.strip().splitlines()[-1:]}
    return json.loads(proc.stdout)


#: The CLI with numba imported first, so that a small CPU job runs (and compiles) the numba
#: kernels instead of voxelize/cpu_numpy.py's numpy rules.
WITH_KERNELS = "import sys, slicemap_cli.jit\nfrom slicemap_cli.cli.main import cli\ncli(sys.argv[1:], prog_name='slicemap')"


def compile_times(exe: Path, out: Path) -> dict:
    """Each CPU mode's numba kernels once with an empty numba cache and once with the cache it
    filled (what the first CPU job past cpu_numpy's size pays once per install)."""
    rows = {}
    with tempfile.TemporaryDirectory(prefix="numba-cold-") as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for mode in ("surface", "solid", "conservative"):
            cmd = [str(exe.parent / "python"), "-c", WITH_KERNELS, "-q", "voxelize", str(DRAGON), "-r", "64",
                   "--mode", mode, "--backend", "cpu", "-o", str(out / "cold.npy")]
            cold = timed(cmd, 1, env)
            warm = timed(cmd, 3, env)
            if "error" in cold or "error" in warm:
                rows[mode] = {"error": cold.get("error") or warm.get("error")}
            else:
                rows[mode] = {"cold": cold["seconds"], "warm": warm["seconds"],
                              "compile": cold["seconds"] - warm["seconds"]}
    return rows


def compile_bytecode(python: Path) -> None:
    """Write the package's stale .pyc files, as a pip install would (scripts/bootstrap.sh does it
    too): with PYTHONDONTWRITEBYTECODE set, an edited checkout would otherwise time its own
    compilation, ~0.1 s of every row."""
    subprocess.run([str(python), "-m", "compileall", "-q", str(REPO / "slicemap_cli")], capture_output=True)


def measure(repeats: int) -> dict:
    exe = slicemap_exe()
    python = exe.parent / "python"
    compile_bytecode(python)
    rows: dict = {}
    with tempfile.TemporaryDirectory(prefix="slicemap-startup-") as tmp:
        out = Path(tmp)
        commands = {"floor": [str(python), "-c", "import numpy"], "version": [str(exe), "--version"],
                    "help": [str(exe), "--help"], "voxelize-help": [str(exe), "voxelize", "--help"]}
        if DUCK.is_file():
            for backend in ("gl", "cpu"):
                commands[f"duck-{backend}"] = [str(exe), "-q", "voxelize", str(DUCK), "-r", "64", "--backend", backend,
                                               "-o", str(out / "d.npy")]
        peers = {}
        if DRAGON.is_file():
            for mode in ("solid", "conservative"):
                for backend in ("gl", "cpu"):
                    commands[f"dragon-{mode}-{backend}"] = [
                        str(exe), "-q", "voxelize", str(DRAGON), "-r", "512", "--mode", mode, "--backend", backend,
                        "-o", str(out / "d.npy")]
            cube = cube_bounds(python)
            for mode in ("solid", "conservative"):
                for backend in ("gl", "cpu"):
                    commands[f"cube-{mode}-{backend}"] = [
                        str(exe), "-q", "voxelize", str(DRAGON), "--bounds", *cube, "--size", "512", "512", "512",
                        "--mode", mode, "--backend", backend, "-o", str(out / "d.npy")]
            for peer, script, module in (("vtk", VTK_SCRIPT, "vtk"), ("open3d", OPEN3D_SCRIPT, "open3d")):
                probe = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True)
                for grid in ("dragon", "cube"):
                    if probe.returncode == 0:
                        commands[f"{grid}-{peer}"] = [sys.executable, "-c", script, str(DRAGON), "512",
                                                      str(out / f"{peer}.npy")] + (["cube"] if grid == "cube" else [])
                    else:
                        peers[f"{grid}-{peer}"] = {"error": f"{module} does not import in {sys.executable}"}
        rows.update(timed_rounds(commands, repeats))
        rows.update(peers)
        if DRAGON.is_file():
            rows["dragon-load"] = load_times(python, repeats)
            rows["numba-compile"] = compile_times(exe, out)
    return {"executable": str(exe), "repeats": repeats, "load1": os.getloadavg()[0], "rows": rows}


def best_of(rows: dict, *names: str) -> tuple[str, float] | None:
    found = [(n, rows[n]["seconds"]) for n in names if "seconds" in rows.get(n, {})]
    return min(found, key=lambda item: item[1]) if found else None


def report(result: dict, kernel_ratios: dict | None = None) -> list[str]:
    """The table as lines; ``kernel_ratios`` (from bench/run.py's side-by-side part of the same
    run, when it ran) are printed beside the whole-process ratios."""
    rows = result["rows"]
    lines = [f"whole processes (median of {result['repeats']}, spawn to exit; load average {result['load1']:.2f})",
             f"{'what':38s} {'seconds':>8s}  target"]

    def line(label: str, name: str, target: float | None = None) -> None:
        row = rows.get(name, {})
        if "seconds" not in row:
            lines.append(f"{label:38s} {'-':>8s}  {row.get('error', 'not measured')}")
            return
        mark = "" if target is None else f"<= {target:g} s  {'PASS' if row['seconds'] <= target else 'FAIL'}"
        lines.append(f"{label:38s} {row['seconds']:8.3f}  {mark}")

    line('python -c "import numpy" (floor)', "floor")
    line("slicemap --version", "version", TARGETS["version"])
    line("slicemap --help", "help", TARGETS["help"])
    line("slicemap voxelize --help", "voxelize-help", TARGETS["voxelize-help"])
    line("voxelize Duck.glb -r 64 (gl)", "duck-gl", TARGETS["duck-gl"])
    line("voxelize Duck.glb -r 64 (cpu)", "duck-cpu", TARGETS["duck-cpu"])
    for grid, title in GRIDS:
        for mode in ("solid", "conservative"):
            for backend in ("gl", "cpu"):
                line(f"{title} {mode} ({backend})", f"{grid}-{mode}-{backend}", TARGETS[f"dragon-{mode}"])
        line(f"{title}: VTK stencil", f"{grid}-vtk")
        line(f"{title}: Open3D VoxelGrid", f"{grid}-open3d")
        for mode, peer, target in (("solid", "vtk", TARGET_VTK_RATIO), ("conservative", "open3d", TARGET_OPEN3D_RATIO)):
            ours = best_of(rows, f"{grid}-{mode}-gl", f"{grid}-{mode}-cpu")
            theirs = rows.get(f"{grid}-{peer}", {}).get("seconds")
            if ours and theirs:
                ratio = theirs / ours[1]
                # the side-by-side part's kernels run on the 512^3 cube
                kernel = (kernel_ratios or {}).get(mode) if grid == "cube" else None
                beside = f"; kernel only {kernel:.1f}x" if kernel else ""
                lines.append(f"  {mode}: {peer} / slicemap ({ours[0].rsplit('-', 1)[1]}) = {ratio:.1f}x whole process"
                             f" (target >= {target:g}x: {'PASS' if ratio >= target else 'FAIL'}){beside}")
    load = rows.get("dragon-load", {})
    for mode in ("surface", "solid"):
        if mode in load:
            ok = load[mode] <= TARGETS["dragon-load"]
            lines.append(f"{'load_scene(dragon), ' + mode + ' mode':38s} {load[mode]:8.3f}  "
                         f"<= {TARGETS['dragon-load']:g} s  {'PASS' if ok else 'FAIL'}")
    if "watertight" in load:  # the part of solid mode's load that `voxelize` runs on a thread
        lines.append(f"{'  of it the watertight check':38s} {load['watertight']:8.3f}  "
                     "(voxelize runs it beside the voxelization)")
    for mode, row in rows.get("numba-compile", {}).items():
        if "compile" in row:
            lines.append(f"numba first run, cpu {mode:12s}           {row['compile']:8.2f}  (cold {row['cold']:.2f} s, "
                         f"cached {row['warm']:.2f} s)")
        else:
            lines.append(f"numba first run, cpu {mode:12s}           {'-':>8s}  {row.get('error')}")
    return lines


def verdicts(result: dict) -> list[tuple[str, bool | None, str]]:
    """(target, passed, measured) for bench/run.py's target list."""
    rows, out = result["rows"], []
    for name, label in (("version", "slicemap --version"), ("help", "slicemap --help"),
                        ("voxelize-help", "slicemap voxelize --help"),
                        ("duck-gl", "voxelize Duck.glb -r 64 (gl)"), ("duck-cpu", "voxelize Duck.glb -r 64 (cpu)")):
        s = rows.get(name, {}).get("seconds")
        out.append((f"{label} <= {TARGETS[name]:g} s", None if s is None else s <= TARGETS[name],
                    "-" if s is None else f"{s:.3f} s"))
    for grid, title in GRIDS:
        for mode, peer, target in (("solid", "vtk", TARGET_VTK_RATIO), ("conservative", "open3d", TARGET_OPEN3D_RATIO)):
            ours = best_of(rows, f"{grid}-{mode}-gl", f"{grid}-{mode}-cpu")
            limit = TARGETS[f"dragon-{mode}"]
            out.append((f"{title} {mode} whole process <= {limit:g} s", None if ours is None else ours[1] <= limit,
                        "-" if ours is None else f"{ours[1]:.3f} s ({ours[0].rsplit('-', 1)[1]})"))
            theirs = rows.get(f"{grid}-{peer}", {}).get("seconds")
            ratio = theirs / ours[1] if ours and theirs else None
            out.append((f"{title} {mode}: >= {target:g}x {peer} whole process", None if ratio is None else ratio >= target,
                        "-" if ratio is None else f"{ratio:.1f}x"))
    load = rows.get("dragon-load", {})
    for mode in ("surface", "solid"):
        s = load.get(mode)
        out.append((f"load_scene(dragon) {mode} mode <= {TARGETS['dragon-load']:g} s",
                    None if s is None else s <= TARGETS["dragon-load"], "-" if s is None else f"{s:.3f} s"))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", type=Path, default=None, help="write the measurements here")
    args = parser.parse_args()
    result = measure(args.repeats)
    print("\n".join(report(result)))
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
