"""What the foreign-format modules share: the conversion options and the function types.

A foreign format is a pair of functions, each module listing its own in small dicts (trimesh's
exchange/ style):

    writers = {"binvox": encode}    # encode(slicemap, where, options) -> bytes
    readers = {"binvox": decode}    # decode(data, where, options) -> Slicemap

Writers return the whole file as bytes, so that ``exchange.write`` can put it in place
atomically or send it to stdout, and so that a failure never leaves half a file.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Optional

from ..errors import FormatError
from ..grid import AXIS_FRAMES
from ..slicemap import Slicemap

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
    """

    resample: bool = False
    voxel_size: Optional[float] = None
    mesh: Optional[str] = None
    split: bool = True
    axis: str = "z"
    vdb: str = "fog"
    band: float = 3.0
    distance: Optional[Any] = field(default=None, compare=False, repr=False)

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
