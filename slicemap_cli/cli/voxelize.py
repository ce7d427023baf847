"""``slicemap voxelize``: scenes in, slicemap files out."""
from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from ..errors import FormatError, SlicemapError
from ..timings import Timings, peak_rss_mib
from . import animated, options

log = logging.getLogger("slicemap")

#: --band-memory's default in MiB: ``voxelize.stream.DEFAULT_BAND_BYTES``, written here so that
#: ``voxelize --help`` does not load the voxelizers (numpy); tests/test_cli_startup.py keeps the
#: two equal.
BAND_MEMORY_MIB = 512


@click.command(short_help="Voxelize scenes into slicemap files.")
@click.argument("scenes", nargs=-1, required=True, metavar="SCENE...")
@click.option("-o", "--output", default=None, metavar="PATH", callback=options.stdout_output,
              help="Output file (.exr, .npy, .u32; '-' for stdout, .exr unless --format says), or a folder (made when missing) "
                   "when several scenes are given. Default: SCENE's name with .exr, here.")
@click.option("--mode", type=click.Choice(["surface", "solid", "conservative"]), default="surface",
              show_default=True,
              help="surface: the paper's method, one voxel per covered pixel centre (steep or tiny "
                   "triangles leave holes). solid: voxels whose centre is inside a closed mesh (parity). "
                   "conservative: every voxel whose closed box touches a triangle (no holes).")
@click.option("--robust", is_flag=True,
              help="With --mode solid: vote parity along all three axes (for meshes that are not "
                   "watertight); reports the columns with an odd number of crossings.")
@options.grid_options
@options.view_options
@options.grid_kind_option
@click.option("--backend", type=click.Choice(["gl", "cpu", "auto"]), default="gl", show_default=True,
              help="gl: headless EGL OpenGL (llvmpipe or a GPU driver); surface and solid rasterize "
                   "on a GPU and run a compute-shader scan on llvmpipe (SLICEMAP_GL_SCAN=raster|compute "
                   "forces one). cpu: the same rules in numba. auto: gl on a hardware driver, cpu where "
                   "GL is a software rasterizer (llvmpipe) or missing.")
@click.option("-f", "--format", "fmt", default=None, metavar="NAME",
              help="Output format when the extension does not say: exr, npy, u32 (slicemaps); binvox, "
                   "vox, dense (bool .npy), npz, ply (voxel centres), obj, glb (box meshes), as convert "
                   "writes them.")
@click.option("--stream", "stream", is_flag=True,
              help="Voxelize in row bands and write each band to the file as it is done, so "
                   "memory holds one band, not the grid (automatic above 512 MiB of bits).")
@click.option("--band-memory", type=int, default=BAND_MEMORY_MIB, show_default=True,
              callback=options.positive_int, metavar="MIB", help="Memory for one band when streaming.")
@click.option("--vdb", "vdb_kind", type=click.Choice(["fog", "level-set"]), default="fog", show_default=True,
              help=".vdb / .nvdb output: fog (density 1 in set voxels) or level-set (the exact narrow-band "
                   "signed distance of the triangles, as slicemap sdf makes it).")
@click.option("--vdb-band", type=float, default=3.0, show_default=True, callback=options.positive_float,
              metavar="VOXELS", help="--vdb level-set: half-width of the narrow band in voxels.")
@options.allow_external_uris_option
@click.option("--attributes", "attributes", default=None, metavar="LIST",
              help="Also record per set voxel what the surface looked like: any of color, material, normal "
                   "(comma-separated). color: glTF baseColorFactor x baseColorTexture x COLOR_0, OBJ Kd x map_Kd, "
                   "averaged in linear light, stored as 8-bit sRGB + alpha; material: the majority material "
                   "(index and name); normal: the mean geometric normal. Stored in .exr/.npy/.u32 and used "
                   "by .vox, .ply, .obj, .glb, .npz and view. Surface and solid modes.")
@click.option("--fill-attributes", is_flag=True,
              help="With --mode solid --attributes: interior voxels take the attributes of the nearest "
                   "surface voxel (else they have none: coverage 0).")
