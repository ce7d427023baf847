"""The time options (``--time``, ``--frames``, ``--fps``, ``--animation``) and the animated run of
``voxelize``: shared by the commands that take an animated glTF (voxelize, shadow, view)."""
from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any, Callable, TypeVar

import click

from ..errors import OptionError

log = logging.getLogger("slicemap")
F = TypeVar("F", bound=Callable[..., Any])


def time_options(f: F) -> F:
    """--time, --frames, --fps, --animation."""
    f = click.option("--animation", default=None, metavar="NAME|INDEX",
                     help="Which glTF animation --time/--frames play (default: the first; info SCENE lists them).")(f)
    f = click.option("--fps", type=float, default=24.0, show_default=True, callback=_positive,
                     help="Frames per second for frame numbers in --frames ('...f').")(f)
    f = click.option("--frames", "frames_spec", default=None, metavar="START:END:STEP",
                     help="A sequence: times from START to END (inclusive) every STEP seconds, or frame numbers "
                          "with 'f' on any part (0:47:1f at --fps); parts left out are the clip's start, end and one frame. "
                          "-o names a pattern with {frame} (walk_{frame:04d}.exr); a manifest walk.json lists them.")(f)
    f = click.option("--time", "at_time", type=float, default=None, metavar="SECONDS",
                     help="Pose an animated glTF at this time (clamped into the clip, with a warning).")(f)
    return f


def _positive(ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    if value is not None and not value > 0:
        raise click.BadParameter("must be > 0")
    return value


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
