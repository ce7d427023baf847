"""``slicemap batch``: voxelize whole asset libraries on Dask, with a results table and resume."""
from __future__ import annotations

import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

import click

from ..errors import OptionError, SlicemapError
from . import options, voxelize as vox

log = logging.getLogger("slicemap")

#: The preview picture's size in pixels (``view``'s default camera, one sample per pixel).
PREVIEW_SIZE = (256, 256)


@click.command(short_help="Voxelize asset libraries on Dask: a results table, resume, retries.")
@click.argument("sources", nargs=-1, required=True, metavar="SOURCE...")
@click.option("-o", "--output", "out_dir", required=True, metavar="OUT_DIR",
              help="Output folder (made when missing): the outputs mirror the sources' folders; "
                   "OUT_DIR/manifest.jsonl holds one row per asset.")
@click.option("--mode", type=click.Choice(["surface", "solid", "conservative"]), default="surface",
              show_default=True, help="As voxelize --mode.")
@click.option("--robust", is_flag=True, help="With --mode solid: vote parity along all three axes.")
@options.grid_options
@options.view_options
@options.grid_kind_option
@click.option("--backend", type=click.Choice(["gl", "cpu", "auto"]), default="gl", show_default=True,
              help="As voxelize --backend; each worker keeps one GL context for all its assets.")
@click.option("-f", "--format", "fmt", default=None, metavar="NAME",
              help="Output format: exr (default), npy, u32, binvox, vox, dense, npz, ply, obj, glb.")
@click.option("--stream", is_flag=True, help="As voxelize --stream (slicemap formats).")
@click.option("--band-memory", type=int, default=vox.BAND_MEMORY_MIB, show_default=True,
              callback=options.positive_int, metavar="MIB", help="Memory for one band when streaming.")
@options.allow_external_uris_option
@click.option("--preview", is_flag=True, help="Also a PNG per asset beside its output (view's shaded voxels).")
@click.option("--table", default=None, metavar="PATH",
              help="Also the results as CSV (.parquet beside it when pyarrow is installed; a .parquet "
                   "PATH writes Parquet only).")
@click.option("--force", is_flag=True, help="Redo every asset, even those up to date.")
@click.option("--retry-failed", is_flag=True,
              help="Redo the assets that failed or timed out before (by default a rerun keeps their rows).")
@click.option("--timeout", type=float, default=None, callback=options.positive_float, metavar="SECONDS",
              help="Stop an asset after this long (its worker is restarted) and record it as timeout.")