@click.option("--strict", is_flag=True,
              help="With --attributes color: a missing or undecodable texture is an error (default: a "
                   "warning, and the material's factor colour).")
@click.option("-j", "--jobs", type=click.IntRange(1, 64), default=1, show_default=True,
              help="With several scenes: worker processes, each with its own GL context (a plain "
                   "process pool; for whole libraries, with resume and retries: slicemap batch).")
@options.time_options
@options.json_option
@options.force_tty_option
@click.pass_context
def voxelize(
    ctx: click.Context,
    scenes: tuple[str, ...],
    output: str | None,
    mode: str,
    axis: str,
    resolution: int,
    bounds: Any,
    size: Any,
    voxel_size: float | None,
    robust: bool,
    backend: str,
    fmt: str | None,
    stream: bool,
    band_memory: int,
    allow_external_uris: bool,
    jobs: int,
    as_json: bool,
    **view: Any,
) -> None:
    """Voxelize SCENE (glTF .gltf/.glb, .obj, .ply, .stl, .off) into a slicemap, or straight into any
    format convert writes (.binvox, .vox, .npz, .ply points, .obj/.glb box meshes, -f dense).

    The grid looks along --axis at the scene's bounds (or --bounds), with --resolution voxels
    on the longest side; --view-dir looks along any direction, --eye/--look-at makes a
    perspective (light frustum) grid. Slices come 32 to a word, so the depth is rounded up to a multiple of
    32 (the command says when). Every object of the scene is voxelized, node transforms applied.

    \b
    Examples:
      slicemap voxelize tree.glb -o tree.exr
      slicemap voxelize statue.obj --mode solid -r 512 -o statue.npy
      slicemap voxelize room.gltf --axis y --size 256 64 256 -o room.u32
      slicemap voxelize tree.glb --view-dir -0.4 -1 -0.3 -r 512 -o light.exr
      slicemap voxelize creature.obj --grid fitted --mode solid -r 256 -o creature.exr
      slicemap voxelize room.gltf --eye 2 3 1 --look-at 0 0 0 --fov 70 -o spot.exr
      slicemap voxelize a.glb b.obj c.gltf -o outdir/   (made when missing)
      slicemap voxelize assets/*.glb -o outdir/ --jobs 2 --json
      slicemap voxelize tree.glb -o - | slicemap info -
      slicemap voxelize creature.obj -o creature.binvox   (also .vox, .npz, .ply, .obj, .glb)
      slicemap voxelize dragon.ply --size 4096 4096 4096 -o dragon.npy   (streamed)
      slicemap voxelize walk.glb --time 0.5 -o pose.exr   (an animated glTF at 0.5 s)
      slicemap voxelize walk.glb --frames 0:2:0.1 -o 'walk_{frame:04d}.exr'   (+ walk.json)
      slicemap voxelize Duck.glb --attributes color,material -o duck.vox   (coloured voxels)
    """
    parallel = len(scenes) > 1 and jobs > 1  # worker processes voxelize the scenes, not this one
    if backend != "cpu" and not parallel:  # this process will make a GL context
        from .. import gl

        gl.warm_up()  # the driver starts beside the imports below
    time_opts = {k: view.pop(k) for k in ("at_time", "frames_spec", "fps", "animation")}
    _check_attribute_options(view, mode, robust, stream)
    if "color" in (view.get("attributes") or ()) and scenes[0] != "-":
        from ..scene import texture_ahead  # the first scene's images inflate beside the imports

        texture_ahead.start(scenes[0])
    if robust and mode != "solid":
        raise click.UsageError("--robust applies to --mode solid")
    if output == "-":
        fmt = fmt or "exr"  # the one slicemap format that is a single stream
        _refuse_unstreamable(fmt)
    if stream and output == "-":
        raise click.UsageError("--stream writes a file band by band; it cannot write to stdout ('-o -')")
    if stream and robust:
        raise click.UsageError("--robust needs the whole grid in memory; it cannot be combined with --stream")
    if view.get("grid_kind") == "fitted":
        # The fitted ranges are one (2, H, W) array computed up front; bands stream with them.
        if robust:
            raise click.UsageError("--robust needs --grid regular")
    batch = len(scenes) > 1
    if batch and output == "-":
        raise click.UsageError("several scenes cannot all go to stdout; give -o FOLDER")
    into_folder = output is not None and output != "-" and (batch or output.endswith("/") or Path(output).is_dir())
    if into_folder and Path(output).exists() and not Path(output).is_dir():
        raise click.UsageError(f"-o {output}: with several scenes (or a name ending in /) -o is a folder; "
                               f"this is a file")
    quiet = ctx.find_root().obj.get("quiet", False)

    grid_opts = dict(view, robust=robust, axis=axis, resolution=resolution, size=size, voxel_size=voxel_size,
                     bounds=bounds, stream=stream, band_memory=band_memory,
                     allow_external_uris=allow_external_uris)
    if animated.animated(time_opts):
        _run_animated(scenes, output, mode, grid_opts, backend, fmt, time_opts, quiet, as_json)
        return
    # the first scene's load starts now, before the imports below (numpy, the writers): one
    # process voxelizes the scenes in turn unless --jobs hands them to workers
    ahead = None if parallel else _load_ahead(scenes[0], mode, grid_opts)
    work = [(scene_path, _output_for(scene_path, output, fmt, batch)) for scene_path in scenes]
    kinds = {writer_for(target, fmt)[0] for _, target in work}  # an unknown format fails here, before work
    if stream and "foreign" in kinds:
        raise click.UsageError("--stream writes slicemap files (.exr, .npy, .u32) band by band; other formats "
                               "need the whole grid")
    options.no_overwrite({"SCENE": list(scenes)}, {"-o" if output else "output": [t for _, t in work]})
    if into_folder:
        _make_folder(output)
    if parallel:
        results = _run_parallel(work, mode, grid_opts, backend, fmt, jobs)
    else:
        results = _run_serial(work, mode, grid_opts, backend, fmt, quiet, batch, ahead)
    failures = sum(1 for r in results if "error" in r)
    log.debug("peak RSS %.0f MiB", peak_rss_mib())

    if as_json:
        options.emit_json(results[0] if not batch else {"results": results, "failed": failures})
    if batch:
        log.info("%d of %d scenes voxelized%s", len(scenes) - failures, len(scenes),
                 f", {failures} failed" if failures else "")
        if failures:
            ctx.exit(1)


