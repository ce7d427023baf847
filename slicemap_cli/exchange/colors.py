"""What the exchange writers make of ``voxelize --attributes``: dense colour and label arrays,
the .vox palette (a quantizer in CIELAB), coloured box meshes.

``attribute_arrays(slicemap)`` is the one entry point for any writer that wants the per-voxel
values (the .vdb writer too): (N, 3) voxel indices (i, j, k) in record order with each field.
Voxels no surface sample reached (coverage 0, a solid's interior without --fill-attributes) have
no colour: writers give them ``UNSAMPLED`` grey and label -1.
"""
from __future__ import annotations

import logging
from typing import Any

import numpy as np

from ..slicemap import NO_MATERIAL, Slicemap, record_voxels

log = logging.getLogger(__name__)

#: The colour of a voxel without one (the .vox writer's grey of uncoloured files).
UNSAMPLED = (200, 200, 200, 255)
#: MagicaVoxel palettes hold 255 colours (index 0 is empty).
PALETTE_MAX = 255


def attribute_arrays(slicemap: Slicemap) -> dict[str, Any]:
    """Per set voxel, in record order: ``ijk`` (N, 3) int64 and, when present, ``color`` (N, 4)
    uint8 (sRGB + alpha; ``UNSAMPLED`` where no sample), ``normal`` (N, 3) float32, ``material``
    (N,) int64 (-1: none) with ``materials`` (names), ``coverage`` (N,) uint32. Empty dict
    without attributes."""
    attrs = slicemap.attributes
    if attrs is None:
        return {}
    out: dict[str, Any] = {"ijk": record_voxels(slicemap.words), "coverage": attrs.coverage}
    if attrs.color is not None:
        out["color"] = rgba(slicemap)
    if attrs.normal is not None:
        out["normal"] = attrs.normal
    if attrs.material is not None:
        out["material"] = np.where(attrs.material == NO_MATERIAL, -1, attrs.material.astype(np.int64))
        out["materials"] = list(attrs.materials)
    return out


def rgba(slicemap: Slicemap) -> np.ndarray:
    """(N, 4) uint8 colours of the records, ``UNSAMPLED`` where neither sampled nor filled."""
    attrs = slicemap.attributes
    assert attrs is not None and attrs.color is not None
    color = attrs.color.copy()
    empty = (attrs.coverage == 0) & ~color.any(axis=1)
    color[empty] = UNSAMPLED
    return color


def record_dense(slicemap: Slicemap) -> np.ndarray:
    """(D, H, W) int64: the record index of each set voxel, -1 elsewhere (``to_dense`` order)."""
    grid = slicemap.grid
    index = np.full((grid.depth, grid.height, grid.width), -1, np.int64)
    ijk = record_voxels(slicemap.words)
    index[ijk[:, 2], ijk[:, 1], ijk[:, 0]] = np.arange(len(ijk))
    return index


# -- the .vox palette ----------------------------------------------------------------------


