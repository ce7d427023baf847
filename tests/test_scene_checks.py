"""scene.checks against independent oracles: trimesh's merge_vertices + is_watertight, numpy's
row-wise unique, and a cross product per triangle."""
from __future__ import annotations

from pathlib import Path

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


@pytest.mark.parametrize("mix_collides", [False, True])
def test_merged_labels_partition_rows_like_numpy_unique(monkeypatch, mix_collides):
    """The labels path (few repeated rows among many) against numpy's row-wise unique."""
    rng = np.random.default_rng(11)
    keys = rng.integers(-2**40, 2**40, size=(5000, 3))
    copies = rng.integers(0, len(keys), size=(60, 2))
    keys[copies[:, 0]] = keys[copies[:, 1]]  # some rows twice or more, chains included
    if mix_collides:
        # two different rows whose mixes collide through the 16-bit table and the exact lookup
        monkeypatch.setattr(checks, "_MIX", (np.uint64(1), np.uint64(0), np.uint64(0)))
        keys[7] = (keys[9, 0], keys[9, 1] + 1, keys[9, 2])
    _, expected = np.unique(keys, axis=0, return_inverse=True)
    expected = _by_first_use(expected.reshape(-1))
    labels = checks.merged_labels(keys)
    assert labels is not None
    np.testing.assert_array_equal(_by_first_use(labels), expected)
    _, smallest, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    np.testing.assert_array_equal(labels, smallest[inverse.reshape(-1)])  # the smallest equal row


def test_merged_labels_none_when_rows_are_distinct():
    keys = np.arange(3000 * 3).reshape(-1, 3)
    assert checks.merged_labels(keys) is None


def test_checks_across_blocks(monkeypatch):
    """Meshes larger than one block: the same answers as trimesh and the cross products."""
    monkeypatch.setattr(checks, "BLOCK", 64)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    soup = v[f].reshape(-1, 3)
    soup_faces = np.arange(len(soup)).reshape(-1, 3)
    assert checks.is_watertight(v, f) and checks.is_watertight(soup, soup_faces)
    assert not checks.is_watertight(v, f[:-1])
    f2 = f.copy()
    f2[100:110, 2] = f2[100:110, 1]  # ten triangles with a repeated corner
    assert checks.count_zero_area(v, f2) == 10


@pytest.mark.parametrize("seed", range(4))
def test_every_edge_twice_against_counting(seed):
    """Edge codes with each value twice, and with one value once, three or four times: the XOR
    proof of an odd count and the sort agree with a Counter."""
    from collections import Counter

    rng = np.random.default_rng(seed)
    values = rng.choice(2**38, size=3000, replace=False)
    twice = np.repeat(values, 2)
    rng.shuffle(twice)
    assert checks.every_edge_twice(twice.copy())
    assert not checks.odd_code_seen(twice)
    for extra in (1, 2):  # a value three or four times: odd (the XOR sees it), even (only the sort)
        codes = np.concatenate([twice, np.repeat(values[:1], extra)])
        counts = Counter(codes.tolist())
        expected = all(n == 2 for n in counts.values())
        assert checks.every_edge_twice(codes.copy()) == expected == False  # noqa: E712
        assert checks.odd_code_seen(codes) == (extra % 2 == 1)
    assert not checks.every_edge_twice(twice[1:].copy())  # one value once (odd length)


def test_column_bounds_equal_numpy_reduction():
    from slicemap_cli.bounds import column_bounds

    rng = np.random.default_rng(2)
    for shape in ((5, 3), (1000, 3), (4096, 2)):
        points = rng.normal(size=shape)
        low, high = column_bounds(points)
        np.testing.assert_array_equal(low, points.min(axis=0))
        np.testing.assert_array_equal(high, points.max(axis=0))
    points[7, 1] = np.nan  # NaN propagates the same way
    low, high = column_bounds(points)
    np.testing.assert_array_equal(low, points.min(axis=0))
    np.testing.assert_array_equal(high, points.max(axis=0))