def _run_animated(scenes: tuple[str, ...], output: str | None, mode: str, grid_opts: dict[str, Any], backend: str,
                  fmt: str | None, time_opts: dict[str, Any], quiet: bool, as_json: bool) -> None:
    """--time / --frames: one animated glTF posed per frame on one grid (the union of the frames'
    bounds, or --bounds; --grid fitted: fitted to every frame), each frame written to -o's
    pattern, plus the sequence manifest."""
    from .. import formats
    from ..effects.sequence import fit_sequence_grid, report, run_sequence, sequence_bounds
    from ..formats.manifest import manifest_path

    if len(scenes) > 1:
        raise click.UsageError("--time/--frames take one animated scene")
    if grid_opts.get("robust") or grid_opts.get("stream"):
        raise click.UsageError(f"--time/--frames voxelize posed frames in memory, one grid for every frame: not "
                               f"with {'--robust' if grid_opts.get('robust') else '--stream'}")
    rig, index, frames = animated.prepare(scenes[0], time_opts, grid_opts.get("allow_external_uris", False))
    pattern = animated.output_pattern(output, scenes[0], fmt, len(frames))
    kind, name = writer_for(pattern.format(frame=frames[0].frame), fmt)
    sequence = time_opts.get("frames_spec") is not None
    outputs = [pattern.format(frame=f.frame) for f in frames] + ([str(manifest_path(pattern))] if sequence else [])
    options.no_overwrite({"SCENE": list(scenes)}, {"-o": outputs})

    def write(slicemap: Any, target: str) -> Any:
        if kind == "ours":
            return formats.write(slicemap, target, format=fmt)
        from .. import exchange

        return exchange.write(slicemap, target, format=name, options=exchange.Options())

    gl_ctx = None
    try:
        backend, gl_ctx = open_backend(backend)
        union, extents = sequence_bounds(rig, index, frames, gl_ctx)  # on the GPU with GL
        bounds = grid_opts.get("bounds")
        corners = [[x, y, z] for x in union[:, 0] for y in union[:, 1] for z in union[:, 2]]
        grid = options.build_grid(corners, union if bounds is None else bounds, grid_opts)
        if grid_opts.get("grid_kind") == "fitted":  # one fit for every frame: the union of their ranges
            grid = fit_sequence_grid(rig, index, frames, grid, mode)
        with options.progress_bar(f"voxelizing {len(frames)} frames", enabled=not quiet) as progress:
            run = run_sequence(rig, index, frames, grid, mode, backend, pattern, write, ctx=gl_ctx, extents=extents,
                               fps=time_opts.get("fps") or 24.0, progress=progress,
                               manifest=manifest_path(pattern) if sequence else None)
    finally:
        if gl_ctx is not None:
            from .. import gl

            gl.release_context(gl_ctx)
    result = report(run)
    if not sequence:
        result.pop("manifest")
    seconds = result["seconds_per_frame"]["mean"]
    log.info("%s: %d frame%s of %s, %.3f s per frame, %d bytes uploaded per frame%s", scenes[0], len(frames),
             "s" if len(frames) > 1 else "", grid.describe(), seconds, run.bytes_per_frame,
             f" -> {run.manifest}" if sequence else f" -> {pattern}")
    if as_json:
        options.emit_json(result)
