"""What culling and clamping found: per caster (``CasterResult``, its ``Piece``s) and for the
whole scene (``CullResult``), as ``clamp.cull_casters`` returns it."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..light import Light
from .receivers import ReceiverMap
from .volumes import Chain, Volume

#: Culling rules, as the report names them.
RULES = {
    "a": "no receiver behind the caster within its light-space footprint",
    "b": "entirely in the shadow of other casters",
    "c": "clamped volume outside the camera's view frustum",
}


@dataclass(eq=False)
class Piece:
    """One clamped part of a caster's volume: a footprint tile and its receiver intervals."""

    columns: tuple[int, int, int, int]  # i0, j0, i1, j1 (columns i0 <= i < i1, j0 <= j < j1)
    intervals: list[tuple[float, float]]  # light depth s
    tiles: int = 1  # footprint tiles merged into this piece (they share its intervals)


@dataclass(eq=False)
class CasterResult:
    """What happened to one caster."""

    name: str
    object_id: int
    kind: str
    faces: int
    chain: Chain
    full: Volume
    clamped: Volume = field(default_factory=Volume.empty)
    status: str = "kept"
    rule: str | None = None
    s_near: float = float("inf")
    footprint: int = 0
    complete: bool = False
    pieces: list[Piece] = field(default_factory=list)
    fill_before: int | None = None
    fill_after: int | None = None
    uvs: np.ndarray | None = None  # (M, 3, 3) chain triangles in light space
    edge_uvs: np.ndarray | None = None  # (E, 2, 3) boundary edges in light space
    point_uvs: np.ndarray | None = None  # (U, 3) the chain's points in light space
    columns: np.ndarray | None = None  # flat footprint columns (sorted)

    @property
    def kept(self) -> bool:
        return self.status == "kept"


@dataclass(eq=False)
class CullResult:
    """Every caster's volumes and verdict, with what they were computed from."""

    light: Light
    receiver_map: ReceiverMap
    casters: list[CasterResult]
    receivers: list[str]
    camera: Camera | None
    tiles: int
    max_intervals: int
    seconds: dict[str, float] = field(default_factory=dict)

    def full_volumes(self) -> list[Volume]:
        return [c.full for c in self.casters]

    def clamped_volumes(self) -> list[Volume]:
        return [c.clamped if c.kept else Volume.empty() for c in self.casters]

    def culled_by(self) -> dict[str, int]:
        counts = {rule: 0 for rule in RULES}
        for c in self.casters:
            if c.rule:
                counts[c.rule] += 1
        return counts
