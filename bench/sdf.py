"""Narrow-band signed distance fields and fog .vdb files (issue 20), part `sdf` of bench/run.py.

    .venv-bench/bin/python bench/sdf.py [--quick] [--json out.json]

* SDF, 3-voxel band, dragon and igea at 256^3 and 512^3 (quick: 256^3, and the dragon at 512^3):
  slicemap (numba and GL compute) beside OpenVDB's mesh-to-volume (lagrange.volume.from_mesh,
  FloodFill signs, 3-voxel bands) and libigl's signed_distance at the band's voxel centres
  (igl gets the band handed to it; it does not search for it; quick runs time 100k of the band's
  points and scale by the band's size). Each tool in its own process.
  Exactness: on 300 sampled band voxels, |value| against an exact distance computed here (the
  candidates of a k-d tree bound, then a brute-force point-triangle distance in numpy).
  pysdf does not build here (no wheel, its C++ does not compile) and mesh-to-sdf needs pyrender
  and an OpenGL window system; neither is run.
* fog .vdb of a solid ball: write time and size against the dense .npz at 1024^3, and the .vdb
  alone at 2048^3 (a dense bool array of 2048^3 is 8 GiB, over the memory this bench allows).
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
# ../shared beside the checkout (a git worktree sits one folder deeper)
CLASSIC = next((p / "shared" / "scenes" / "classic" for p in (REPO.parent, REPO.parent.parent)
                if (p / "shared" / "scenes" / "classic").is_dir()), REPO.parent / "shared" / "scenes" / "classic")
MESHES = {"dragon": "dragon_vrip.ply", "igea": "igea_tris.ply"}
SAMPLES = 300


def _grid(scene, resolution: int):
    import numpy as np

    from slicemap_cli.grid import Grid

    lo, hi = scene.bounds()
    margin = 4.0 * float((hi - lo).max()) / resolution
    return Grid.for_bounds(np.stack([lo - margin, hi + margin]), axis="z", resolution=resolution)


def worker(spec: dict) -> dict:
    """One tool on one mesh and resolution; returns seconds and values at the sample voxels."""
    import numpy as np

    from slicemap_cli.scene import load_scene

    scene = load_scene(spec["mesh"], compute_watertight=False)
    grid = _grid(scene, spec["resolution"])
    h = float(grid.voxel_size[0])
    kji = np.asarray(spec["samples"], dtype=np.int64).reshape(-1, 3)
    out: dict = {"tool": spec["tool"]}
    times = []
    if spec["tool"].startswith("slicemap"):
        from slicemap_cli.sdf import signed_distance

        backend = spec["tool"].split("-")[1]
        ctx = None
        if backend == "gl":
            from slicemap_cli import gl

            ctx = gl.create_context()
        for run in range(3):
            start = time.perf_counter()
            field = signed_distance(scene, grid, band=3, backend=backend, ctx=ctx)
            times.append(time.perf_counter() - start)
        out["values"] = field.values[kji[:, 0], kji[:, 1], kji[:, 2]].tolist()
        out["band_voxels"] = int(field.in_band.sum())
        if spec.get("save_band"):
            np.save(spec["save_band"], np.argwhere(field.in_band).astype(np.int32))
    elif spec["tool"] == "openvdb":
        import lagrange
        import lagrange.volume as lv

        origin = grid.grid_to_world[:3, 3] + 0.5 * h  # centre of voxel (0, 0, 0) at index 0
        mesh = lagrange.SurfaceMesh()
        mesh.add_vertices(np.ascontiguousarray(scene.vertices - origin))
        mesh.add_triangles(np.ascontiguousarray(scene.faces.astype(np.uint32)))
        for run in range(3):
            start = time.perf_counter()
            vdb = lv.Grid.from_mesh(mesh, voxel_size=h, signing_method=lv.Sign.FloodFill,
                                    exterior_bandwidth=3.0, interior_bandwidth=3.0)
            times.append(time.perf_counter() - start)
        index = np.ascontiguousarray(kji[:, ::-1].astype(np.int32))
        out["values"] = np.asarray(vdb.sample_trilinear_index_space(index), dtype=np.float64).tolist()
        out["band_voxels"] = int(vdb.num_active_voxels)
    elif spec["tool"] == "libigl":
        import igl

        band = np.load(spec["band"])
        limit = spec.get("igl_points")  # quick runs time a prefix of the band and scale by its size
        timed = band if not limit or limit >= len(band) else band[np.random.default_rng(0).choice(len(band), limit,
                                                                                                 replace=False)]
        points = grid.to_world(timed[:, ::-1].astype(np.float64) + 0.5)
        V, F = np.ascontiguousarray(scene.vertices), np.ascontiguousarray(scene.faces.astype(np.int64))
        sample_points = grid.to_world(kji[:, ::-1].astype(np.float64) + 0.5)
        for run in range(1):  # one run: it is the slow one
            start = time.perf_counter()
            result = igl.signed_distance(points, V, F)
            times.append((time.perf_counter() - start) * len(band) / len(timed))
        out["timed_points"] = int(len(timed))
        S = igl.signed_distance(sample_points, V, F)[0]
        out["values"] = np.asarray(S, dtype=np.float64).tolist()
        out["band_voxels"] = int(len(band))
        del result
    out["seconds"] = statistics.median(times)
    with open("/proc/self/status") as f:
        out["peak_rss_mib"] = next(int(l.split()[1]) for l in f if l.startswith("VmHWM")) / 1024
    return out


def run_worker(spec: dict, timeout: float = 900) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ, PYTHONPATH=str(REPO)))
    if proc.returncode != 0:
        return {"tool": spec["tool"], "skipped": (proc.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def exact_distance(points, vertices, faces):
    """Exact distance to the mesh at each point: every triangle whose box is within the nearest
    vertex's distance is a candidate; then point-triangle by plane projection or edges."""
    import numpy as np
    from scipy.spatial import cKDTree

    tri = vertices[faces]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    bound, _ = cKDTree(vertices).query(points)
    out = np.empty(len(points))
    for n, (p, r) in enumerate(zip(points, bound)):
        gap = np.maximum(np.maximum(lo - p, p - hi), 0)
        cand = tri[(gap ** 2).sum(1) <= r * r * (1 + 1e-12)]
        a, b, c = cand[:, 0], cand[:, 1], cand[:, 2]
        nrm = np.cross(b - a, c - a)
        ln = np.linalg.norm(nrm, axis=1)
        nrm = nrm / np.where(ln > 0, ln, 1)[:, None]
        hgt = ((p - a) * nrm).sum(1)
        q = p - hgt[:, None] * nrm
        v0, v1, v2 = b - a, c - a, q - a
        d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
        d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
        den = d00 * d11 - d01 * d01
        with np.errstate(divide="ignore", invalid="ignore"):
            v = (d11 * d20 - d01 * d21) / den
            w = (d00 * d21 - d01 * d20) / den
        inside = (ln > 0) & (v >= 0) & (w >= 0) & (v + w <= 1)

        def seg(s, e):
            d = e - s
            t = np.clip(((p - s) * d).sum(1) / np.maximum((d * d).sum(1), 1e-300), 0, 1)
            return np.linalg.norm(p - (s + t[:, None] * d), axis=1)

        edge = np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a))
        out[n] = np.where(inside, np.abs(hgt), edge).min()
    return out