def test_scene_ahead_gives_load_scene_and_its_flags(tmp_path, sample_scenes):
    """The thread's scene and flags equal load_scene's inline ones; a load error raises in the
    caller's thread, from scene()."""
    from slicemap_cli.errors import SceneError
    from slicemap_cli.scene import load_scene
    from slicemap_cli.scene.ahead import SceneAhead

    for name in ("room.gltf", "tree.glb", "creature.obj"):
        inline = load_scene(sample_scenes / name)
        ahead = SceneAhead(sample_scenes / name, check_watertight=True)
        scene = ahead.scene()
        np.testing.assert_array_equal(scene.vertices, inline.vertices)
        np.testing.assert_array_equal(scene.faces, inline.faces)
        assert ahead.watertight() == [o.watertight for o in inline.objects]
    assert SceneAhead(sample_scenes / "room.gltf").watertight() is None
    # the zero-area count runs after the load: its warning is late, and load_scene's own
    degenerate = Path(__file__).parent / "data" / "bad" / "zero_area.obj"
    ahead = SceneAhead(degenerate, check_watertight=True)
    assert not any("zero-area" in w for w in ahead.scene().warnings)
    ahead.watertight()
    assert ahead.late_warnings == [w for w in load_scene(degenerate).warnings if "zero-area" in w] != []
    broken = tmp_path / "broken.ply"
    broken.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n")
    ahead = SceneAhead(broken, check_watertight=True)
    with pytest.raises(SceneError, match="broken.ply"):
        ahead.scene()


def test_edge_codes_near_and_far_pair_up_like_trimesh():
    """Edges of distant ids (far, int64) and of nearby ids (near, 32 bits) are checked apart:
    a sphere whose vertices sit at random rows of a million-row array has mostly far edges, and
    the answers are still trimesh's; with too many vertices for 32-bit codes every edge is far."""
    sphere = trimesh.creation.icosphere(subdivisions=3)
    rng = np.random.default_rng(5)
    rows = rng.choice(1 << 20, size=len(sphere.vertices), replace=False)
    vertices = rng.uniform(-10, 10, ((1 << 20), 3))  # unreferenced rows: distinct, never merged
    vertices[rows] = sphere.vertices
    faces = rows[np.asarray(sphere.faces)]
    near, far = checks.edge_codes(faces, len(vertices))
    assert near.dtype == np.uint32 and far.dtype == np.int64
    assert len(far) > len(near) > 0 and len(near) + len(far) == 3 * len(faces)
    assert checks.is_watertight(vertices, faces) == sphere.is_watertight == True  # noqa: E712
    assert not checks.is_watertight(vertices, faces[:-1])
    split = faces.copy()
    split[:2] = faces[:2][:, [0, 2, 1]]  # winding flipped: still every edge twice
    assert checks.is_watertight(vertices, split)
    labels = rng.permutation(1 << 20)  # looked up a block at a time: the codes of labels[faces]
    for got, expected in zip(checks.edge_codes(faces, len(vertices), labels),
                             checks.edge_codes(labels[faces], len(vertices))):
        np.testing.assert_array_equal(got, expected)
    near, far = checks.edge_codes(np.asarray(sphere.faces), 1 << 25)  # 25 bits of ids: 7 left
    assert len(near) == 0 and len(far) == 3 * len(sphere.faces)
    assert checks.every_edge_twice(far)


def test_odd_code_seen_on_32_bit_codes():
    rng = np.random.default_rng(8)
    values = rng.choice(2**32, size=5000, replace=False).astype(np.uint32)
    twice = np.repeat(values, 2)
    rng.shuffle(twice)
    assert not checks.odd_code_seen(twice) and checks.every_edge_twice(twice.copy())
    thrice = np.concatenate([twice, values[:1]])
    assert checks.odd_code_seen(thrice) and not checks.every_edge_twice(thrice.copy())
    four = np.concatenate([twice, np.repeat(values[:1], 2)])
    assert not checks.odd_code_seen(four) and not checks.every_edge_twice(four.copy())
