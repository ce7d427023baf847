"""Pictures, written atomically: ``write_picture``, the one picture writer of the effects and
the CLI, and ``write_png`` for a PNG whatever the name.

The name's extension decides the format (``PICTURE_SUFFIXES``: .png, .jpg, .jpeg); ``-`` writes
a PNG to stdout (never to a terminal, see ``registry.check_stdout``). A sequence's animated
picture (``write_animation``) is an APNG (.png) or a GIF (.gif, ``ANIMATION_SUFFIXES``);
``picture_output_problem`` is the one rule for both kinds of -o name.

Pillow is imported when a picture is written, not with the package (start-up time).
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from .atomic import write_atomically
from .registry import fail, is_stdio, write_stdout

if TYPE_CHECKING:
    import numpy as np

#: Picture extension -> Pillow format and save options (JPEG at quality 95, no chroma
#: subsampling: the pictures have hard edges).
PICTURE_SUFFIXES = {
    ".png": ("PNG", {}),
    ".jpg": ("JPEG", {"quality": 95, "subsampling": 0}),
    ".jpeg": ("JPEG", {"quality": 95, "subsampling": 0}),
}

#: Animated picture extension -> Pillow format (the animated picture of a sequence).
ANIMATION_SUFFIXES = {".png": "PNG", ".gif": "GIF"}


def picture_output_problem(path: str | os.PathLike[str], sequence: bool) -> str | None:
    """Why ``path`` cannot be the picture output (one line), or None: a sequence's animated
    picture is .png (APNG) or .gif and a file; one picture is .png, .jpg, .jpeg or '-'."""
    suffix = "" if is_stdio(path) else Path(path).suffix.lower()
    if sequence:
        if suffix in ANIMATION_SUFFIXES:
            return None
        return (f"-o {path}: a sequence's animated picture is .png (APNG) or .gif "
                f"(the frames are numbered PNGs beside it)")
    if is_stdio(path) or suffix in PICTURE_SUFFIXES:
        return None
    if suffix in ANIMATION_SUFFIXES:
        return f"-o {path}: .gif is for sequences (--frames, a manifest); one picture is .png, .jpg or .jpeg"
    shown = f"'{suffix}'" if suffix else "(no extension)"
    return f"-o {path}: unknown picture format {shown}: pictures are {', '.join(PICTURE_SUFFIXES)}, or '-' for PNG on stdout"


def picture_format(path: str | os.PathLike[str]) -> str:
    """'PNG' or 'JPEG' for ``path`` ('-': PNG); a ``FormatError`` naming what is supported."""
    if is_stdio(path):
        return "PNG"
    suffix = Path(path).suffix.lower()
    if suffix not in PICTURE_SUFFIXES:
        shown = f"'{suffix}'" if suffix else "(no extension)"
        raise fail(path, f"unknown picture format {shown}: pictures are "
                         f"{', '.join(PICTURE_SUFFIXES)}, or '-' for PNG on stdout")
    return PICTURE_SUFFIXES[suffix][0]


def write_picture(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image as the picture ``path``'s extension names (PNG or
    JPEG), atomically; ``-`` writes a PNG to stdout. Returns the path."""
    import numpy as np  # here, not at import: io sits under commands that must start fast
    from PIL import Image

    if image.dtype != np.uint8:
        raise TypeError(f"write_picture needs a uint8 image, got {image.dtype}")
    name = picture_format(path)
    options = {} if is_stdio(path) else PICTURE_SUFFIXES[Path(path).suffix.lower()][1]
    picture = Image.fromarray(np.ascontiguousarray(image), mode="RGB")
    if is_stdio(path):
        import io

        buffer = io.BytesIO()
        picture.save(buffer, format=name)
        return write_stdout(buffer.getvalue())
    return write_atomically(Path(path), lambda fp: picture.save(fp, format=name, **options))


def write_png(path: str | os.PathLike[str], image: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 RGB image (row 0 at the top) as an 8-bit PNG, atomically.

    Float pictures are converted by their owner first (``RefractResult.to_uint8``): a
    ``TypeError`` here for any other dtype, rather than a silent cast.
    """
    import numpy as np  # here, not at import: io sits under commands that must start fast
    from PIL import Image

    if image.dtype != np.uint8:
        raise TypeError(f"write_png needs a uint8 image, got {image.dtype}")
    picture = Image.fromarray(np.ascontiguousarray(image), mode="RGB")
    return write_atomically(Path(path), lambda fp: picture.save(fp, format="PNG"))


def write_animation(path: str | os.PathLike[str], images: list, fps: float) -> Path:
    """Write (H, W, 3) uint8 frames as one animated picture, atomically: APNG for .png, GIF for
    .gif (Pillow), looping, 1/fps seconds a frame."""
    from PIL import Image

    target = Path(path)
    name = ANIMATION_SUFFIXES.get(target.suffix.lower(), "PNG")
    pictures = [Image.fromarray(image, mode="RGB") for image in images]
    duration = max(1, int(round(1000.0 / fps)))
    return write_atomically(target, lambda fp: pictures[0].save(
        fp, format=name, save_all=True, append_images=pictures[1:], duration=duration, loop=0))
