"""What the refraction camera sees besides the object: the default framing of an object's box,
and the backdrop plane behind it (a checkerboard or an image)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ...errors import SlicemapError
from ..camera import Camera
from ..defaults import REFRACT_FOV as DEFAULT_FOV

#: Default view: a little narrower than the other renderers' (``DEFAULT_FOV``, from
#: ``effects.defaults``) and from lower in front, framing the object's box itself
#: (``Camera.framing_box``) rather than its bounding sphere.
DEFAULT_VIEW_DIRECTION = (0.35, 0.3, 1.0)
#: How much wider than the object's box the default view is.
FRAMING_MARGIN = 1.1


def default_camera(
    bounds: np.ndarray,
    width: int = 800,
    height: int = 600,
    fov: float = DEFAULT_FOV,
    direction: Sequence[float] = DEFAULT_VIEW_DIRECTION,
    up: Sequence[float] = (0.0, 1.0, 0.0),
    margin: float = FRAMING_MARGIN,
) -> Camera:
    """A camera looking at the centre of ``bounds`` (2, 3) from ``direction`` (from the object
    towards the eye), just far enough that the box's corners fit with ``margin`` to spare."""
    return Camera.framing_box(bounds, width, height, fov=fov, direction=direction, up=up, margin=margin)


# -- backdrop -------------------------------------------------------------------------------------


@dataclass
class Backdrop:
    """The plane behind the object, facing the camera.

    A ray (o, d) with ``dot(d, forward) > 0`` meets the plane through ``center`` with normal
    ``forward`` at h; ``(s, t) = (dot(h - center, right), dot(h - center, up)) / half_height``.
    The camera's own view of the plane spans s in [-aspect, aspect], t in [-1, 1]. Checker:
    square ``floor(s * checks / 2) + floor(t * checks / 2)`` even -> ``light``, odd -> ``dark``.
    Image (H, W, 3) float in [0, 1], row 0 at the top: sampled bilinearly (clamped at the edges)
    at u = (s / aspect + 1) / 2 from the left, v = (t + 1) / 2 from the bottom. Rays that never
    reach the plane get ``sky``.
    """

    center: np.ndarray
    half_height: float
    checks: float = 8.0
    light: tuple[float, float, float] = (0.92, 0.90, 0.84)
    dark: tuple[float, float, float] = (0.16, 0.30, 0.42)
    sky: tuple[float, float, float] = (0.5, 0.5, 0.5)
    image: np.ndarray | None = None

    @classmethod
    def behind(cls, camera: Camera, bounds: np.ndarray, distance: float = 1.5, **kwargs: Any) -> "Backdrop":
        """The plane ``distance`` bounding-sphere radii behind the centre of ``bounds`` (2, 3)
        along the view axis, sized so the camera's view of it is exactly covered."""
        box = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        centre = box.mean(axis=0)
        radius = float(np.linalg.norm(box[1] - box[0])) / 2
        _, _, forward = camera.frame()
        along = float(np.dot(centre - np.asarray(camera.eye), forward)) + distance * radius
        center = np.asarray(camera.eye) + along * forward
        return cls(center=center, half_height=along * camera.tan_half_fov, **kwargs)


def load_background(path: str | Path) -> np.ndarray:
    """An image file -> (H, W, 3) float32 in [0, 1], row 0 at the top (Pillow)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            rgb = np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0
    except FileNotFoundError:
        raise SlicemapError(f"{path}: background image not found") from None
    except (UnidentifiedImageError, OSError) as exc:
        raise SlicemapError(f"{path}: cannot read the background image ({exc})") from None
    return rgb