def _srgb_to_lab(rgb8: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 sRGB -> CIELAB (D65)."""
    c = rgb8.astype(np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                  [0.0193339, 0.1191920, 0.9503041]])
    xyz = lin @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])], axis=1)


def _median_cut(points: np.ndarray, weights: np.ndarray, k: int) -> list[np.ndarray]:
    """Index sets of up to ``k`` boxes: split the box of widest weighted spread at its weighted
    median, until k boxes or every box holds one colour."""
    boxes = [np.arange(len(points))]
    while len(boxes) < k:
        spread = [(np.ptp(points[b], axis=0).max() * weights[b].sum()) if len(b) > 1 else -1.0 for b in boxes]
        widest = int(np.argmax(spread))
        if spread[widest] <= 0:
            break
        box = boxes.pop(widest)
        axis = int(np.argmax(np.ptp(points[box], axis=0)))
        order = box[np.argsort(points[box, axis], kind="stable")]
        cum = np.cumsum(weights[order])
        cut = int(np.searchsorted(cum, cum[-1] / 2.0)) + 1
        cut = min(max(cut, 1), len(order) - 1)
        boxes += [order[:cut], order[cut:]]
    return boxes


def palette(colors: np.ndarray, k: int = PALETTE_MAX, iterations: int = 8) -> tuple[np.ndarray, np.ndarray, dict]:
    """Quantize (N, 4) uint8 RGBA to at most ``k`` colours.

    Exact when there are at most k distinct colours; otherwise median cut in CIELAB (weighted by
    voxel count) seeds ``iterations`` rounds of weighted k-means (Lloyd) in CIELAB. Alpha is
    averaged per cluster.

    Returns
    -------
    index : (N,) int64 in [0, k)
    entries : (K, 4) uint8, K <= k
    error : dict
        ``mean_delta_e`` and ``max_delta_e`` (CIE76, Lab distance of each voxel's colour to its
        palette entry), ``colors`` (distinct input colours), ``entries``.
    """
    unique, inverse, counts = np.unique(colors.reshape(-1, 4), axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    if len(unique) <= k:
        return inverse, unique.astype(np.uint8), {"mean_delta_e": 0.0, "max_delta_e": 0.0,
                                                  "colors": int(len(unique)), "entries": int(len(unique))}
    lab = _srgb_to_lab(unique[:, :3])
    weights = counts.astype(np.float64)
    centres = np.array([np.average(lab[b], axis=0, weights=weights[b]) for b in _median_cut(lab, weights, k)])
    for _ in range(iterations):
        label = _nearest(lab, centres)
        sums = np.zeros_like(centres)
        np.add.at(sums, label, lab * weights[:, None])
        mass = np.bincount(label, weights=weights, minlength=len(centres))
        keep = mass > 0
        centres = sums[keep] / mass[keep, None]
    label = _nearest(lab, centres)
    distance = np.linalg.norm(lab - centres[label], axis=1)
    entries = np.zeros((len(centres), 4), np.uint8)
    for c in range(len(centres)):  # the entry is the weighted mean colour of its members
        members = label == c
        if members.any():
            entries[c] = np.round(np.average(unique[members].astype(np.float64), axis=0,
                                             weights=weights[members])).astype(np.uint8)
    # the rounded entries are what a reader sees: measure against those
    distance = np.linalg.norm(lab - _srgb_to_lab(entries[label, :3]), axis=1)
    error = {"mean_delta_e": float(np.average(distance, weights=weights)), "max_delta_e": float(distance.max()),
             "colors": int(len(unique)), "entries": int(len(entries))}
    return label[inverse], entries, error


def _nearest(points: np.ndarray, centres: np.ndarray, block: int = 1 << 14) -> np.ndarray:
    out = np.empty(len(points), np.int64)
    cc = (centres ** 2).sum(axis=1)
    for s in range(0, len(points), block):
        p = points[s:s + block]
        out[s:s + block] = np.argmin(cc[None, :] - 2.0 * p @ centres.T, axis=1)
    return out


def vox_palette(slicemap: Slicemap, where: str) -> tuple[np.ndarray, bytes, dict] | None:
    """(per-record .vox index 1..255 as uint8, the 1024-byte RGBA chunk, the palette error of
    ``palette``), or None without colour. Logs the palette error."""
    attrs = slicemap.attributes
    if attrs is None or attrs.color is None:
        return None
    index, entries, error = palette(rgba(slicemap))
    log.info("%s: palette of %d colours for %d distinct voxel colours; error (CIE76 delta E) mean %.3g, max %.3g",
             where, error["entries"], error["colors"], error["mean_delta_e"], error["max_delta_e"])
    chunk = np.zeros((256, 4), np.uint8)
    chunk[:len(entries)] = entries  # the RGBA chunk's entry i is palette index i + 1
    return (index + 1).astype(np.uint8), chunk.tobytes(), error

