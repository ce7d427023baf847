"""Whole libraries (issue 18): `slicemap batch` on a LocalCluster beside the ways people do it now.

    python bench/batch.py               # ~5-10 min on 2 shared cores; prints a table, writes JSON
    python bench/batch.py --quick       # fewer one-process-per-asset samples, no 128^3 runs
    python bench/run.py --parts batch   # the same, as a part of `make bench`

The library: >= 400 generated assets (tori, UV spheres, capsules, noisy icospheres, box clusters),
log-uniform in triangle count from 1k to 200k with most under 20k, spread over every scene format
(.glb, .obj, .ply, .stl binary and ASCII, .off), plus a few malformed files. It is made once
(deterministic, seeded) into out/bench-batch-lib-v{LIB_VERSION}/ and reused.

Rows, each at 64^3 and 128^3 to .binvox, on the same asset sets:

* (a) one process per asset in a loop, `slicemap voxelize ASSET -r R -o X.binvox`, as a Makefile
  does: on an evenly spaced sample of the set (assets/s is per asset, so the sample stands for the
  set; the whole loop would take longer than the rest of the bench);
* (b) `slicemap voxelize ASSETS... -o DIR/ --jobs 2` (a process pool, one GL context per process);
* (c) `slicemap batch DIR -o OUT --workers 2` (a Dask LocalCluster of 2), and (c1) with 1 worker.

Every time is a whole command, process start to exit; the batch rows also give the cluster's
start-up, the steady rate after it, and the per-asset overhead inside a worker (a task's wall
time minus the stages it reports: load, voxelize, write) and around it (Dask scheduling and
transfer: the steady wall time x workers / assets minus the mean task time). Targets from the
issue: (c) >= 10x (a), and (c) >= 20 assets/s at 64^3 on the assets under 20k triangles.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
LIB_VERSION = 3
LIB_SIZE = 400
SMALL = 20_000  # triangles: the "small assets" of the 20 assets/s target
ENV = dict(os.environ, PYTHONPATH=str(REPO))
FORMATS = ["glb", "obj", "ply", "stl", "off"]
TARGET_RATIO = 10.0
TARGET_RATE = 20.0


def say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def slicemap_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "slicemap_cli.cli.main", *args]


# ------------------------------------------------------------------------------------ the library
def _shape(rng: random.Random, triangles: int):
    import numpy as np
    import trimesh

    kind = rng.choice(["torus", "sphere", "capsule", "blob", "boxes"])
    if kind == "torus":
        major = max(8, int(math.sqrt(triangles / 2) * 1.6))
        mesh = trimesh.creation.torus(1.0, rng.uniform(0.2, 0.45), major_sections=major,
                                      minor_sections=max(3, triangles // (2 * major)))
    elif kind == "sphere":
        n = max(4, int(math.sqrt(triangles / 2)))
        mesh = trimesh.creation.uv_sphere(count=[n, n])
    elif kind == "capsule":
        n = max(4, int(math.sqrt(triangles / 2)))
        mesh = trimesh.creation.capsule(height=rng.uniform(0.5, 2.0), radius=0.5, count=[n, n])
    elif kind == "blob":
        level = max(3, min(6, round(math.log(triangles / 20, 4))))  # 1280 .. 81920 triangles
        mesh = trimesh.creation.icosphere(subdivisions=level)
        direction = np.asarray(mesh.vertices)
        bumps = 1 + 0.15 * np.sin(direction @ np.array([rng.uniform(2, 6) for _ in range(3)]))
        mesh = trimesh.Trimesh(direction * bumps[:, None], mesh.faces, process=False)
    else:
        parts = []
        for _ in range(max(1, min(40, triangles // 12 // 16))):
            box = trimesh.creation.box(extents=[rng.uniform(0.1, 0.6) for _ in range(3)])
            box.apply_translation([rng.uniform(-1, 1) for _ in range(3)])
            parts.append(box)
        mesh = trimesh.util.concatenate(parts)
        while len(mesh.faces) * 4 <= triangles:
            mesh = mesh.subdivide()
    if len(mesh.faces) < 1_000:  # the rounding of the sections above: keep the 1k floor
        mesh = mesh.subdivide()
    mesh.apply_scale([rng.uniform(0.5, 2.0) for _ in range(3)])
    angle = rng.uniform(0, math.pi)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(angle, [rng.random() + 0.1, rng.random(), 1]))
    return kind, mesh


def make_library(size: int = LIB_SIZE) -> tuple[Path, list[dict]]:
    """The generated library (made once, then read from its index)."""
    import trimesh

    root = REPO / "out" / f"bench-batch-lib-v{LIB_VERSION}-{size}"
    index = root / "library.json"
    if index.is_file():
        return root, json.loads(index.read_text())
    say(f"bench batch: generating {size} assets into {root} (once) ...")
    shutil.rmtree(root, ignore_errors=True)
    rng = random.Random(18)
    assets = []
    for i in range(size):
        # log-uniform in 1k..200k, with 85% of the assets under 20k triangles
        lo, hi = (1_000, SMALL) if rng.random() < 0.85 else (SMALL, 190_000)
        wanted = int(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        kind, mesh = _shape(rng, wanted)
        while len(mesh.faces) > 200_000:  # a shape's sections overshoot: ask again for fewer
            wanted = int(wanted * 0.6)
            kind, mesh = _shape(rng, wanted)
        fmt = FORMATS[i % len(FORMATS)]
        folder = root / kind
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"a{i:04d}.{fmt}"
        if fmt == "stl" and i % 4 == 3 and len(mesh.faces) < SMALL:
            path.write_text(trimesh.exchange.stl.export_stl_ascii(mesh))
            fmt = "stl-ascii"
        else:
            mesh.export(path)
        assets.append({"path": str(path.relative_to(root)), "format": fmt, "kind": kind,
                       "triangles": int(len(mesh.faces))})
    bad = root / "malformed"
    bad.mkdir()
    good = (root / assets[0]["path"]).read_bytes()
    for name, data in [("cut.glb", good[: len(good) // 3]), ("noise.stl", bytes(range(256)) * 3),
                       ("counts.off", b"OFF\n100000 200000 0\n0 0 0\n"), ("index.obj", b"v 0 0 0\nf 1 2 3\n"),
                       ("empty.ply", b"")]:
        (bad / name).write_bytes(data)
        assets.append({"path": f"malformed/{name}", "format": name.rsplit(".", 1)[1], "kind": "malformed",
                       "triangles": 0})
    index.write_text(json.dumps(assets, indent=0))
    return root, assets


# ------------------------------------------------------------------------------------ the runs
def timed(cmd: list[str], cwd: Path | None = None) -> tuple[float, subprocess.CompletedProcess]:
    begin = time.perf_counter()
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, cwd=cwd)
    return time.perf_counter() - begin, done


def loop_per_asset(root: Path, sample: list[dict], res: int, tmp: Path) -> dict:
    """(a) one `slicemap voxelize` process per asset."""
    out = tmp / f"loop{res}"
    out.mkdir(parents=True, exist_ok=True)
    total = 0.0
    for asset in sample:
        seconds, _ = timed(slicemap_cmd("-q", "voxelize", str(root / asset["path"]), "-r", str(res), "-o",
                                        str(out / (Path(asset["path"]).stem + ".binvox"))))
        total += seconds
    return {"assets": len(sample), "seconds": round(total, 3), "assets_per_second": len(sample) / total}


def pool(root: Path, assets: list[dict], res: int, tmp: Path) -> dict:
    """(b) `voxelize --jobs 2`: a process pool of 2, one GL context each."""
    out = tmp / f"jobs{res}-{len(assets)}"
    shutil.rmtree(out, ignore_errors=True)
    seconds, done = timed(slicemap_cmd("-q", "voxelize", *[str(root / a["path"]) for a in assets], "-o", str(out) + "/",
                                       "-r", str(res), "--jobs", "2", "-f", "binvox"))
    return {"assets": len(assets), "seconds": round(seconds, 3), "assets_per_second": len(assets) / seconds,
            "exit": done.returncode}


def batch(root: Path, assets: list[dict], res: int, tmp: Path, workers: int) -> dict:
    """(c) `slicemap batch` on an embedded LocalCluster of ``workers``."""
    out = tmp / f"batch{res}-{len(assets)}-{workers}"
    shutil.rmtree(out, ignore_errors=True)
    listing = tmp / f"list{res}-{len(assets)}.jsonl"
    listing.write_text("".join(json.dumps({"path": str(root / a["path"])}) + "\n" for a in assets))
    seconds, done = timed(slicemap_cmd("-q", "batch", str(listing), "-o", str(out), "-r", str(res), "-f", "binvox",
                                       "--workers", str(workers), "--json"))
    summary = json.loads(done.stdout)
    rows = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    ok = [r for r in rows if r["status"] == "ok"]
    task = [r["seconds"]["total"] for r in ok]
    inside = [r["seconds"]["total"] - sum(v for k, v in r["seconds"].items() if k not in ("total", "hash"))
              for r in ok]
    steady = summary["seconds"] - summary.get("startup_seconds", 0.0)
    around = steady * workers / len(rows) - statistics.fmean(task)
    return {"assets": len(assets), "workers": workers, "seconds": round(seconds, 3),
            "assets_per_second": len(assets) / seconds, "startup_seconds": summary.get("startup_seconds"),
            "steady_assets_per_second": len(rows) / steady, "failed": summary["failed"],
            "task_ms_median": 1000 * statistics.median(task),
            "overhead_inside_ms_median": 1000 * statistics.median(inside),
            "overhead_around_ms": 1000 * around}


def measure(quick: bool = False) -> dict:
    import tempfile

    root, assets = make_library()
    small = [a for a in assets if a["triangles"] < SMALL]  # the malformed files too (0 triangles)
    every = {"small": small, "all": assets}
    step = max(1, len(small) // (6 if quick else 20))
    results: dict = {"library": {"assets": len(assets), "small": len(small),
                                 "formats": sorted({a["format"] for a in assets}),
                                 "triangles": [min(a["triangles"] for a in assets if a["triangles"]),
                                               max(a["triangles"] for a in assets)],
                                 "malformed": sum(a["kind"] == "malformed" for a in assets)},
                     "load_average_start": os.getloadavg(), "runs": []}
    with tempfile.TemporaryDirectory(prefix="bench-batch-", dir=REPO / "out") as tmp_name:
        tmp = Path(tmp_name)
        plan = [(64, "small"), (64, "all")] + ([] if quick else [(128, "small"), (128, "all")])
        for res, name in plan:
            chosen = every[name]
            say(f"bench batch: {res}^3, {name} ({len(chosen)} assets) ...")
            row = {"resolution": res, "set": name, "assets": len(chosen)}
            sample = [a for a in chosen if a["triangles"]][::step]
            row["a_loop"] = loop_per_asset(root, sample, res, tmp)
            row["b_jobs2"] = pool(root, chosen, res, tmp)
            row["c_batch2"] = batch(root, chosen, res, tmp, 2)
            if name == "small" and res == 64:
                row["c_batch1"] = batch(root, chosen, res, tmp, 1)
            results["runs"].append(row)
    results["load_average_end"] = os.getloadavg()
    return results


def report(results: dict) -> list[str]:
    lib = results["library"]
    lines = [f"batch (issue 18): library of {lib['assets']} assets ({lib['small']} under {SMALL} triangles, "
             f"{lib['malformed']} malformed), {lib['triangles'][0]}..{lib['triangles'][1]} triangles, "
             f"formats {', '.join(lib['formats'])}; load average {results['load_average_start']} -> "
             f"{results['load_average_end']}",
             f"{'grid':>6} {'set':>5} {'assets':>6} | {'(a) loop':>9} {'(b) jobs 2':>10} {'(c) batch 2':>11} "
             f"{'c1 batch 1':>10} | {'c/a':>6} {'c/b':>5} | {'start s':>7} {'steady/s':>8} {'task ms':>7} "
             f"{'in ms':>6} {'around ms':>9}"]
    for run in results["runs"]:
        a, b, c = run["a_loop"], run["b_jobs2"], run["c_batch2"]
        c1 = run.get("c_batch1")
        one = f"{c1['assets_per_second']:.2f}/s" if c1 else "-"
        lines.append(
            f"{run['resolution']:>4}^3 {run['set']:>5} {run['assets']:>6} | {a['assets_per_second']:>7.2f}/s "
            f"{b['assets_per_second']:>8.2f}/s {c['assets_per_second']:>9.2f}/s "
            f"{one:>10} | "
            f"{c['assets_per_second'] / a['assets_per_second']:>5.1f}x {c['assets_per_second'] / b['assets_per_second']:>4.2f}x"
            f" | {c['startup_seconds'] or 0:>7.2f} {c['steady_assets_per_second']:>8.2f} {c['task_ms_median']:>7.1f} "
            f"{c['overhead_inside_ms_median']:>6.2f} {c['overhead_around_ms']:>9.1f}")
    lines.append("assets/s are whole commands (process start to exit, cluster start-up included); steady/s leaves "
                 "the cluster start-up out; 'in ms' is a task's time beyond its stages inside a worker, 'around "
                 "ms' the per-asset cost of Dask around the tasks; (a) runs on an evenly spaced sample")
    return lines


def verdicts(results: dict) -> list[tuple[str, bool, str]]:
    out = []
    for run in results["runs"]:
        if run["resolution"] != 64 or run["set"] != "small":
            continue
        a, c = run["a_loop"]["assets_per_second"], run["c_batch2"]["assets_per_second"]
        out.append((f"batch >= {TARGET_RATIO:g}x one process per asset (64^3, < 20k triangles)",
                    c >= TARGET_RATIO * a, f"{c / a:.1f}x ({c:.2f} vs {a:.2f} assets/s)"))
        out.append((f"batch >= {TARGET_RATE:g} assets/s (64^3, < 20k triangles, 2 workers)", c >= TARGET_RATE,
                    f"{c:.2f} assets/s whole command, {run['c_batch2']['steady_assets_per_second']:.2f} steady"))
        inside = run["c_batch2"]["overhead_inside_ms_median"] + max(0.0, run["c_batch2"]["overhead_around_ms"])
        out.append(("per-asset overhead inside a worker <= 15 ms", inside <= 15.0,
                    f"{run['c_batch2']['overhead_inside_ms_median']:.2f} ms in the task + "
                    f"{run['c_batch2']['overhead_around_ms']:.1f} ms of Dask around it"))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", default=str(REPO / "out" / "bench_batch.json"))
    args = parser.parse_args()
    results = measure(args.quick)
    print("\n".join(report(results)))
    for name, passed, detail in verdicts(results):
        print(f"{'PASS' if passed else 'FAIL'}  {name}: {detail}")
    Path(args.json).write_text(json.dumps(results, indent=1))
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