def _check_attribute_options(view: dict[str, Any], mode: str, robust: bool, stream: bool) -> None:
    """--attributes: parsed in place (a usage error names an unknown attribute); what it cannot
    be combined with is refused before any work."""
    text = view.get("attributes")
    if text is None:
        if view.get("fill_attributes"):
            raise click.UsageError("--fill-attributes needs --attributes")
        return
    from ..attribute_names import parse_attributes  # no numpy yet: the texture decode starts first

    try:
        view["attributes"] = parse_attributes(text)
    except SlicemapError as exc:
        raise click.UsageError(f"--attributes: {exc}") from None
    if robust or stream:
        raise click.UsageError(f"--attributes cannot be combined with {'--robust' if robust else '--stream'}")
    if view.get("fill_attributes") and mode != "solid":
        raise click.UsageError("--fill-attributes applies to --mode solid")


def _run_serial(work: list[tuple[str, str]], mode: str, grid_opts: dict[str, Any], backend: str,
                fmt: str | None, quiet: bool, batch: bool, ahead: Any) -> list[dict[str, Any]]:
    """One GL context for every scene; a failed scene of a batch is reported and the rest done.
    ``ahead``: the first scene's load, already started (``_load_ahead``): it is read on a thread
    while the GL context is made (both are start-up cost)."""
    results: list[dict[str, Any]] = []
    gl_ctx = None
    try:
        backend, gl_ctx = open_backend(backend)
        # A batch gets one bar over its scenes (on a terminal) instead of one per scene.
        with options.progress_bar(f"voxelizing {len(work)} scenes", enabled=batch and not quiet) as overall:
            for done, (scene_path, target) in enumerate(work, start=1):
                try:
                    loaded = ahead if done == 1 else None
                    results.append(_one(scene_path, target, mode, grid_opts, backend, fmt, gl_ctx, quiet or batch,
                                        ahead=loaded))
                except SlicemapError as exc:
                    if not batch:
                        raise
                    log.error("%s", exc)
                    results.append({"input": scene_path, "error": str(exc)})
                overall(done, len(work))
    finally:
        if gl_ctx is not None:
            from .. import gl

            gl.release_context(gl_ctx)
    return results


