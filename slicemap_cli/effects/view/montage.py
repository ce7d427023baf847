"""Montages: slices of a slicemap side by side as a black-on-white grid of labelled tiles, with
numpy and Pillow only (no GL); and the slice lists ``--slices`` names (``parse_slices``)."""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ...errors import SlicemapError
from ...grid import WORD_BITS
from ...slicemap import Slicemap
from .render import occupied_box

#: Montage layout, pixels and 8-bit colours (see ``montage``).
MONTAGE_MARGIN = 8
MONTAGE_GAP = 6
MONTAGE_LABEL = 14
MONTAGE_MIN_BLOCK = 32
MONTAGE_PAGE = (208, 208, 208)
MONTAGE_BORDER = (64, 64, 64)
MONTAGE_SET = (0, 0, 0)
MONTAGE_CLEAR = (255, 255, 255)
MONTAGE_TEXT = (32, 32, 32)

#: Default longest tile side of a montage, pixels, and the most tiles a default montage shows.
MONTAGE_TILE = 128
MONTAGE_DEFAULT_TILES = 64
#: Most tiles any montage may have (a picture of ~1024 tiles of 128 px is ~200 megapixels).
MONTAGE_MAX_TILES = 1024


_RANGE = re.compile(r"^(\d*)\.\.(\d*)(?::(\d+))?$")


def parse_slices(spec: str, depth: int | None = None) -> list[int]:
    """Slice indices from a spec: comma-separated ``K``, ``A..B`` (inclusive), ``A..B:STEP``;
    ``A..`` runs to the last slice, ``..B`` from 0. Order kept, repeats dropped.

    With ``depth`` None only the syntax is checked (open ranges give no indices).

    Raises
    ------
    SlicemapError
        Bad syntax, a step of 0, a descending range, or (with ``depth``) a slice outside
        0..depth-1.
    """
    out: list[int] = []
    items = [item.strip() for item in str(spec).split(",")]
    if not any(items):
        raise SlicemapError(f"no slices in {spec!r} (give e.g. 0,5,9 or 0..63 or 0..255:8)")
    for item in items:
        if item.isdigit():
            first, last, step = int(item), int(item), 1
        else:
            match = _RANGE.match(item)
            if match is None:
                raise SlicemapError(f"cannot read slices {item!r} (give K, A..B or A..B:STEP, comma-separated)")
            step = int(match.group(3) or 1)
            if step < 1:
                raise SlicemapError(f"slice step must be at least 1 in {item!r}")
            first = int(match.group(1) or 0)
            if match.group(2):
                last = int(match.group(2))
            elif depth is not None:
                last = depth - 1
            else:
                continue
            if last < first:
                raise SlicemapError(f"slice range {item!r} runs backwards")
        if depth is not None:
            for k in (first, last):
                if k >= depth:
                    raise SlicemapError(f"slice {k} is out of range: the slicemap has {depth} slices (0..{depth - 1})")
        out.extend(range(first, last + 1, step))
    return list(dict.fromkeys(out))


