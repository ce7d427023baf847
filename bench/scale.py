"""Big grids: time and peak RSS of `slicemap voxelize` at N^3 voxels, surface and solid.

    .venv/bin/python bench/scale.py                     # 1024, 2048, and 4096 when the disk allows
    .venv/bin/python bench/scale.py -n 1024 2048 --backend cpu --format exr
    .venv/bin/python bench/scale.py --json scale.json   # also write the rows

Each row is one fresh `slicemap -v voxelize MESH --size N N N --mode M -o OUT --json` process
(so its peak RSS is its own, read back from the command's JSON, which takes it from
``getrusage``); the grid is exactly N^3 over the mesh's bounds (stretched voxels), so N = 4096
is 8 GiB of bits. Grids above 512 MiB of bits are streamed to the file band by band. The
output goes to a temporary folder next to this repository (not /tmp, which may be RAM) and is
deleted right after each row; a row whose file would not fit on that disk (with 2 GiB to
spare) is skipped, with the reason. ``rows()`` is what bench/run.py calls.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
DRAGON = REPO.parent / "shared" / "scenes" / "classic" / "dragon_vrip.ply"
SIZES = (1024, 2048, 4096)
MODES = ("surface", "solid")
#: Disk left free after the largest file.
DISK_SPARE = 2 * 2**30


def _slicemap() -> list[str]:
    exe = Path(sys.executable).parent / "slicemap"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "slicemap_cli.cli.main"]


def _mesh() -> Path:
    if DRAGON.exists():
        return DRAGON
    # No shared dragon: a bumpy 1.3M-triangle icosphere, written once beside the outputs.
    import numpy as np
    import trimesh

    target = REPO / "out" / "scale_mesh.ply"
    if not target.exists():
        target.parent.mkdir(exist_ok=True)
        mesh = trimesh.creation.icosphere(subdivisions=8)
        rng = np.random.default_rng(7)
        directions = rng.normal(size=(16, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        mesh.vertices *= (1 + 0.3 * np.exp(8 * (mesh.vertices @ directions.T - 1)).sum(axis=1))[:, None]
        mesh.export(target)
    return target


def file_bytes(n: int, fmt: str) -> int:
    """Size of the words of an n^3 grid (the .npy/.u32 file; an upper bound for .exr)."""
    return n * n * n // 8


def run_row(mesh: Path, n: int, mode: str, backend: str, fmt: str, folder: Path, timeout: float) -> dict:
    row = {"tool": f"slicemap-{backend}", "size": n, "resolution": n, "mode": mode, "format": fmt, "bench": "scale"}
    free = shutil.disk_usage(folder).free
    need = file_bytes(n, fmt) + DISK_SPARE
    if fmt != "exr" and need > free:
        row["skipped"] = f"needs {need / 2**30:.1f} GiB of disk with the spare, {free / 2**30:.1f} GiB free"
        return row
    out = folder / f"scale_{n}_{mode}.{fmt}"
    cmd = _slicemap() + ["-v", "voxelize", str(mesh), "--size", str(n), str(n), str(n), "--mode", mode,
                         "--backend", backend, "-o", str(out), "--json"]
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        row["skipped"] = f"timed out after {timeout:.0f} s"
        return row
    finally:
        row["wall_seconds"] = time.perf_counter() - start
        for path in (out, Path(str(out) + ".json")):
            path.unlink(missing_ok=True)
    if proc.returncode != 0:
        row["skipped"] = f"failed ({proc.returncode}): {(proc.stderr.strip().splitlines() or ['?'])[-1]}"
        return row
    summary = json.loads(proc.stdout)
    row.update(
        seconds=summary["seconds"]["total"],
        stages={k: v for k, v in summary["seconds"].items() if k != "total"},
        peak_rss_mb=summary["peak_rss_mib"],
        voxels_set=summary["voxels_set"],
        streamed=summary.get("streamed"),
        triangles=summary["triangles"],
        bits_mib=n ** 3 / 8 / 2**20,
    )
    return row


def rows(sizes=SIZES, modes=MODES, backend: str = "gl", fmt: str = "npy", timeout: float = 1800,
         folder: Path | None = None) -> list[dict]:
    """One dict per (size, mode): seconds, peak_rss_mb, stages, voxels_set; or 'skipped'."""
    mesh = _mesh()
    base = folder or REPO / "out"
    base.mkdir(exist_ok=True)
    out: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="scale-", dir=base) as tmp:
        for n in sizes:
            for mode in modes:
                print(f"scale: {mode} {n}^3 ...", file=sys.stderr, flush=True)
                out.append(run_row(mesh, n, mode, backend, fmt, Path(tmp), timeout))
    return out


def render(table: list[dict]) -> str:
    lines = [f"{'N^3':>6} {'mode':8} {'bits':>9} {'seconds':>8} {'peak RSS':>9}  stages"]
    for row in table:
        if "skipped" in row:
            lines.append(f"{row['size']:>6} {row['mode']:8} {'':>9} {'-':>8} {'-':>9}  skipped: {row['skipped']}")
            continue
        stages = ", ".join(f"{k} {v:.1f}" for k, v in row["stages"].items())
        streamed = f" ({row['streamed']['bands']} bands)" if row.get("streamed") else ""
        lines.append(f"{row['size']:>6} {row['mode']:8} {row['bits_mib']:>5.0f} MiB {row['seconds']:8.1f} "
                     f"{row['peak_rss_mb']:>5.0f} MiB  {stages}{streamed}")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-n", "--sizes", type=int, nargs="+", default=list(SIZES))
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=["surface", "solid", "conservative"])
    parser.add_argument("--backend", default="gl", choices=["gl", "cpu"])
    parser.add_argument("--format", default="npy", choices=["npy", "u32", "exr"])
    parser.add_argument("--json", default=None, help="also write the rows here")
    args = parser.parse_args()
    table = rows(args.sizes, args.modes, args.backend, args.format)
    print(f"mesh: {_mesh()}; backend {args.backend}; .{args.format}")
    print(render(table))
    if args.json:
        Path(args.json).write_text(json.dumps(table, indent=2))


if __name__ == "__main__":
    main()
