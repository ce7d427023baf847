"""What the foreign-format modules share: the conversion options and the function types.

A foreign format is a pair of functions, each module listing its own in small dicts (trimesh's
exchange/ style):

    writers = {"binvox": encode}    # encode(slicemap, where, options) -> bytes
    readers = {"binvox": decode}    # decode(data, where, options) -> Slicemap

Writers return the whole file as bytes, so that ``exchange.write`` can put it in place
atomically or send it to stdout, and so that a failure never leaves half a file. Long writers
build those bytes in blocks (``blocks``) and report each one to ``Options.progress`` through a
``Meter``; the blocks, joined, are the bytes of one single-shot pass.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Optional

from ..errors import FormatError
from ..grid import AXIS_FRAMES
from ..slicemap import Slicemap
from ..timings import Progress

#: Mesh kinds for ``Options.mesh``.
MESH_KINDS = ("boxes", "marching-cubes")

#: What a .vdb / .nvdb holds (``Options.vdb``).
VDB_KINDS = ("fog", "level-set")


@dataclass(frozen=True)
class Options:
    """How to convert, for the formats that need to be told.

    Attributes
    ----------
    resample : bool
        A grid the target format cannot carry (rotated, perspective or with non-cubic voxels
        for .binvox/.vox) is resampled into an axis-aligned world grid instead of refused.
    voxel_size : float, optional
        Voxel edge of that resampled grid; default: the source grid's smallest voxel edge.
    mesh : str, optional
        'boxes' or 'marching-cubes' for mesh outputs; None: the format's default (.obj/.glb:
        boxes; .ply: voxel centres as points).
    split : bool
        .vox: split grids over 256 voxels per axis into several models (False: refuse).
    axis : str
        View axis ('x', 'y', 'z') of the grid that files without one of ours (.binvox, .vox,
        dense arrays) are read into, and of a resampled grid.
    vdb : str
        .vdb / .nvdb: 'fog' (density 1 in set voxels) or 'level-set' (narrow-band signed distance).
    band : float
        Level set: half-width of the narrow band in voxels.
    distance : sdf.DistanceField, optional
        Level set: the field to write (exact, from the scene); None: the distance transform of
        the slicemap's bits.
    progress : Progress, optional
        ``progress(done, total)``, called by the writers as their work goes (``Meter``): done
        rises to ``total`` (``Meter.TOTAL``), reached when the bytes are made. Not compared.
    report : dict
        What a writer measured, for the caller's record (.vox with colours: ``palette``, the
        quantizer's error, ``colors.palette``). Filled by the writer; not compared.
    """

    resample: bool = False
    voxel_size: Optional[float] = None
    mesh: Optional[str] = None
    split: bool = True
    axis: str = "z"
    vdb: str = "fog"
    band: float = 3.0
    distance: Optional[Any] = field(default=None, compare=False, repr=False)
    progress: Optional[Progress] = field(default=None, compare=False, repr=False)
    report: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.mesh is not None and self.mesh not in MESH_KINDS:
            raise FormatError(f"unknown mesh kind {self.mesh!r} (known: {', '.join(MESH_KINDS)})")
        if self.vdb not in VDB_KINDS:
            raise FormatError(f"unknown vdb kind {self.vdb!r} (known: {', '.join(VDB_KINDS)})")
        if self.axis not in AXIS_FRAMES:
            raise FormatError(f"unknown axis {self.axis!r} (known: x, y, z)")
        if self.voxel_size is not None and not self.voxel_size > 0:
            raise FormatError(f"voxel size must be a positive number, got {self.voxel_size}")


#: encode(slicemap, where, options) -> the whole file's bytes; ``where`` names it in errors.
Encoder = Callable[[Slicemap, str, Options], bytes]

#: decode(data, where, options) -> Slicemap; ``where`` names the file in errors.
Decoder = Callable[[bytes, str, Options], Slicemap]


#: Values (points, vertices, faces, voxels) per block of a writer's work: a few MB of output.
BLOCK = 1 << 20


def blocks(count: int, divide: int = 1) -> Iterator[tuple[int, int]]:
    """(start, stop) of consecutive blocks of at most ``BLOCK // divide`` covering range(count)."""
    size = max(1, BLOCK // divide)  # read at each call, so that tests can shrink it
    for start in range(0, count, size):
        yield start, min(count, start + size)


class Meter:
    """One writer's progress as ``progress(done, TOTAL)``, over phases of given weights.

    ``meter(phase, fraction)`` says that ``fraction`` (0..1) of phase ``phase`` (an index into
    ``weights``) is done; ``meter.done()`` says that all is. Reports only rise, and only when
    they change, so the callback sees a monotonic sequence ending at (TOTAL, TOTAL). Without a
    callback it does nothing.
    """

    TOTAL = 1000

    def __init__(self, progress: Optional[Progress], *weights: float) -> None:
        self.progress = progress
        whole = float(sum(weights)) or 1.0
        self.starts, at = [], 0.0
        for w in weights:
            self.starts.append(at)
            at += w / whole
        self.weights = [w / whole for w in weights]
        self.shown = -1

    def __call__(self, phase: int, fraction: float = 1.0) -> None:
        if self.progress is None:
            return
        fraction = min(1.0, max(0.0, fraction))
        done = int(self.TOTAL * (self.starts[phase] + self.weights[phase] * fraction))
        if done > self.shown:
            self.shown = min(done, self.TOTAL)
            self.progress(self.shown, self.TOTAL)

    def done(self) -> None:
        if self.progress is not None and self.shown < self.TOTAL:
            self.shown = self.TOTAL
            self.progress(self.TOTAL, self.TOTAL)
