"""The pinhole camera the renderers share (shadow, cull, view, refract): OpenGL conventions,
looking down -z of its frame with +y up, framed on a scene by default."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import SlicemapError

#: From the target towards the eye: above, in front and a little to the right.
DEFAULT_VIEW_DIRECTION = (0.45, 0.55, 1.0)


def vector3(value: Any, what: str) -> np.ndarray:
    """(3,) float64 from three finite numbers; a SlicemapError naming ``what`` otherwise."""
    try:
        vector = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise SlicemapError(f"{what} must be three numbers, got {value!r}") from None
    if vector.shape != (3,) or not np.all(np.isfinite(vector)):
        raise SlicemapError(f"{what} must be three finite numbers, got {np.asarray(value).tolist()}")
    return vector


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera.

    Attributes
    ----------
    eye, look_at, up : (3,) float64
        World position, the point it looks at, and the up hint.
    fov : float
        Vertical field of view, degrees.
    width, height : int
        Image size in pixels.
    """

    eye: np.ndarray
    look_at: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov: float = 40.0
    width: int = 800
    height: int = 600

    def __post_init__(self) -> None:
        for name in ("eye", "look_at", "up"):
            object.__setattr__(self, name, vector3(getattr(self, name), f"camera {name}"))
        if not 0.0 < float(self.fov) < 180.0:
            raise SlicemapError(f"camera field of view must be between 0 and 180 degrees, got {self.fov}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if int(value) != value or not 1 <= value <= 16384:
                raise SlicemapError(f"image {name} must be an integer in 1..16384, got {value}")
            object.__setattr__(self, name, int(value))
        forward = self.look_at - self.eye
        if not np.linalg.norm(forward) > 0:
            raise SlicemapError("camera eye and look-at point are the same")
        side = np.cross(forward, self.up)
        if np.linalg.norm(side) <= 1e-9 * np.linalg.norm(forward) * max(np.linalg.norm(self.up), 1e-300):
            raise SlicemapError(f"camera up {self.up.tolist()} is parallel to the viewing direction")

    @classmethod
    def framing(
        cls,
        points: np.ndarray,
        width: int = 800,
        height: int = 600,
        fov: float = 40.0,
        direction: Sequence[float] = DEFAULT_VIEW_DIRECTION,
        up: Sequence[float] = (0.0, 1.0, 0.0),
        eye: Sequence[float] | None = None,
        look_at: Sequence[float] | None = None,
    ) -> "Camera":
        """A camera that sees the bounding sphere of ``points`` (N, 3) whole.

        ``look_at`` defaults to the centre of the points' bounding box; ``eye`` to a point along
        ``direction`` (from the target towards the camera) far enough for the sphere around the
        box to fit the narrower of the two fields of view.
        """
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            raise SlicemapError("cannot frame a camera on no points")
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre = (lo + hi) / 2
        radius = max(float(np.linalg.norm(hi - lo)) / 2, 1e-9)
        target = centre if look_at is None else vector3(look_at, "camera look-at")
        if eye is None:
            half_v = math.radians(float(fov)) / 2
            half_h = math.atan(math.tan(half_v) * width / height)
            distance = (float(np.linalg.norm(centre - target)) + radius) / math.sin(min(half_v, half_h))
            unit = vector3(direction, "view direction")
            unit = unit / np.linalg.norm(unit)
            eye_point = target + unit * distance
        else:
            eye_point = vector3(eye, "camera eye")
        return cls(eye_point, target, np.asarray(up, dtype=np.float64), float(fov), width, height)

    @classmethod
    def framing_box(
        cls,
        bounds: np.ndarray,
        width: int = 800,
        height: int = 600,
        fov: float = 40.0,
        direction: Sequence[float] = DEFAULT_VIEW_DIRECTION,
        up: Sequence[float] = (0.0, 1.0, 0.0),
        margin: float = 1.1,
    ) -> "Camera":
        """A camera looking at the centre of the box ``bounds`` (2, 3) from ``direction`` (from
        the box towards the eye), just far enough that the box's eight corners fit the view with
        ``margin`` to spare: a closer fit than ``framing``'s bounding sphere."""
        box = np.asarray(bounds, dtype=np.float64).reshape(2, 3)
        corners = np.array([[box[i, 0], box[j, 1], box[k, 2]] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        return cls.framing_points(corners, width, height, fov=fov, direction=direction, up=up, margin=margin)

    @classmethod
    def framing_points(
        cls,
        points: np.ndarray,
        width: int = 800,
        height: int = 600,
        fov: float = 40.0,
        direction: Sequence[float] = DEFAULT_VIEW_DIRECTION,
        up: Sequence[float] = (0.0, 1.0, 0.0),
        margin: float = 1.1,
    ) -> "Camera":
        """A camera looking at the centre of the box around ``points`` (N, 3) from ``direction``,
        just far enough that every point fits the view with ``margin`` to spare."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            raise SlicemapError("cannot frame a camera on no points")
        box = np.stack([pts.min(axis=0), pts.max(axis=0)])
        centre = box.mean(axis=0)
        towards_eye = vector3(direction, "view direction")
        towards_eye = towards_eye / np.linalg.norm(towards_eye)
        # the camera's axes do not depend on its distance: take them from one at unit distance
        probe = cls(centre + towards_eye, centre, up, fov, width, height)
        right, true_up, forward = probe.frame()
        rel = pts - centre
        tan_v = probe.tan_half_fov
        tan_h = tan_v * probe.aspect
        # a corner at depth (distance + rel.forward) fits when |rel.right| <= tan_h * depth / margin
        need = np.concatenate([
            margin * np.abs(rel @ right) / tan_h - rel @ forward,
            margin * np.abs(rel @ true_up) / tan_v - rel @ forward,
        ])
        radius = float(np.linalg.norm(box[1] - box[0])) / 2
        distance = max(float(need.max()), 1.05 * radius, 1e-9)  # the eye stays outside the object
        return cls(centre + distance * towards_eye, centre, up, fov, width, height)

    @property
    def aspect(self) -> float:
        """Image width over height."""
        return self.width / self.height

    @property
    def tan_half_fov(self) -> float:
        """tan(fov / 2): the top of the view at unit distance along ``forward``."""
        return math.tan(math.radians(self.fov) / 2)

    @property
    def forward(self) -> np.ndarray:
        """(3,) unit viewing direction."""
        f = self.look_at - self.eye
        return f / np.linalg.norm(f)

    def view_matrix(self, origin: np.ndarray | None = None) -> np.ndarray:
        """(4, 4) float64 world -> camera (OpenGL convention: looking down -z, y up).

        With ``origin`` the matrix takes coordinates relative to it (world minus origin).
        """
        f = self.forward
        s = np.cross(f, self.up)
        s /= np.linalg.norm(s)
        u = np.cross(s, f)
        eye = self.eye - (np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64))
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = s, u, -f
        m[:3, 3] = -m[:3, :3] @ eye
        return m

    def projection_matrix(self, near: float, far: float | None = None) -> np.ndarray:
        """(4, 4) float64 OpenGL perspective projection; ``far=None`` puts the far plane at
        infinity (points at infinity land just inside it, so z-fail far caps are never clipped)."""
        t = 1.0 / math.tan(math.radians(self.fov) / 2)
        aspect = self.width / self.height
        m = np.zeros((4, 4))
        m[0, 0], m[1, 1] = t / aspect, t
        if far is None:
            epsilon = 1e-6
            m[2, 2], m[2, 3] = -(1.0 - epsilon), -2.0 * near
        else:
            m[2, 2] = (far + near) / (near - far)
            m[2, 3] = 2 * far * near / (near - far)
        m[3, 2] = -1.0
        return m

    def view_projection(self, near: float, far: float) -> np.ndarray:
        """(4, 4) float64 world -> clip matrix: ``projection_matrix(near, far) @ view_matrix()``."""
        return self.projection_matrix(near, far) @ self.view_matrix()

    def depth_range(self, points: np.ndarray) -> tuple[float, float]:
        """(near, far) planes that hold every point in front of the camera, with a margin."""
        depth = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.eye) @ self.forward
        front = depth[depth > 0]
        if len(front) == 0:
            return 0.01, 1.0
        far = float(front.max()) * 1.01
        # A 24-bit depth buffer resolves far/near up to ~1e5 well; closer than that is clipped.
        near = max(float(front.min()) * 0.99, far * 1e-5)
        return near, far

    def rotation(self) -> np.ndarray:
        """(3, 3) world -> camera rotation: rows side, up, -forward."""
        f = self.forward
        s = np.cross(f, self.up)
        s /= np.linalg.norm(s)
        return np.stack([s, np.cross(s, f), -f])

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward): the camera's orthonormal world axes, (3,) float64 each."""
        side, true_up, _ = self.rotation()
        return side, true_up, self.forward

    def ray_basis(self) -> np.ndarray:
        """(3, 3) rows rx, ry, rz: the ray through NDC (x, y) is x rx + y ry + rz (rz = forward)."""
        rot = self.rotation()
        t = math.tan(math.radians(self.fov) / 2)
        return np.stack([rot[0] * t * self.width / self.height, rot[1] * t, self.forward])

    def pixel_rays(self) -> np.ndarray:
        """(H, W, 3) float64 ray directions through the pixel centres, row 0 at the bottom (GL)."""
        x = (np.arange(self.width) + 0.5) / self.width * 2 - 1
        y = (np.arange(self.height) + 0.5) / self.height * 2 - 1
        rx, ry, rz = self.ray_basis()
        return x[None, :, None] * rx + y[:, None, None] * ry + rz

    def frustum_planes(self, near: float) -> np.ndarray:
        """(5, 4) world planes (n, d), n . x + d >= 0 inside: near, left, right, bottom, top."""
        rx, ry, rz = self.ray_basis()
        planes = [np.r_[self.forward, -self.forward @ (self.eye + self.forward * near)]]
        # each side plane holds the eye and two corner rays; its normal points inwards
        for a, b in ((rz - rx - ry, rz - rx + ry), (rz + rx - ry, rz + rx + ry),
                     (rz - rx - ry, rz + rx - ry), (rz - rx + ry, rz + rx + ry)):
            n = np.cross(a, b)
            n /= np.linalg.norm(n)
            if n @ rz < 0:
                n = -n
            planes.append(np.r_[n, -n @ self.eye])
        return np.array(planes)

    def to_metadata(self) -> dict[str, Any]:
        return {
            "eye": [float(x) for x in self.eye],
            "look_at": [float(x) for x in self.look_at],
            "up": [float(x) for x in self.up],
            "fov": float(self.fov),
            "width": self.width,
            "height": self.height,
        }