@click.option("--workers", type=click.IntRange(1, 256), default=None, metavar="N",
              help="Worker processes of the embedded cluster [default: one per core].")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Run on an existing Dask cluster (tcp://HOST:8786) instead of an embedded one.")
@options.json_option
@click.pass_context
def batch(ctx: click.Context, sources: tuple[str, ...], out_dir: str, table: str | None, force: bool,
          retry_failed: bool, timeout: float | None, workers: int | None, scheduler: str | None, as_json: bool,
          preview: bool, **opts: Any) -> None:
    """Voxelize every scene of SOURCE (a folder, searched recursively; a quoted glob; or a
    manifest, .csv or .jsonl, with a path and optional per-row options: resolution, mode, axis,
    format, backend, grid, voxel_size, robust) into OUT_DIR, mirroring the source folders.

    The work runs on Dask: an embedded cluster on this machine (one process per core, each with
    its own GL context kept across its assets) or --scheduler for a cluster of many machines. A
    rerun skips the assets whose output exists and whose input hash and options match the
    manifest (--force redoes them). A malformed asset is one failed row; a worker that dies costs
    only its current asset, retried once on another worker. Exit status 1 when any asset failed.

    \b
    Examples:
      slicemap batch assets/ -o voxels/ -f binvox -r 64
      slicemap batch 'models/**/*.stl' -o out/ --mode solid --preview --table results.csv
      slicemap batch list.csv -o out/ --timeout 60 --json
      slicemap batch assets/ -o out/ --scheduler tcp://head-node:8786
    """
    from ..batch import sources as found

    if opts["robust"] and opts["mode"] != "solid":
        raise click.UsageError("--robust applies to --mode solid")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise click.UsageError(f"-o {out_dir}: OUT_DIR is a file, not a folder")
    options.build_grid([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
                       dict(opts))  # option combinations that no grid allows: a usage error now
    assets = found.collect(list(sources))
    jobs = _plan(assets, out, opts, preview)
    vox._make_folder(out_dir)
    quiet = ctx.find_root().obj.get("quiet", False)
    verbose = ctx.find_root().obj.get("verbose", 0) > 0
    summary = _execute(jobs, out, (force, retry_failed), timeout, workers, scheduler, quiet, verbose)
    if table is not None:
        summary["table"] = [str(p) for p in _write_table(Path(table), summary.pop("rows"))]
    summary.pop("rows", None)
    log.info("%s", _summary_line(summary))
    if as_json:
        options.emit_json(summary)
    if summary["failed"] or summary["timeout"]:
        ctx.exit(1)


def _plan(assets: list[Any], out: Path, opts: dict[str, Any], preview: bool) -> list[dict[str, Any]]:
    """One job per asset: its effective options (the row's over the command's), output, preview."""
    from .. import __version__
    from ..batch.sources import check_unique_outputs

    jobs = []
    for index, asset in enumerate(assets):
        merged = _row_options(asset, opts, preview)
        target = asset.output(out, vox.extension_for(merged["format"]))
        vox.writer_for(str(target), merged["format"])  # an unknown format fails here, before any work
        if merged["stream"] and vox.writer_for(str(target), merged["format"])[0] == "foreign":
            raise OptionError(f"{asset.origin}: --stream writes slicemap files (.exr, .npy, .u32), not "
                              f"{target.suffix}")
        jobs.append({"index": index, "input": str(asset.path), "path": str(asset.path.resolve()),
                     "target": str(target.resolve()), "output": str(target.relative_to(out)),
                     "preview": str(target.with_suffix(".png").relative_to(out)) if preview else None,
                     "options": merged, "version": __version__})
    check_unique_outputs(assets, [Path(j["target"]) for j in jobs])
    options.no_overwrite({"SOURCE": [a.path for a in assets]},
                         {"-o": [Path(j["target"]) for j in jobs] + [out / j["preview"] for j in jobs if j["preview"]]})
    return jobs


_CHOICES = {"mode": ("surface", "solid", "conservative"), "axis": ("x", "y", "z"),
            "backend": ("gl", "cpu", "auto"), "grid": ("regular", "fitted")}


def _row_options(asset: Any, opts: dict[str, Any], preview: bool) -> dict[str, Any]:
    """Every option that shapes this asset's output, as the manifest records it."""
    merged = {"mode": opts["mode"], "robust": opts["robust"], "axis": opts["axis"], "resolution": opts["resolution"],
              "size": opts["size"], "voxel_size": opts["voxel_size"], "bounds": opts["bounds"],
              "grid": opts["grid_kind"], "backend": opts["backend"], "format": opts["fmt"],
              "stream": opts["stream"], "band_memory": opts["band_memory"] if opts["stream"] else None,
              "allow_external_uris": opts["allow_external_uris"], "preview": preview}
    if opts["view_dir"] is not None or opts["eye"] is not None:
        merged.update(view_dir=opts["view_dir"], up=opts["up"], eye=opts["eye"], look_at=opts["look_at"])
    if opts["eye"] is not None:
        merged.update(fov=opts["fov"], near=opts["near"], far=opts["far"], slice_spacing=opts["slice_spacing"])
    merged.update(asset.options)
    for name, allowed in _CHOICES.items():
        if merged[name] not in allowed:
            raise OptionError(f"{asset.origin}: {name} {merged[name]!r} is not one of {', '.join(allowed)}")
    if not isinstance(merged["resolution"], int) or merged["resolution"] < 1:
        raise OptionError(f"{asset.origin}: resolution must be a positive whole number")
    if merged["robust"] and merged["mode"] != "solid":
        raise OptionError(f"{asset.origin}: robust applies to mode solid")
    if merged["format"] is not None:
        merged["format"] = str(merged["format"]).lower().lstrip(".")
    return merged


def _execute(jobs: list[dict[str, Any]], out: Path, redo: tuple[bool, bool], timeout: float | None, workers: int | None,
             scheduler: str | None, quiet: bool, verbose: bool) -> dict[str, Any]:
    """Skip what is up to date, run the rest on Dask, keep the manifest; the summary."""
    from ..batch import engine, table
    from ..batch.progress import Tally

    start = time.perf_counter()
    previous = table.read_manifest(out)
    manifest = table.Log(out, previous)
    manifest.plan(j["output"] for j in jobs)
    bar = options.TerminalBar(len(jobs), "batch", show_eta=False, item_show_func=lambda text: text) if (
        not quiet and sys.stderr.isatty() and len(jobs) > 1) else None
    tally = Tally(len(jobs), bar.update if bar is not None else None)
    todo = []
    try:
        for job in jobs:
            row = _check_input(job, previous.get(job["output"]), redo, out)
            if row is None:
                todo.append(job)
            else:
                manifest.append(row)
                tally.add(row)
        summary: dict[str, Any] = {"workers": 0, "scheduler": scheduler or "embedded LocalCluster"}
        if todo:
            begin = time.perf_counter()
            client, cluster = engine.connect(scheduler, workers, verbose)
            try:
                summary["workers"] = sum(client.nthreads().values())
                summary["startup_seconds"] = round(time.perf_counter() - begin, 3)
                engine.run(client, todo, run_asset, timeout=timeout,
                           on_done=lambda outcome: _finish(outcome, manifest, tally),
                           on_abandon=_abandon)
            finally:
                _close(client, cluster)
                _remove_stale_temporaries(todo)
    finally:
        if bar is not None:
            bar.close()
        rows = manifest.close()
    ours = set(manifest.order)
    return tally.summary(time.perf_counter() - start) | summary | {
        "manifest": str(out / table.MANIFEST), "rows": [r for r in rows if r["output"] in ours]}


def _check_input(job: dict[str, Any], previous: dict[str, Any] | None, redo: tuple[bool, bool],
                 out: Path) -> dict[str, Any] | None:
    """The row of an asset that needs no work (up to date, or unreadable), else None (hashed)."""
    from ..batch import table

    begin = time.perf_counter()
    try:
        job["sha256"] = table.file_sha256(Path(job["path"]))
    except OSError as exc:
        return _row(job, "failed", f"{job['input']}: cannot read ({exc.strerror or exc})")
    job["seconds_hash"] = round(time.perf_counter() - begin, 6)
    force, retry_failed = redo
    if not force and table.up_to_date(previous, job["sha256"], job["options"], job["version"], out, retry_failed):
        assert previous is not None
        return dict(previous, skipped=True, input=job["input"])
    return None


def _row(job: dict[str, Any], status: str, error: str | None) -> dict[str, Any]:
    from ..batch.table import now

    return {"input": job["input"], "sha256": job.get("sha256"), "options": job["options"],
            "version": job["version"], "status": status, "error": error, "skipped": False,
            "output": job["output"], "preview": None, "output_bytes": None, "finished": now()}


def _finish(outcome: Any, manifest: Any, tally: Any) -> None:
    row = outcome.row if outcome.row is not None else _row(outcome.job, outcome.status, outcome.error)
    if outcome.row is None:
        _abandon(outcome.job)
        log.error("%s: %s", outcome.job["input"], outcome.error)
    elif row["status"] != "ok":
        log.error("%s", row["error"])
    row["attempts"] = outcome.attempts
    manifest.append(row)
    tally.add(row)


def _outputs(job: dict[str, Any]) -> list[Path]:
    return [Path(job["target"])] + ([Path(job["target"]).with_suffix(".png")] if job["preview"] else [])


def _abandon(job: dict[str, Any]) -> None:
    """A job that did not finish: no temporary file of it stays behind."""
    from ..io import remove_temporaries

    remove_temporaries(_outputs(job))


def _remove_stale_temporaries(jobs: list[dict[str, Any]]) -> None:
    """Once the cluster is closed no job of this batch is writing: a temporary file beside one of
    its outputs was left by a worker that died mid-write (its job was retried elsewhere, or
    failed)."""
    from ..io import remove_temporaries

    remove_temporaries(target for job in jobs for target in _outputs(job))


def _close(client: Any, cluster: Any) -> None:
    try:
        client.close(timeout=10)
    finally:
        if cluster is not None:
            cluster.close(timeout=20)


def _write_table(path: Path, rows: list[dict[str, Any]]) -> list[Path]:
    from ..batch.table import write_table

    try:
        return write_table(path, rows)
    except OSError as exc:
        raise SlicemapError(f"{path}: cannot write the table ({exc.strerror or exc})") from None


def _summary_line(s: dict[str, Any]) -> str:
    parts = [f"{s['done']} done", f"{s['skipped']} up to date"]
    parts += [f"{s[k]} {k}" for k in ("failed", "timeout") if s[k]]
    if s["failed_before"]:
        parts[-1] += f" ({s['failed_before']} as recorded before; --retry-failed redoes them)"
    return (f"batch: {s['assets']} assets: {', '.join(parts)} in {s['seconds']:.1f} s "
            f"({s['assets_per_second']:.1f} assets/s done) -> {s['manifest']}")


# -- on the workers ------------------------------------------------------------------------------

#: Per worker thread: its GL context (made on first use, kept for every later asset) and backend.
_local = threading.local()


def run_asset(job: dict[str, Any]) -> dict[str, Any]:
    """On a worker: voxelize one asset into its output (and preview); its manifest row. A bad
    asset is a failed row with the one-line error; nothing is raised."""
    row = _row(job, "ok", None)
    begin = time.perf_counter()
    warnings = _Capture()
    try:
        row.update(_voxelize_asset(job))
    except SlicemapError as exc:
        row.update(status="failed", error=str(exc))
    except MemoryError:
        row.update(status="failed", error=f"{job['input']}: out of memory; use a smaller resolution")
    except Exception as exc:  # a bug or a library's surprise: still one row, one line
        row.update(status="failed", error=f"{job['input']}: internal error: {type(exc).__name__}: {exc}")
    finally:
        warnings.close()
    row["warnings"] = warnings.lines
    row.setdefault("seconds", {})
    row["seconds"] = {"hash": job.get("seconds_hash")} | row["seconds"] | {
        "total": round(time.perf_counter() - begin, 6)}
    row["worker"] = _worker_name()
    return row


def _voxelize_asset(job: dict[str, Any]) -> dict[str, Any]:
    o = job["options"]
    grid_opts = {k: o.get(k) for k in ("axis", "resolution", "size", "voxel_size", "bounds", "view_dir", "up", "eye",
                                       "look_at", "near", "far")}
    grid_opts.update(robust=o["robust"], grid_kind=o["grid"], stream=o["stream"], allow_external_uris=o["allow_external_uris"],
                     band_memory=o["band_memory"] or vox.BAND_MEMORY_MIB, fov=o.get("fov") or 60.0,
                     slice_spacing=o.get("slice_spacing") or "linear")
    grid_opts = {k: v for k, v in grid_opts.items() if v is not None or k in ("bounds", "size", "voxel_size")}
    backend, gl_ctx = _worker_gl(o["backend"])
    try:
        Path(job["target"]).parent.mkdir(parents=True, exist_ok=True)  # the mirrored folder
    except OSError as exc:
        raise SlicemapError(f"{job['target']}: cannot create its folder ({exc.strerror or exc})") from None
    keep: dict[str, Any] = {}
    record = vox._one(job["path"], job["target"], o["mode"], grid_opts, backend, o["format"], gl_ctx, True,
                      watertight=True, keep=keep)
    seconds = dict(record["seconds"])
    seconds.pop("total", None)
    out = {"grid": f"{record['width']}x{record['height']}x{record['slices']}", "width": record["width"],
           "height": record["height"], "slices": record["slices"], "voxels_set": record["voxels_set"],
           "triangles": record["triangles"], "objects": record["objects"], "watertight": record["watertight"],
           "output_bytes": Path(job["target"]).stat().st_size, "backend": backend}
    if job["preview"]:
        begin = time.perf_counter()
        _preview(job, keep.get("slicemap"))
        seconds["preview"] = round(time.perf_counter() - begin, 6)
        out["preview"] = job["preview"]
    out["seconds"] = seconds
    return out


def _worker_gl(backend: str) -> tuple[str, Any]:
    """(backend, this thread's GL context or None): made once per worker thread, then reused."""
    if backend == "cpu":
        return "cpu", None
    if not hasattr(_local, "gl"):
        if backend == "auto":
            _local.gl = vox._resolve_auto()
        else:
            from .. import gl

            _local.gl = ("gl", gl.create_context())
    resolved, ctx = _local.gl
    return resolved, ctx


def _preview(job: dict[str, Any], slicemap: Any) -> None:
    """The asset's voxels drawn as ``view`` draws a slicemap by default, into its PNG."""
    from .. import formats, gl
    from ..effects.view.render import default_camera, occupied_points_world, render_slicemap
    from ..io.png import write_picture

    if slicemap is None:  # streamed: read the file back
        slicemap = formats.read(job["target"], format=job["options"]["format"])
    ctx = _worker_gl("gl")[1] if job["options"]["backend"] != "cpu" else None
    if ctx is None:
        if not hasattr(_local, "preview_ctx"):
            _local.preview_ctx = gl.create_context()
        ctx = _local.preview_ctx
    camera = default_camera(slicemap.grid, *PREVIEW_SIZE, fov=40.0, eye=None, look_at=None, up=(0.0, 1.0, 0.0),
                            points=occupied_points_world(slicemap))
    image = render_slicemap(slicemap, camera, color_by="depth", ctx=ctx).image
    write_picture(str(Path(job["target"]).with_suffix(".png")), image)


def _worker_name() -> str | None:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return None


class _Capture(logging.Handler):
    """The library's warnings about one asset, kept for its row instead of a worker's stderr."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []
        self.logger = logging.getLogger("slicemap")
        self.saved = (self.logger.handlers[:], self.logger.level, self.logger.propagate)
        self.logger.handlers[:] = [self]
        self.logger.setLevel(logging.WARNING)
        self.logger.propagate = False

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(record.getMessage())

    def close(self) -> None:
        self.logger.handlers[:], self.logger.level, self.logger.propagate = self.saved
        super().close()
