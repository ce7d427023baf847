"""scene.checks against independent oracles: trimesh's merge_vertices + is_watertight, numpy's
row-wise unique, and a cross product per triangle."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from slicemap_cli.scene import checks


def _trimesh_watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.merge_vertices()
    return bool(mesh.is_watertight)


def _meshes() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Closed and open meshes, with split (duplicated) vertices, doubled and missing faces."""
    rng = np.random.default_rng(7)
    out = []
    box = trimesh.creation.box()
    sphere = trimesh.creation.icosphere(subdivisions=2)
    for name, mesh in (("box", box), ("sphere", sphere)):
        v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
        out.append((name, v, f))
        out.append((f"{name}-open", v, f[1:]))
        out.append((f"{name}-doubled-face", v, np.vstack([f, f[:1]])))
        out.append((f"{name}-two-copies", v, np.vstack([f, f])))  # every edge four times
        # every face its own three vertices: closed only once coincident vertices merge
        soup = v[f].reshape(-1, 3)
        out.append((f"{name}-soup", soup, np.arange(len(soup)).reshape(-1, 3)))
        # a vertex moved by less than the merge tolerance stays merged; by more, it splits
        nudged = soup.copy()
        nudged[0] += 1e-12
        out.append((f"{name}-soup-nudged", nudged, np.arange(len(soup)).reshape(-1, 3)))
        torn = soup.copy()
        torn[0] += 1e-3
        out.append((f"{name}-soup-torn", torn, np.arange(len(soup)).reshape(-1, 3)))
    for k in range(20):
        v = rng.integers(-3, 4, size=(30, 3)).astype(np.float64) * 0.25
        f = rng.integers(0, 30, size=(rng.integers(4, 60), 3))
        out.append((f"random{k}", v, f))
    return out


@pytest.mark.parametrize("name,vertices,faces", _meshes(), ids=[m[0] for m in _meshes()])
def test_watertight_agrees_with_trimesh(name, vertices, faces):
    assert checks.is_watertight(vertices, faces) == _trimesh_watertight(vertices, faces)


def _by_first_use(ids: np.ndarray) -> np.ndarray:
    """Labels renumbered in order of first appearance: equal for equal partitions."""
    _, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
    return np.argsort(np.argsort(first))[inverse.reshape(-1)]


def test_merged_ids_partition_rows_like_numpy_unique(monkeypatch):
    rng = np.random.default_rng(3)
    keys = rng.integers(0, 4, size=(800, 3))
    _, expected = np.unique(keys, axis=0, return_inverse=True)
    expected = _by_first_use(expected.reshape(-1))
    ids = checks.merged_vertex_ids(keys)
    assert ids.max() == expected.max()  # dense: 0 .. K-1
    np.testing.assert_array_equal(_by_first_use(ids), expected)
    # every row mixing to one value: the fallback to the exact sort must still separate them
    monkeypatch.setattr(checks, "_MIX", (np.uint64(0),) * 3)
    np.testing.assert_array_equal(_by_first_use(checks.merged_vertex_ids(keys)), expected)


def test_zero_area_count_matches_cross_products():
    rng = np.random.default_rng(5)
    v = rng.integers(0, 3, size=(12, 3)).astype(np.float64)
    f = rng.integers(0, 12, size=(400, 3))
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    expected = int(np.count_nonzero(np.all(cross == 0, axis=1)))
    assert 0 < expected < len(f)
    assert checks.count_zero_area(v, f) == expected
