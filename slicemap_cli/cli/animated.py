"""The time options (``--time``, ``--frames``, ``--fps``, ``--animation``) and the animated run of
``voxelize``: shared by the commands that take an animated glTF (voxelize, shadow, view)."""
from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import click

from ..errors import OptionError
from .options import time_options  # noqa: F401  (the options live in options.py)

log = logging.getLogger("slicemap")


def animated(opts: dict[str, Any]) -> bool:
    """True when any time option was given."""
    return opts.get("at_time") is not None or opts.get("frames_spec") is not None or opts.get("animation") is not None


def frame_times(at_time: float | None, spec: str | None, fps: float, clip: tuple[float, float]) -> list[Any]:
    """[(frame number, seconds)] from --time or --frames (see ``time_options``)."""
    from ..effects.sequence import FrameTime

    if at_time is not None and spec is not None:
        raise click.UsageError("use either --time (one pose) or --frames (a sequence)")
    if spec is None:
        t = clip[0] if at_time is None else at_time
        return [FrameTime(int(round(t * fps)), float(t))]
    parts = spec.split(":")
    if len(parts) not in (2, 3):
        raise click.UsageError(f"--frames {spec!r}: expected START:END[:STEP]")
    # an 'f' on any part makes every part a frame number (0:47:1f, 0f:47f:1f alike)
    in_frames = any(p.strip().lower().endswith("f") for p in parts)
    try:
        values = [float(p.strip().rstrip("fF")) if p.strip() else None for p in parts] + [None] * (3 - len(parts))
    except ValueError:
        raise click.UsageError(f"--frames {spec!r}: START, END and STEP must be numbers") from None
    scale = 1.0 / fps if in_frames else 1.0
    start = clip[0] if values[0] is None else values[0] * scale
    end = clip[1] if values[1] is None else values[1] * scale
    step = 1.0 / fps if values[2] is None else values[2] * scale
    if step <= 0:
        raise click.UsageError(f"--frames {spec!r}: STEP must be > 0")
    if end < start:
        raise click.UsageError(f"--frames {spec!r}: END is before START")
    count = math.floor((end - start) / step + 1e-9) + 1
    if count > 100000:
        raise click.UsageError(f"--frames {spec!r}: {count} frames is too many")
    out = []
    for k in range(count):
        t = start + k * step
        number = int(round(t * fps)) if in_frames else k
        out.append(FrameTime(number, float(t)))
    return out


def output_pattern(output: str | None, scene: str, fmt: str | None, count: int) -> str:
    """-o for an animated run: a pattern with {frame} for several frames (default STEM_{frame:04d}.exr)."""
    ext = "." + (fmt or "exr").lower().lstrip(".")
    if output is None:
        return f"{Path(scene).stem}_{{frame:04d}}{ext}" if count > 1 else f"{Path(scene).stem}{ext}"
    if count > 1 and "{frame" not in output:
        raise OptionError(f"-o {output}: --frames writes one file per frame; name a pattern with {{frame}}, "
                          f"e.g. {Path(output).stem}_{{frame:04d}}{Path(output).suffix or ext}")
    try:
        output.format(frame=0)
    except (KeyError, IndexError, ValueError) as exc:
        raise OptionError(f"-o {output}: not a pattern with only {{frame}} in it ({exc})") from None
    return output


def prepare(scene_path: str, opts: dict[str, Any], allow_external: bool) -> tuple[Any, int, list[Any]]:
    """(rig, animation index, frame times clamped into the clip) for a command's time options."""
    from ..effects.sequence import clamp_times
    from ..scene.rig import load_rig

    rig = load_rig(scene_path, allow_external_uris=allow_external)
    for warning in rig.warnings:
        log.warning("%s: %s", scene_path, warning)
    index = rig.animation(opts.get("animation"))
    anim = rig.animations[index]
    frames = frame_times(opts.get("at_time"), opts.get("frames_spec"), opts.get("fps") or 24.0, (anim.start, anim.end))
    return rig, index, clamp_times(rig, index, frames)


#: run_shadow's options among shadow's parameters (the rest are the CLI's own).
_SHADOW_ARGS = ("light_dir", "light_pos", "light_target", "light_fov", "light_resolution", "slices", "light_fit",
                "opacity", "opacity_for", "bias", "receiver_plane", "ambient", "eye", "look_at", "up", "fov", "size",
                "maps_path", "slicemap_path", "save_path", "samples")