def open_backend(backend: str) -> tuple[str, Any]:
    """(backend, GL context or None) for a --backend value: 'auto' resolved, 'gl' with a new context."""
    if backend == "auto":
        return _resolve_auto()
    if backend == "gl":
        from .. import gl

        return "gl", gl.create_context()
    return backend, None


def _resolve_auto() -> tuple[str, Any]:
    """--backend auto: ('gl', context) on a hardware driver, ('cpu', None) on a software one."""
    from .. import gl
    from ..errors import GLUnavailable

    try:
        gl_ctx = gl.create_context()
    except GLUnavailable as exc:
        log.info("no GL (%s); using --backend cpu", exc)
        return "cpu", None
    if gl.is_software(gl_ctx):
        log.info("GL is %s, a software rasterizer: using --backend cpu (same rules, faster here)",
                 gl.renderer(gl_ctx))
        gl.release_context(gl_ctx)
        return "cpu", None
    return "gl", gl_ctx


#: In a --jobs worker process: its own GL context, made on first use and kept for its scenes.
_worker_state: dict[str, Any] = {}


def _worker_init(level: int) -> None:
    from .main import _StderrFormatter

    for name in ("slicemap", "slicemap_cli"):
        logger = logging.getLogger(name)
        logger.handlers[:] = []
        handler = logging.StreamHandler()
        handler.setFormatter(_StderrFormatter())
        logger.addHandler(handler)
        logger.setLevel(level)
        logger.propagate = False


def _worker_one(scene_path: str, target: str, mode: str, grid_opts: dict[str, Any], backend: str,
                fmt: str | None) -> dict[str, Any]:
    try:
        if backend == "auto" and "backend" not in _worker_state:
            _worker_state["backend"], ctx = _resolve_auto()
            if ctx is not None:
                _worker_state["ctx"] = ctx
        backend = _worker_state.get("backend", backend)
        if backend == "gl" and "ctx" not in _worker_state:
            from .. import gl

            _worker_state["ctx"] = gl.create_context()
        return _one(scene_path, target, mode, grid_opts, backend, fmt, _worker_state.get("ctx"), True)
    except SlicemapError as exc:
        logging.getLogger("slicemap").error("%s", exc)
        return {"input": scene_path, "error": str(exc)}


