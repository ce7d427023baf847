"""Pictures of a sequence: one numbered PNG per frame and one animated picture (APNG or GIF).

``view_sequence(manifest, output, ...)`` draws each frame's slicemap with ``run_view`` on one
camera (the first frame's framing, or the given one, so the frames line up), writes them to
``STEM_{frame:04d}.png`` beside ``output`` and the animation to ``output`` itself.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ...formats.manifest import read_manifest
from ...io.png import write_animation


def frame_pictures(output: str, frames: list[int]) -> list[str]:
    """walk.png -> walk_0000.png ... (always PNG)."""
    path = Path(output)
    return [str(path.with_name(f"{path.stem}_{n:04d}.png")) for n in frames]


def sequence_fps(times: list[float], fps: float) -> float:
    """The animated picture's rate: the frames' own spacing in time (``fps`` for one frame, or
    frames all at one time)."""
    if len(times) > 1 and times[-1] > times[0]:
        return (len(times) - 1) / (times[-1] - times[0])
    return fps


def view_sequence(manifest: str, output: str, *, eye: Any = None, look_at: Any = None, **view: Any) -> dict[str, Any]:
    from ..view import run_view

    seq = read_manifest(manifest)
    if not seq.frames:
        from ...errors import FormatError

        raise FormatError(f"{manifest}: the manifest lists no frames yet")
    names = frame_pictures(output, [f["frame"] for f in seq.frames])
    images, camera = [], None
    for frame, name in zip(seq.frames, names):
        run = run_view(str(seq.frame_path(frame)), name, is_scene=False, eye=eye, look_at=look_at, **view)
        if camera is None and run.camera is not None and eye is None and look_at is None:
            camera = run.camera  # the first frame's framing holds for the rest
            eye, look_at = camera.eye.tolist(), camera.look_at.tolist()
        images.append(run.image)
    fps = sequence_fps([f["time"] for f in seq.frames], float(seq.doc.get("fps") or 24.0))
    write_animation(output, images, fps)
    return {"input": manifest, "output": output, "frames": names, "fps": fps}