_REFRACT_ARGS = ("slicemap_path", "resolution", "grid_kind", "backend", "patterns", "ior", "absorb", "eye", "look_at",
                 "up", "fov", "size", "background", "checks", "thickness_path", "smoothing", "layers", "fresnel",
                 "fmt", "samples")
#: Files a run writes beside its picture: one pose only (a sequence would need a pattern for each).
_ONE_POSE = {"slicemap_path": "--slicemap", "save_path": "--save-slicemap", "maps_path": "--maps",
             "thickness_path": "--thickness"}


def _picture_sequence_checks(ctx: click.Context, output: str, sequence: bool) -> None:
    from .options import picture_output

    picture_output(output, sequence)
    if not sequence:
        return
    for name, flag in _ONE_POSE.items():
        if ctx.params.get(name) is not None:
            raise click.UsageError(f"{flag} goes with one pose (--time), not with --frames")


def run_shadow_frames(ctx: click.Context, scene_path: str, output: str, time_opts: dict[str, Any],
                      as_json: bool) -> None:
    """``shadow`` with --time/--frames: the posed scene rendered as a static one (one pose), or
    every frame on one light grid and camera, numbered PNGs + the animated -o (a sequence)."""
    from ..effects import shadow as effect
    from ..effects.sequence.effects import names_written, scene_light, shadow_frames
    from . import options

    sequence = time_opts.get("frames_spec") is not None
    _picture_sequence_checks(ctx, output, sequence)
    light_fit = ctx.params["light_fit"]
    if sequence and ctx.get_parameter_source("light_fit") == click.core.ParameterSource.COMMANDLINE \
            and light_fit != "scene":
        raise click.UsageError("--frames uses one light grid over every frame's box: --light-fit scene only")
    rig, index, frames = prepare(scene_path, time_opts, False)
    options.no_overwrite({"SCENE": scene_path}, {"-o": names_written(output, frames, sequence)})
    args = {k: ctx.params[k] for k in _SHADOW_ARGS}
    from_scene = ctx.params.get("light_from_scene", False)
    if not sequence:
        pose = rig.pose(frames[0].time, index)
        scene = rig.scene_at(pose)
        scene.warnings = []  # said when the rig was loaded
        light = scene_light(rig, pose, scene.used_vertices()) if from_scene else None
        run = effect.run_shadow(scene_path, output, scene=scene, light=light,
                                stages=options.StageTimer("shadow", 4 + (args["samples"] > 1)), **args)
        log.info("%s at %g s -> %s", scene_path, frames[0].time, output)
        if as_json:
            options.emit_json(dict(effect.report(run), time=frames[0].time))
        return
    for name in ("maps_path", "slicemap_path", "save_path"):
        args.pop(name)
    with options.progress_bar(f"shadows of {len(frames)} frames") as progress:
        result = shadow_frames(rig, index, frames, output, sequence=True, fps=time_opts.get("fps") or 24.0,
                               light_from_scene=from_scene, progress=progress, **args)
    log.info("%s -> %s (%d frames at %.3g fps) and %s ...", scene_path, output, len(frames), result.fps,
             result.frames[0]["file"])
    if as_json:
        options.emit_json(result.report(effect.report))


def run_refract_frames(ctx: click.Context, scene_path: str, output: str, time_opts: dict[str, Any],
                       as_json: bool) -> None:
    """``refract`` with --time/--frames: rigid motion, one grid, camera and backdrop for every
    frame (the union of their bounds); numbered PNGs + the animated -o for a sequence."""
    from ..effects import refract as rf
    from ..effects.sequence.effects import names_written, refract_frames
    from . import options

    sequence = time_opts.get("frames_spec") is not None
    _picture_sequence_checks(ctx, output, sequence)
    if ctx.params.get("slicemap_path") is not None:
        raise click.UsageError("--time/--frames voxelize each frame's pose: not with --slicemap")
    rig, index, frames = prepare(scene_path, time_opts, False)
    options.no_overwrite({"SCENE": scene_path}, {"-o": names_written(output, frames, sequence),
                                                 "--thickness": ctx.params.get("thickness_path")})
    args = {k: ctx.params[k] for k in _REFRACT_ARGS}
    with options.progress_bar(f"refraction of {len(frames)} frames", enabled=sequence) as progress:
        result = refract_frames(rig, index, frames, output, sequence=sequence, fps=time_opts.get("fps") or 24.0,
                                progress=progress, **args)
    log.info("%s -> %s (%d frame%s)", scene_path, output, len(frames), "s" if len(frames) > 1 else "")
    if as_json:
        options.emit_json(result.report(rf.report))