def _run_parallel(work: list[tuple[str, str]], mode: str, grid_opts: dict[str, Any], backend: str,
                  fmt: str | None, jobs: int) -> list[dict[str, Any]]:
    """Scenes spread over ``jobs`` processes (spawned: no GL state crosses a fork). Results keep
    the input order; a worker that dies takes only its scene down, reported like a failure."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    level = logging.getLogger("slicemap").level
    pool = ProcessPoolExecutor(max_workers=min(jobs, len(work)), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_worker_init, initargs=(level,))
    results: list[dict[str, Any]] = []
    try:
        futures = [pool.submit(_worker_one, scene_path, target, mode, grid_opts, backend, fmt)
                   for scene_path, target in work]
        for (scene_path, target), future in zip(work, futures):
            try:
                results.append(future.result())
            except BrokenProcessPool:
                message = f"{scene_path}: the worker process died"
                log.error("%s", message)
                results.append({"input": scene_path, "error": message})
                from ..io import remove_temporaries

                remove_temporaries([target])  # the dead worker could not discard its own
    except BaseException:
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return results


def writer_for(target: str, fmt: str | None) -> tuple[str, str]:
    """('ours', 'exr') for a slicemap format, ('foreign', 'binvox') for one of convert's; a
    ``FormatError`` naming both lists when the name or extension is neither."""
    from .. import formats

    if fmt is not None:
        name = fmt.lower().lstrip(".")
        if name in formats.registry:
            return "ours", name
    elif target != "-":
        suffix = Path(target).suffix.lower()[1:]
        if suffix in formats.registry:
            return "ours", suffix
    from .. import exchange  # only for other tools' formats: its writers cost start-up time

    foreign = exchange.name_for(target, fmt)
    if foreign is not None and foreign in exchange.writers:
        return "foreign", foreign
    asked = f"format {fmt!r}" if fmt is not None else (
        f"extension '{Path(target).suffix}'" if Path(target).suffix else "name (no extension)")
    raise FormatError(
        f"{target}: unknown output {asked}: slicemaps are {', '.join(formats.known())}; other tools' "
        f"formats .binvox, .vox, .npz, .ply, .obj, .glb and --format dense (bool .npy); pass --format")


def extension_for(fmt: str | None) -> str:
    """The file extension voxelize gives an output of format ``fmt`` (default .exr)."""
    name = (fmt or "exr").lower().lstrip(".")
    return ".npy" if name == "dense" else "." + name


def _output_for(scene_path: str, output: str | None, fmt: str | None, batch: bool) -> str:
    ext = extension_for(fmt)
    stem = Path(scene_path).stem
    if output is None:
        return stem + ext
    if batch or output.endswith("/") or Path(output).is_dir():
        return str(Path(output) / (stem + ext))
    return output


def _refuse_unstreamable(fmt: str) -> None:
    """-o -: a usage error naming the format when it cannot be one stream (a sidecar format)."""
    from .. import formats

    name = fmt.lower().lstrip(".")
    known = formats.registry.get(name)
    if known is not None and known.write_bytes is None:
        streams = ", ".join(f.extension for f in formats.registry.values() if f.write_bytes is not None)
        raise click.UsageError(f"-o - (stdout): {known.extension} cannot be streamed, its grid lives in a "
                               f"sidecar file; streams: {streams}")


def _make_folder(folder: str) -> None:
    """-o FOLDER: created with its parents when missing, like ``mkdir -p``."""
    try:
        Path(folder).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SlicemapError(f"{folder}: cannot create the output folder ({exc.strerror or exc})") from None


def _load_ahead(scene_path: str, mode: str, grid_opts: dict[str, Any], watertight: bool = False) -> Any:
    """The scene's load started on a thread (``scene.ahead``); the watertight check follows it
    there where the solid warning or --json's flag needs it."""
    from ..scene.ahead import SceneAhead

    return SceneAhead(scene_path, allow_external_uris=grid_opts.get("allow_external_uris", False),
                      attributes=bool(grid_opts.get("attributes")), textures="color" in (grid_opts.get("attributes") or ()),
                      check_watertight=watertight or (mode == "solid" and not grid_opts.get("robust", False)))


