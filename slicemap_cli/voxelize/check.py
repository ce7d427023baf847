"""Check a voxelization against the CPU oracles: the claims a user can verify on their own assets.

Two claims, one per kind of mode:

surface, solid
    The GL backend follows the sampling rules of :mod:`slicemap_cli.voxelize.cpu` exactly,
    except on voxels whose value two correct implementations may legitimately disagree on (the
    tie mask, :func:`~slicemap_cli.voxelize.ties.ambiguous_cpu`). Claim: no voxel differs
    outside the ties.
conservative
    Every voxel whose closed box touches a triangle is set
    (:mod:`slicemap_cli.voxelize.conservative_cpu`). Claim: recall 1.0 against the exact set;
    precision (how few extra voxels are set) is reported.

For surface mode the report also says how many voxels of the exact set the paper's method
leaves out (its holes): the recall of surface against the exact conservative set.

Everything here works on words, grids and triangles in grid coordinates (the ones
:func:`slicemap_cli.voxelize.grid_triangles` gives both backends); the caller runs the
voxelization under test and passes its words in. No GL, no click.
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..errors import SlicemapError
from ..grid import WORD_BITS, Grid
from ..slicemap import popcount
from .conservative_cpu import conservative_cpu, conservative_fitted_cpu
from .cpu import voxelize_cpu
from .ties import ambiguous_cpu

#: Modes :func:`check` knows the claims of.
CHECK_MODES = ("surface", "solid", "conservative")

#: Disagreeing voxels listed in a report by default.
SHOW = 10


def count(words: np.ndarray) -> int:
    """Set bits in a word array."""
    return int(popcount(words).sum(dtype=np.int64))


def first_voxels(words: np.ndarray, limit: int) -> np.ndarray:
    """(N, 3) int64 (i, j, k) of the first ``limit`` set bits, ordered by k, then j, then i."""
    found: list[np.ndarray] = []
    total = 0
    for q in np.flatnonzero(words.reshape(words.shape[0], -1).any(axis=1)):
        for bit in range(WORD_BITS):
            if total >= limit:
                break
            ji = np.argwhere((words[q] >> np.uint32(bit)) & np.uint32(1))
            if len(ji):
                ji = ji[: limit - total]
                k = np.full((len(ji), 1), q * WORD_BITS + bit)
                found.append(np.hstack([ji[:, 1:2], ji[:, 0:1], k]))
                total += len(ji)
        if total >= limit:
            break
    return np.vstack(found).astype(np.int64) if found else np.zeros((0, 3), np.int64)


def _bit(words: np.ndarray, ijk: np.ndarray) -> np.ndarray:
    i, j, k = ijk[:, 0], ijk[:, 1], ijk[:, 2]
    return ((words[k // WORD_BITS, j, i] >> (k % WORD_BITS).astype(np.uint32)) & 1).astype(int)


def _listing(grid: Grid, ijk: np.ndarray, named: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Voxels (i, j, k) with the world position of their centre and each array's bit there."""
    if len(ijk) == 0:
        return []
    world = grid.to_world(ijk + 0.5)
    values = {name: _bit(words, ijk) for name, words in named.items()}
    return [
        {"i": int(v[0]), "j": int(v[1]), "k": int(v[2]), "world": [float(x) for x in p]}
        | {name: int(bits[n]) for name, bits in values.items()}
        for n, (v, p) in enumerate(zip(ijk, world))
    ]


def _ratio(part: int, whole: int) -> float:
    return part / whole if whole else 1.0


def _shape_ok(grid: Grid, words: np.ndarray) -> np.ndarray:
    words = np.asarray(words)
    expected = (grid.words, grid.height, grid.width)
    if words.dtype != np.uint32 or words.shape != expected:
        raise SlicemapError(f"words must be uint32 of shape {expected}, got {words.dtype} {words.shape}")
    return words


def check_rules(
    tri_grid: np.ndarray, grid: Grid, words: np.ndarray, mode: str, show: int = SHOW
) -> dict[str, Any]:
    """Compare surface or solid ``words`` with the CPU rules outside the tie mask.

    Parameters
    ----------
    tri_grid : (F, 3, 3) float64
        The triangles the words were made from, in grid coordinates.
    grid : Grid
        The grid of ``words``.
    words : (D/32, H, W) uint32
        The voxelization under test (from the GL backend).
    mode : {'surface', 'solid'}
    show : int
        How many disagreeing voxels to list.

    Returns
    -------
    dict
        ``voxels`` compared, ``ties`` (excluded), ``disagreements`` outside the ties (0 when the
        claim holds), ``disagreements_in_ties``, ``set`` / ``set_cpu``, ``first_disagreements``
        (i, j, k, world, gl, cpu), ``seconds_cpu`` and ``ok``.
    """
    if mode not in ("surface", "solid"):
        raise SlicemapError(f"check_rules compares surface or solid, not {mode!r}")
    words = _shape_ok(grid, words)
    start = time.perf_counter()
    cpu = voxelize_cpu(tri_grid, grid.width, grid.height, grid.depth, mode, grid.eye_linear_ratio,
                       grid.column_range)
    ties = ambiguous_cpu(tri_grid, grid.width, grid.height, grid.depth, mode,
                         eye_linear_ratio=grid.eye_linear_ratio, column_range=grid.column_range)
    seconds = time.perf_counter() - start
    differ = words ^ cpu
    outside = differ & ~ties
    bad = count(outside)
    return {
        "mode": mode,
        "claim": "no voxel differs from the CPU rules outside the tie mask",
        "voxels": grid.width * grid.height * grid.depth,
        "ties": count(ties),
        "disagreements": bad,
        "disagreements_in_ties": count(differ & ties),
        "set": count(words),
        "set_cpu": count(cpu),
        "first_disagreements": _listing(grid, first_voxels(outside, show), {"gl": words, "cpu": cpu}),
        "seconds_cpu": seconds,
        "ok": bad == 0,
    }