def sdf_part(quick: bool, tmp: Path, cases: list | None = None) -> dict:
    import numpy as np

    from slicemap_cli.scene import load_scene

    cases = cases or ([("dragon", 256), ("igea", 256), ("dragon", 512)] if quick else
                      [(m, r) for r in (256, 512) for m in ("dragon", "igea")])
    rows = []
    for name, resolution in cases:
        path = str(CLASSIC / MESHES[name])
        scene = load_scene(path, compute_watertight=False)
        grid = _grid(scene, resolution)
        band_file = tmp / f"{name}-{resolution}-band.npy"
        first = run_worker({"tool": "slicemap-cpu", "mesh": path, "resolution": resolution, "samples": [],
                            "save_band": str(band_file)})
        band = np.load(band_file)
        rng = np.random.default_rng(0)
        samples = band[rng.choice(len(band), SAMPLES, replace=False)]
        points = grid.to_world(samples[:, ::-1].astype(np.float64) + 0.5)
        exact = exact_distance(points, scene.vertices, scene.faces)
        row = {"mesh": name, "resolution": resolution, "triangles": int(len(scene.faces)), "tools": {}}
        for tool in ("slicemap-cpu", "slicemap-gl", "openvdb", "libigl"):
            spec = {"tool": tool, "mesh": path, "resolution": resolution, "samples": samples.tolist(),
                    "band": str(band_file), "igl_points": 100_000 if quick else None}
            got = run_worker(spec)
            if "values" in got:
                values = np.abs(np.asarray(got.pop("values")))
                got["max_error_voxels"] = float(np.abs(values - exact).max() / float(grid.voxel_size[0]))
                got["exact_f32"] = bool(np.all(np.abs(values - exact) <= np.spacing(exact.astype(np.float32))))
            row["tools"][tool] = got
            print(f"  {name} {resolution}^3 {tool}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                                            for k, v in got.items() if k != "tool"), file=sys.stderr)
        rows.append(row)
        del first
    return {"rows": rows}


def fog_part(quick: bool, tmp: Path) -> dict:
    """A solid ball filling 90% of the grid: .vdb write and size against .npz."""
    import numpy as np

    from slicemap_cli import exchange
    from slicemap_cli.grid import Grid
    from slicemap_cli.slicemap import Slicemap

    rows = []
    for n in (1024, 2048):
        grid = Grid(n, n, n, np.diag([1.0 / n, 1.0 / n, 1.0 / n, 1.0]))
        words = np.zeros((n // 32, n, n), dtype=np.uint32)
        c, r = n / 2, 0.45 * n
        j, i = np.mgrid[0:n, 0:n]
        planar = (i + 0.5 - c) ** 2 + (j + 0.5 - c) ** 2
        for k in range(n):
            inside = planar + (k + 0.5 - c) ** 2 < r * r
            words[k // 32] |= inside.astype(np.uint32) << np.uint32(k % 32)
        del planar, j, i
        sm = Slicemap(words, grid, "solid", {})
        row = {"grid": n, "voxels_set": int(sm.count())}
        target = tmp / f"ball{n}.vdb"
        start = time.perf_counter()
        exchange.write(sm, target)
        row["vdb_seconds"] = time.perf_counter() - start
        row["vdb_bytes"] = target.stat().st_size
        target.unlink()
        if n <= 1024:
            target = tmp / f"ball{n}.npz"
            start = time.perf_counter()
            exchange.write(sm, target)
            row["npz_seconds"] = time.perf_counter() - start
            row["npz_bytes"] = target.stat().st_size
            target.unlink()
        else:
            row["npz"] = "skipped: a dense bool array of 2048^3 is 8 GiB"
        with open("/proc/self/status") as f:
            row["peak_rss_mib"] = next(int(l.split()[1]) for l in f if l.startswith("VmHWM")) / 1024
        print(f"  fog {n}^3: " + ", ".join(f"{k} {v}" for k, v in row.items()), file=sys.stderr)
        rows.append(row)
        del sm, words
    return {"rows": rows}


def render(result: dict) -> str:
    lines = ["SDF, 3-voxel band (seconds; max |error| in voxels on 300 sampled band voxels vs an exact distance)"]
    lines.append(f"{'case':<16}{'tool':<14}{'seconds':>9}{'band voxels':>13}{'max err':>10}  ratio")
    for row in result["sdf"]["rows"]:
        tools = row["tools"]
        ours = min((t["seconds"] for k, t in tools.items() if k.startswith("slicemap") and "seconds" in t),
                   default=None)
        for name, t in tools.items():
            case = f"{row['mesh']} {row['resolution']}^3"
            if "seconds" not in t:
                lines.append(f"{case:<16}{name:<14}  skipped: {t.get('skipped')}")
                continue
            ratio = f"{t['seconds'] / ours:.2f}x slicemap's best" if ours and not name.startswith("slicemap") else ""
            lines.append(f"{case:<16}{name:<14}{t['seconds']:>9.3f}{t['band_voxels']:>13}"
                         f"{t.get('max_error_voxels', float('nan')):>10.2e}  {ratio}")
    lines.append("fog .vdb of a solid ball (90% of the box)")
    for row in result["fog"]["rows"]:
        npz = (f"npz {row['npz_seconds']:.2f} s, {row['npz_bytes'] / 2**20:.2f} MiB" if "npz_bytes" in row
               else row.get("npz", ""))
        lines.append(f"  {row['grid']}^3: vdb {row['vdb_seconds']:.2f} s, {row['vdb_bytes'] / 2**20:.2f} MiB; {npz}; "
                     f"peak RSS {row['peak_rss_mib']:.0f} MiB")
    return "\n".join(lines)


def measure(quick: bool, cases: list | None = None, fog: bool = True) -> dict:
    with tempfile.TemporaryDirectory() as folder:
        tmp = Path(folder)
        return {"sdf": sdf_part(quick, tmp, cases), "fog": fog_part(quick, tmp) if fog else {"rows": []}}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--worker")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json")
    parser.add_argument("--cases", help="mesh:resolution,... (default: the part's list)")
    parser.add_argument("--no-fog", action="store_true")
    args = parser.parse_args()
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return
    cases = [(c.split(":")[0], int(c.split(":")[1])) for c in args.cases.split(",")] if args.cases else None
    result = measure(args.quick, cases, not args.no_fog)
    text = render(result)
    print(text)
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