def default_slices(slicemap: Slicemap, most: int = MONTAGE_DEFAULT_TILES) -> list[int]:
    """The slices from the first to the last that holds a set voxel (every slice when none
    does), evenly thinned to at most ``most``."""
    box = occupied_box(slicemap)
    first, stop = (0, slicemap.grid.depth) if box is None else (int(box[0][2]), int(box[1][2]))
    step = max(1, -(-(stop - first) // most))
    return list(range(first, stop, step))


@dataclass
class Montage:
    """A grid of slice tiles, and where they are.

    Each tile is one block: a label strip of ``MONTAGE_LABEL`` rows with the slice index, then
    the slice framed by a 1-pixel border (``MONTAGE_BORDER``). Set voxels are black, clear ones
    white; u runs to the right and v up (row H - 1 of the slice at the top). Blocks are laid
    out row by row, ``columns`` to a row, ``MONTAGE_GAP`` apart, ``MONTAGE_MARGIN`` from the
    edge, on ``MONTAGE_PAGE``.

    Attributes
    ----------
    image : (H, W, 3) uint8
    slices : list of int
        The slice of each tile, in layout order.
    columns : int
        Tiles per row.
    scale : int
        Pixels per voxel (>= 1) when tiles are enlarged; 1 when reduced.
    reduce : int
        Voxels per pixel side (>= 1) when tiles are reduced: a pixel is black when any voxel of
        its ``reduce`` x ``reduce`` block is set; 1 when enlarged.
    origins : (N, 2) int64
        (x, y) of each tile's top-left slice pixel (inside the border).
    tile : (int, int)
        Slice pixels of a tile, (width, height).
    """

    image: np.ndarray
    slices: list[int]
    columns: int
    scale: int
    reduce: int
    origins: np.ndarray
    tile: tuple[int, int]


def _slice_image(words: np.ndarray, k: int) -> np.ndarray:
    """(H, W) bool: slice k of words (D/32, H, W)."""
    return ((words[k // WORD_BITS] >> np.uint32(k % WORD_BITS)) & np.uint32(1)).astype(bool)


def montage(
    slicemap: Slicemap,
    slices: Sequence[int] | None = None,
    tile_size: int = MONTAGE_TILE,
    columns: int | None = None,
) -> Montage:
    """Lay ``slices`` (default ``default_slices``) out as a picture; numpy and Pillow, no GL.

    Tiles are the stored slices (of a perspective or fitted grid: surfaces in the world, not
    planes). A slice whose longer side is under ``tile_size`` is enlarged by a whole factor up to
    it; a larger one is reduced by the smallest whole factor that fits, keeping every set voxel
    visible (see ``Montage.reduce``). ``columns`` defaults to a near 4:3 picture.
    """
    from PIL import Image, ImageDraw, ImageFont

    grid = slicemap.grid
    chosen = default_slices(slicemap) if slices is None else [int(k) for k in slices]
    if not chosen:
        raise SlicemapError("no slices to show")
    if len(chosen) > MONTAGE_MAX_TILES:
        raise SlicemapError(f"{len(chosen)} slices is more than a montage shows ({MONTAGE_MAX_TILES}); "
                            "take every n-th with A..B:STEP")
    bad = [k for k in chosen if not 0 <= k < grid.depth]
    if bad:
        raise SlicemapError(f"slice {bad[0]} is out of range: the slicemap has {grid.depth} slices (0..{grid.depth - 1})")
    if int(tile_size) < 1:
        raise SlicemapError(f"tile size must be a positive number of pixels, got {tile_size}")
    longest = max(grid.width, grid.height)
    if longest <= tile_size:
        scale, reduce = max(1, int(tile_size) // longest), 1
    else:
        scale, reduce = 1, -(-longest // int(tile_size))
    tw = -(-grid.width // reduce) * scale
    th = -(-grid.height // reduce) * scale
    block_w, block_h = max(tw + 2, MONTAGE_MIN_BLOCK), MONTAGE_LABEL + th + 2
    n = len(chosen)
    if columns is None:
        columns = int(math.ceil(math.sqrt(n * 4 / 3 * block_h / block_w)))
    columns = int(min(max(columns, 1), n))
    rows = -(-n // columns)
    width = 2 * MONTAGE_MARGIN + columns * block_w + (columns - 1) * MONTAGE_GAP
    height = 2 * MONTAGE_MARGIN + rows * block_h + (rows - 1) * MONTAGE_GAP
    page = np.empty((height, width, 3), dtype=np.uint8)
    page[:] = MONTAGE_PAGE
    origins = np.zeros((n, 2), dtype=np.int64)
    labels = []
    for index, k in enumerate(chosen):
        x = MONTAGE_MARGIN + (index % columns) * (block_w + MONTAGE_GAP)
        y = MONTAGE_MARGIN + (index // columns) * (block_h + MONTAGE_GAP)
        page[y:y + block_h, x:x + block_w] = MONTAGE_CLEAR
        page[y + MONTAGE_LABEL:y + block_h, x:x + tw + 2] = MONTAGE_BORDER
        bits = _slice_image(slicemap.words, k)[::-1]  # v up: the last row at the top
        if reduce > 1:
            pad_h, pad_w = (-bits.shape[0]) % reduce, (-bits.shape[1]) % reduce
            # Pad at the top (row 0 after the flip is v = H - 1) so that blocks align with v = 0.
            bits = np.pad(bits, ((pad_h, 0), (0, pad_w)))
            bits = bits.reshape(bits.shape[0] // reduce, reduce, bits.shape[1] // reduce, reduce).any(axis=(1, 3))
        elif scale > 1:
            bits = np.repeat(np.repeat(bits, scale, axis=0), scale, axis=1)
        ox, oy = x + 1, y + MONTAGE_LABEL + 1
        page[oy:oy + th, ox:ox + tw] = np.where(bits[..., None], MONTAGE_SET, MONTAGE_CLEAR).astype(np.uint8)
        origins[index] = (ox, oy)
        labels.append((x + 2, y + 1, str(k)))
    picture = Image.fromarray(page, mode="RGB")
    draw = ImageDraw.Draw(picture)
    font = ImageFont.load_default()
    for x, y, text in labels:
        draw.text((x, y), text, fill=MONTAGE_TEXT, font=font)
    return Montage(np.asarray(picture), chosen, columns, scale, reduce, origins, (tw, th))