def check_conservative(
    tri_grid: np.ndarray, grid: Grid, words: np.ndarray, show: int = SHOW, exact: np.ndarray | None = None
) -> dict[str, Any]:
    """Recall and precision of conservative ``words`` against the exact triangle/box test.

    Parameters
    ----------
    tri_grid, grid, words, show
        As for :func:`check_rules`.
    exact : (D/32, H, W) uint32, optional
        The exact set, if already computed (:func:`slicemap_cli.voxelize.conservative_cpu.conservative_cpu`).

    Returns
    -------
    dict
        ``set`` / ``set_exact``, ``recall`` (exact voxels the words set / exact voxels; 1.0 when
        the claim holds), ``precision`` (of the words' voxels, those in the exact set),
        ``missed`` and ``extra`` counts, ``first_missed`` and ``first_extra`` (i, j, k, world,
        gl, exact), ``seconds_cpu`` and ``ok``.
    """
    words = _shape_ok(grid, words)
    start = time.perf_counter()
    if exact is None and grid.is_fitted:
        exact = conservative_fitted_cpu(tri_grid, grid.width, grid.height, grid.depth, grid.column_range)
    elif exact is None:
        exact = conservative_cpu(tri_grid, grid.width, grid.height, grid.depth)
    seconds = time.perf_counter() - start
    both = count(words & exact)
    n_exact, n_set = count(exact), count(words)
    missed = exact & ~words
    extra = words & ~exact
    return {
        "mode": "conservative",
        "claim": "every voxel whose closed box touches a triangle is set (recall 1.0)",
        "voxels": grid.width * grid.height * grid.depth,
        "set": n_set,
        "set_exact": n_exact,
        "recall": _ratio(both, n_exact),
        "precision": _ratio(both, n_set),
        "missed": n_exact - both,
        "extra": n_set - both,
        "first_missed": _listing(grid, first_voxels(missed, show), {"gl": words, "exact": exact}),
        "first_extra": _listing(grid, first_voxels(extra, show), {"gl": words, "exact": exact}),
        "seconds_cpu": seconds,
        "ok": both == n_exact,
    }


def surface_holes(tri_grid: np.ndarray, grid: Grid, words: np.ndarray) -> dict[str, Any]:
    """How much of the exact conservative set a surface voxelization leaves out (its holes).

    Returns
    -------
    dict
        ``set_exact``, ``holes`` (exact voxels not set), ``recall`` (set exact voxels / exact
        voxels) and ``outside_exact`` (set voxels no triangle touches: 0 for the CPU rules,
        which only set voxels holding a point of a triangle).
    """
    words = _shape_ok(grid, words)
    exact = conservative_cpu(tri_grid, grid.width, grid.height, grid.depth)
    both = count(words & exact)
    n_exact = count(exact)
    return {
        "set_exact": n_exact,
        "holes": n_exact - both,
        "recall": _ratio(both, n_exact),
        "outside_exact": count(words) - both,
    }


def check(tri_grid: np.ndarray, grid: Grid, words: np.ndarray, mode: str, show: int = SHOW) -> dict[str, Any]:
    """The check for ``mode``: :func:`check_rules` (plus :func:`surface_holes` for surface) or
    :func:`check_conservative`. The result's ``ok`` says whether the mode's claim holds."""
    if mode not in CHECK_MODES:
        raise SlicemapError(f"unknown mode {mode!r} (known: {', '.join(CHECK_MODES)})")
    tris = np.ascontiguousarray(tri_grid, dtype=np.float64)
    if mode == "conservative":
        return check_conservative(tris, grid, words, show)
    report = check_rules(tris, grid, words, mode, show)
    if mode == "surface":
        # Boxes in grid coordinates are voxels only where slices are linear in w (not on
        # eye-linear perspective grids): elsewhere the exact set is not defined this way.
        linear = grid.eye_linear_ratio == 1.0 and not grid.is_fitted
        report["holes"] = surface_holes(tris, grid, words) if linear else None
    return report