def _one(scene_path: str, target: str, mode: str, grid_opts: dict[str, Any], backend: str,
         fmt: str | None, gl_ctx: Any, quiet: bool, watertight: bool = False,
         keep: dict[str, Any] | None = None, ahead: Any = None) -> dict[str, Any]:
    """Voxelize one scene into ``target``; its ``--json`` record. ``watertight`` adds whether
    every object is closed; ``keep`` (a dict) receives the slicemap when it was not streamed;
    ``ahead`` is this scene's load, already started (``_load_ahead``)."""
    from .. import formats
    from ..voxelize import GLVoxelizer, voxelize as run_voxelize, voxelize_robust
    from ..voxelize import stream as streaming

    timings = Timings()
    if ahead is None:
        ahead = _load_ahead(scene_path, mode, grid_opts, watertight)
    start = ahead.started
    robust = grid_opts.get("robust", False)
    scene = ahead.scene()
    timings.add("load", ahead.load_seconds)
    for warning in scene.warnings:
        log.warning("%s: %s", scene_path, warning)
    grid = _grid_for(scene_path, scene, mode, grid_opts, timings)
    report, streamed = None, None
    kind, name = writer_for(target, fmt)
    use_stream = kind == "ours" and (grid_opts.get("stream", False) or (
        not robust and str(target) != "-" and streaming.should_stream(grid) and streaming.can_stream(grid)))
    with options.progress_bar(f"voxelizing {Path(scene_path).name}", enabled=not quiet) as progress:
        if use_stream:
            band_bytes = grid_opts.get("band_memory", streaming.DEFAULT_BAND_BYTES // 2**20) * 2**20
            streamed = streaming.voxelize_to_file(scene, grid, target, mode=mode, backend=backend, format=fmt,
                                                  ctx=gl_ctx, timings=timings, progress=progress,
                                                  band_bytes=band_bytes,
                                                  assume_compression=grid_opts.get("stream", False))
            log.info("streamed %d bands of %d rows", streamed.bands, streamed.band_rows)
        elif robust:
            slicemap, report = voxelize_robust(scene, grid, backend=backend, ctx=gl_ctx, timings=timings,
                                               progress=progress)
            log.info("robust solid: columns with an odd number of crossings: %s; the vote changed %d voxels",
                     ", ".join(f"{n} of {report.columns[a]} along {a}" for a, n in report.odd_columns.items()),
                     report.changed_voxels)
        else:
            slicemap = run_voxelize(scene, grid, mode=mode, backend=backend, ctx=gl_ctx,
                                    timings=timings, progress=progress)
            if grid_opts.get("attributes"):
                _add_attributes(scene_path, scene, slicemap, grid_opts, timings, backend, gl_ctx)
    written_report: dict[str, Any] = {}  # what a foreign writer measured (.vox: the palette error)
    if streamed is not None:
        written, count = streamed.path, streamed.voxels_set
    else:
        with timings.timed("write"):
            if kind == "ours":
                written = formats.write(slicemap, target, format=fmt)
            else:
                from .. import exchange

                with options.progress_bar(f"writing {Path(target).name}", enabled=not quiet) as progress:
                    write_opts = _exchange_options(scene, grid, name, grid_opts, backend, gl_ctx, progress)
                    written = exchange.write(slicemap, target, format=name, options=write_opts)
                written_report = write_opts.report
        count = slicemap.count()
    flags = ahead.watertight()  # after the write, which lets go of the GIL while the check finishes
    for warning in ahead.late_warnings:  # the zero-area count, made on the load's thread
        log.warning("%s: %s", scene_path, warning)
        scene.warnings.append(warning)
    if flags is not None:
        scene.objects = [replace(o, watertight=flag) for o, flag in zip(scene.objects, flags)]
        if mode == "solid" and not robust:
            _warn_open(scene_path, scene)
    total = time.perf_counter() - start
    voxels = grid.width * grid.height * grid.depth
    # 'compute' or 'raster': how the context's voxelizer reached the pixel centres
    gl_path = GLVoxelizer.of(gl_ctx).last_path if backend == "gl" and gl_ctx is not None else None
    log.debug("%s: %s%s", scene_path, timings.summary(), f" (GL path: {gl_path})" if gl_path else "")
    if count == 0:
        log.warning("%s: 0 voxels set: the scene does not cross the grid%s", scene_path,
                    " (check --bounds)" if grid_opts.get("bounds") is not None else "")
    if str(target) != "-":
        log.info("%s -> %s: %s, %d voxels set (%.3g%%) in %.2f s", scene_path, written,
                 grid.describe(), count, 100.0 * count / voxels, total)
    record = _record(scene_path, written, mode, backend, gl_path, grid, count, scene, report, streamed, timings, total)
    if "palette" in written_report:
        record["palette"] = written_report["palette"]
    if watertight:
        record["watertight"] = all(o.watertight for o in scene.objects)
    if keep is not None and streamed is None:
        keep["slicemap"] = slicemap
    return record


def _add_attributes(scene_path: str, scene: Any, slicemap: Any, grid_opts: dict[str, Any], timings: Timings,
                    backend: str, gl_ctx: Any) -> None:
    """--attributes: the records of the set voxels, onto ``slicemap`` (warnings logged), sampled
    on the backend that made the words."""
    from ..voxelize.attributes import fill_interior, voxel_attributes

    warnings: list[str] = []
    slicemap.attributes = voxel_attributes(scene, slicemap, grid_opts["attributes"], strict=grid_opts.get("strict", False),
                                           timings=timings, warnings=warnings, backend=backend, ctx=gl_ctx)
    for warning in warnings:
        log.warning("%s: %s", scene_path, warning)
    if grid_opts.get("fill_attributes"):
        with timings.timed("fill"):
            slicemap.attributes = fill_interior(slicemap)
    covered = int((slicemap.attributes.coverage > 0).sum())
    log.info("attributes %s: %d of %d voxels sampled", ", ".join(slicemap.attributes.names), covered,
             slicemap.attributes.count)


def _exchange_options(scene: Any, grid: Any, name: str, grid_opts: dict[str, Any], backend: str, gl_ctx: Any,
                      progress: Any = None) -> Any:
    """Options of a foreign output (``progress``: the writer's bar); a --vdb level-set gets the
    scene's exact distance field."""
    from .. import exchange

    kind, band = grid_opts.get("vdb_kind", "fog"), grid_opts.get("vdb_band", 3.0)
    if name not in ("vdb", "nvdb") or kind != "level-set":
        return exchange.Options(progress=progress)
    from ..sdf import signed_distance

    field = signed_distance(scene, grid, band=band, backend=backend if backend in ("gl", "cpu") else "cpu",
                            ctx=gl_ctx)
    return exchange.Options(vdb=kind, band=band, distance=field, progress=progress)


def _grid_for(scene_path: str, scene: Any, mode: str, grid_opts: dict[str, Any], timings: Timings) -> Any:
    """The grid the options describe for ``scene`` (fitted when asked), saying what it rounded."""
    from ..grid import fitted_summary
    from ..voxelize import fit_grid

    bounds = grid_opts.get("bounds")
    grid = options.build_grid(scene.used_vertices(), scene.bounds() if bounds is None else bounds, grid_opts)
    requested = grid.view.get("requested_depth", grid.depth)
    if requested != grid.depth:
        log.info("depth rounded up from %d to %d slices (a multiple of 32); the grid extends "
                 "past the far bound", requested, grid.depth)
    if grid_opts.get("grid_kind") == "fitted":
        with timings.timed("fit"):
            grid = fit_grid(scene, grid, mode)
        fit = fitted_summary(grid)
        log.info("fitted grid: %d of %d columns empty, mean depth resolution gain %.3gx over the regular grid",
                 fit["empty_columns"], fit["columns"], grid.depth_gain())
    return grid


def _warn_open(scene_path: str, scene: Any) -> None:
    """Solid mode: name the objects that are not watertight."""
    open_objects = [o.name for o in scene.objects if not o.watertight]
    if open_objects:
        shown = ", ".join(open_objects[:5]) + (" ..." if len(open_objects) > 5 else "")
        log.warning("%s: not watertight (%s); solid voxels may be wrong in columns that "
                    "cross an open surface (--robust votes over three axes to fix them)",
                    scene_path, shown)


def _record(scene_path: str, written: Any, mode: str, backend: str, gl_path: str | None, grid: Any, count: int,
            scene: Any, report: Any, streamed: Any, timings: Timings, total: float) -> dict[str, Any]:
    """One scene's entry of ``--json``."""
    from ..grid import fitted_summary

    voxels = grid.width * grid.height * grid.depth
    return {
        "input": scene_path,
        "output": str(written),
        "mode": mode,
        "backend": backend,
        "gl_path": gl_path,
        "width": grid.width,
        "height": grid.height,
        "slices": grid.depth,
        "voxel_size": grid.voxel_size.tolist() if grid.is_affine else None,
        "view": grid.view,
        "voxels_set": count,
        "fraction": count / voxels,
        "triangles": scene.triangle_count,
        "objects": len(scene.objects),
        "robust": report.to_dict() if report else None,
        "grid": "fitted" if grid.is_fitted else "regular",
        "fitted": fitted_summary(grid),
        "streamed": {"bands": streamed.bands, "band_rows": streamed.band_rows} if streamed else None,
        "peak_rss_mib": round(peak_rss_mib(), 1),
        "seconds": {k: round(v, 6) for k, v in timings.stages.items()} | {"total": round(total, 6)},
    }
