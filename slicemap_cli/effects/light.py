"""The one light type of the effects: directional, spot or point.

``slicemap shadow`` lights a scene with a directional light or a spot (a square frustum from a
point: ``Light.spot``); ``slicemap cull`` builds shadow volumes for a directional light or a
point light (light in every direction from a point: ``Light.point``). Each effect says which
kinds it takes (``Light.require``); what they share is here: the vectors towards the light,
where a point extrudes to at infinity away from it, whether a slicemap's grid looks from it,
and its description and metadata (stored in the files the effects write, so their keys and
values are part of the file formats).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..errors import SlicemapError
from ..grid import Grid
from .camera import vector3

LIGHT_KINDS = ("directional", "spot", "point")

#: Widest spot a perspective light grid can fit; a light inside the scene needs --light-fov.
MAX_SPOT_FOV = 170.0


def _unknown_kind(kind: str, known: Sequence[str]) -> SlicemapError:
    return SlicemapError(f"unknown light kind {kind!r} (known: {', '.join(known)})")


@dataclass(frozen=True, eq=False)
class Light:
    """A directional light, a spot light at a point, or a point light.

    Attributes
    ----------
    direction : (3,) float64 or None
        Unit vector: the direction a directional light travels; a spot light's axis (from
        ``position`` towards ``target``). None for a point light.
    kind : {'directional', 'spot', 'point'}
    position : (3,) float64 or None
        Spot and point lights: where the light is.
    target : (3,) float64 or None
        Spot lights: the point its axis goes through.
    fov : float or None
        Spot lights: the full angle of its square frustum, degrees. Outside it no light arrives.

    ``Light(direction)`` is a directional light; build the others with ``Light.spot`` and
    ``Light.point``.
    """

    direction: np.ndarray | None
    kind: str = "directional"
    position: np.ndarray | None = None
    target: np.ndarray | None = None
    fov: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in LIGHT_KINDS:
            raise _unknown_kind(self.kind, LIGHT_KINDS)
        if self.kind == "point":
            if self.position is None:
                raise SlicemapError("a point light needs a position")
            object.__setattr__(self, "direction", None)
            object.__setattr__(self, "position", vector3(self.position, "light position"))
            return
        vector = vector3(self.direction, "light direction")
        length = float(np.linalg.norm(vector))
        if not length > 0:
            raise SlicemapError(f"light direction must not be zero: {vector.tolist()}")
        object.__setattr__(self, "direction", vector / length)
        if self.kind == "spot":
            if self.position is None or self.target is None or self.fov is None:
                raise SlicemapError("a spot light needs a position, a target and a field of view")
            object.__setattr__(self, "position", vector3(self.position, "light position"))
            object.__setattr__(self, "target", vector3(self.target, "light target"))
            if not 0.0 < float(self.fov) <= MAX_SPOT_FOV:
                raise SlicemapError(f"light field of view must be in 0..{MAX_SPOT_FOV:g} degrees, got {self.fov:.4g}")
            object.__setattr__(self, "fov", float(self.fov))

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def directional(cls, direction: Sequence[float]) -> "Light":
        """A directional light travelling along ``direction`` (any length but zero)."""
        vector = vector3(np.asarray(direction, dtype=np.float64), "light direction")
        if not float(np.linalg.norm(vector)) > 0:
            # the wording slicemap cull has always used (Light() itself names the vector)
            raise SlicemapError("light direction must not be the zero vector")
        return cls(vector)

    @classmethod
    def point(cls, position: Sequence[float]) -> "Light":
        """A point light at ``position``: light in every direction."""
        return cls(None, "point", np.asarray(position, dtype=np.float64))

    @classmethod
    def spot(
        cls,
        position: Sequence[float],
        target: Sequence[float] | None = None,
        fov: float | None = None,
        points: np.ndarray | None = None,
    ) -> "Light":
        """A spot light at ``position``.

        ``target`` defaults to the centre of the bounding box of ``points`` (N, 3); ``fov`` to the
        narrowest square frustum around the axis that holds every point, plus 2% (a light inside
        the points' box cannot hold them all: give ``target`` and ``fov``).
        """
        eye = vector3(position, "light position")
        pts = None if points is None else np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if target is None:
            if pts is None or len(pts) == 0:
                raise SlicemapError("a spot light needs a target, or points to aim at")
            target = (pts.min(axis=0) + pts.max(axis=0)) / 2
        aim = vector3(target, "light target")
        axis = aim - eye
        if not np.linalg.norm(axis) > 0:
            raise SlicemapError("light position and target are the same point")
        axis = axis / np.linalg.norm(axis)
        if fov is None:
            if pts is None or len(pts) == 0:
                raise SlicemapError("a spot light needs a field of view, or points to fit it to")
            # The frustum is square: the half-angle must cover the largest |x|/z and |y|/z of
            # the points in the light's frame (any frame about the axis; take a generous one).
            rel = pts - eye
            depth = rel @ axis
            if np.any(depth <= 0):
                raise SlicemapError(
                    "the light is inside or in front of part of the scene, which no single spot "
                    "frustum can hold; give --light-target and --light-fov")
            lateral = np.linalg.norm(rel - depth[:, None] * axis, axis=1)
            fov = 2 * math.degrees(math.atan(float(np.max(lateral / depth)) * 1.02))
            if fov > MAX_SPOT_FOV:
                raise SlicemapError(
                    f"the scene spans {fov:.0f} degrees seen from the light (more than "
                    f"{MAX_SPOT_FOV:g}); move the light out or give --light-target and --light-fov")
        return cls(axis, "spot", eye, aim, float(fov))

    @classmethod
    def from_punctual(cls, light: Any, points: np.ndarray | None = None) -> "Light":
        """A glTF punctual light (``scene.lights.PunctualLight``) as a Light: directional as it
        is; a spot along its axis with the square frustum round its outer cone (fov = 2 x
        outerConeAngle); a point light as a spot at its position aimed at ``points`` and opened
        to hold them (the only light that reaches the scene)."""
        if light.kind == "directional":
            return cls(light.direction)
        if light.kind == "spot":
            fov = min(2 * math.degrees(light.outer_cone), MAX_SPOT_FOV)
            return cls.spot(light.position, light.position + light.direction, fov)
        return cls.spot(light.position, None, None, points=points)

    @classmethod
    def from_metadata(cls, meta: dict[str, Any], kinds: Sequence[str] = LIGHT_KINDS) -> "Light":
        """The light ``to_metadata`` describes; a kind outside ``kinds`` (what the reading effect
        takes) is refused as unknown."""
        try:
            kind = str(meta.get("kind", "directional"))
            if kind == "spot" and kind in kinds:
                return cls.spot(meta["position"], meta["target"], float(meta["fov"]))
            if kind == "point" and kind in kinds:
                return cls.point(meta["position"])
            direction = np.asarray(meta["direction"], dtype=np.float64)
            if kind not in kinds:
                raise _unknown_kind(kind, kinds)
            return cls(direction, kind)
        except (KeyError, TypeError, ValueError) as exc:
            raise SlicemapError(f"light metadata is incomplete or malformed ({exc})") from None

    @classmethod
    def from_grid(cls, grid: Grid) -> "Light":
        """The light a slicemap's grid sees from: directional along an orthographic grid's w
        axis (slice 0 nearest the light), or a spot at a perspective grid's eye."""
        if grid.is_affine:
            return cls(grid.grid_to_world[:3, 2].copy())
        view = grid.view
        try:
            return cls.spot(view["eye"], view["target"], float(view["fov"]))
        except (KeyError, TypeError, ValueError):
            raise SlicemapError("a perspective slicemap without its eye, target and fov cannot light a scene") from None

    def require(self, kinds: Sequence[str], what: str) -> None:
        """Refuse a light of a kind ``what`` (an effect) does not take."""
        if self.kind not in kinds:
            raise SlicemapError(f"{what} takes a {' or '.join(kinds)} light, not a {self.kind} light")

    # -- geometry ----------------------------------------------------------------------------

    @property
    def to_light(self) -> np.ndarray:
        """(3,) unit vector from a receiver towards a directional light (for a spot light: the
        reverse of its axis; see ``to_light_at``)."""
        assert self.direction is not None
        return -self.direction

    def toward(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) vectors from ``points`` (N, 3) towards the light: unit for a directional light,
        to the light's position (not normalized) for the others."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.kind == "directional":
            assert self.direction is not None
            return np.broadcast_to(-self.direction, points.shape).copy()
        assert self.position is not None
        return self.position - points

    def to_light_at(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit vectors from each world point towards the light."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.kind == "directional":
            assert self.direction is not None
            return np.tile(-self.direction, (len(pts), 1))
        assert self.position is not None
        toward = self.position - pts
        return toward / np.linalg.norm(toward, axis=1, keepdims=True)

    def at_infinity(self, points: np.ndarray) -> np.ndarray:
        """(N, 4) homogeneous points at infinity that ``points`` (N, 3) extrude to, away from the light."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if self.kind == "directional":
            direction = np.broadcast_to(self.direction, points.shape)
        else:
            direction = points - self.position
        return np.concatenate([direction, np.zeros((len(points), 1))], axis=1)

    def matches(self, grid: Grid) -> bool:
        """True when ``grid`` looks from this light (the check for a slicemap read from a file):
        orthographic along a directional light, or perspective from the others' position."""
        if self.kind == "directional":
            if not grid.is_affine:
                return False
            axis = grid.grid_to_world[:3, 2]
            return bool(np.dot(axis / np.linalg.norm(axis), self.direction) > 1 - 1e-9)
        assert self.position is not None
        eye = grid.view.get("eye")
        return (not grid.is_affine and eye is not None
                and np.allclose(eye, self.position, rtol=0, atol=1e-9 * max(1.0, float(np.abs(self.position).max()))))

    # -- words -------------------------------------------------------------------------------

    def describe(self) -> str:
        if self.kind == "directional":
            assert self.direction is not None
            return "directional light along (" + ", ".join(f"{x:.3g}" for x in self.direction) + ")"
        assert self.position is not None
        where = ", ".join(f"{x:.3g}" for x in self.position)
        if self.kind == "point":
            return f"point light at ({where})"
        return f"spot light at ({where}), {self.fov:.3g} degrees"

    def to_metadata(self) -> dict[str, Any]:
        """{'kind', 'direction'} (directional), + 'position', 'target', 'fov' (spot);
        {'kind', 'position'} (point)."""
        if self.kind == "point":
            assert self.position is not None
            return {"kind": self.kind, "position": [float(x) for x in self.position]}
        assert self.direction is not None
        meta: dict[str, Any] = {"kind": self.kind, "direction": [float(x) for x in self.direction]}
        if self.kind == "spot":
            assert self.position is not None and self.target is not None
            meta.update(position=[float(x) for x in self.position], target=[float(x) for x in self.target],
                        fov=self.fov)
        return meta
