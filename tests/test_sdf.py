"""Signed distance fields against oracles written here: a brute-force point-triangle distance
in numpy (plane projection + barycentric test, else the nearest of the three edge segments: a
different method from the library's Voronoi-region walk), trimesh's ``contains`` and the solid
slicemap for signs, a brute-force nearest-centre search for the distance transform of bits."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene
from slicemap_cli.sdf import distance_from_bits, signed_distance
from slicemap_cli.slicemap import Slicemap
from slicemap_cli.voxelize import voxelize


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.einsum("...i,...i", p - a, ab) / np.maximum(np.einsum("...i,...i", ab, ab), 1e-300), 0, 1)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def brute_distance(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(N,) exact distance from each point to the nearest of ``tri`` (F, 3, 3), float64."""
    out = np.empty(len(points))
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    for start in range(0, len(points), 64):
        p = points[start:start + 64, None, :]
        h = np.einsum("pfi,fi->pf", p - a, n)
        q = p - h[..., None] * n
        # barycentric of the projection
        v0, v1, v2 = b - a, c - a, q - a
        d00, d01, d11 = (v0 * v0).sum(-1), (v0 * v1).sum(-1), (v1 * v1).sum(-1)
        d20, d21 = (v2 * v0).sum(-1), (v2 * v1).sum(-1)
        den = d00 * d11 - d01 * d01
        v = (d11 * d20 - d01 * d21) / den
        w = (d00 * d21 - d01 * d20) / den
        inside = (v >= 0) & (w >= 0) & (v + w <= 1)
        edge = np.minimum(np.minimum(_segment_distance(p, a, b), _segment_distance(p, b, c)),
                          _segment_distance(p, c, a))
        out[start:start + 64] = np.where(inside, np.abs(h), edge).min(axis=1)
    return out


def centres(grid: Grid, kji: np.ndarray) -> np.ndarray:
    uvw = np.c_[kji[:, 2] + 0.5, kji[:, 1] + 0.5, kji[:, 0] + 0.5, np.ones(len(kji))]
    return (uvw @ grid.grid_to_world.T)[:, :3]


@pytest.fixture(scope="module")
def torus() -> tuple[Scene, trimesh.Trimesh, Grid]:
    mesh = trimesh.creation.torus(1.0, 0.4, major_sections=24, minor_sections=12)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.5, [1, 1, 0]))
    scene = Scene.from_arrays(mesh.vertices, mesh.faces, name="torus")
    grid = Grid.for_view(np.concatenate([mesh.vertices * 1.25]), [0.2, -1.0, 0.35], resolution=48)
    return scene, mesh, grid


def check_field(field, mesh: trimesh.Trimesh, grid: Grid, atol: float) -> None:
    tri = mesh.vertices[mesh.faces]
    rng = np.random.default_rng(1)
    band = np.argwhere(field.in_band)
    kji = band[rng.choice(len(band), 250, replace=False)]
    got = field.values[kji[:, 0], kji[:, 1], kji[:, 2]]
    exact = brute_distance(centres(grid, kji), tri)
    if atol == 0:  # float64 computation rounded once to float32
        assert np.all(np.abs(np.abs(got) - exact) <= np.spacing(exact.astype(np.float32)))
    else:
        assert np.abs(np.abs(got) - exact).max() <= atol
    # nothing outside the band is nearer than the band width
    out = np.argwhere(~field.in_band)
    kji = out[rng.choice(len(out), 250, replace=False)]
    assert np.all(brute_distance(centres(grid, kji), tri) >= field.band_width * (1 - 1e-6))
    # signs: trimesh's contains, away from the surface where voxel parity and the mesh agree
    kji = np.argwhere(np.ones(field.values.shape, bool))[rng.choice(field.values.size, 400, replace=False)]
    points = centres(grid, kji)
    far = brute_distance(points, tri) > 1e-6
    inside = mesh.contains(points[far])
    assert np.array_equal(field.values[kji[far, 0], kji[far, 1], kji[far, 2]] < 0, inside)


def test_exact_band_cpu_matches_brute_force_on_a_rotated_grid(torus):
    scene, mesh, grid = torus
    field = signed_distance(scene, grid, band=3, backend="cpu")
    check_field(field, mesh, grid, atol=0)
    solid = voxelize(scene, grid, mode="solid", backend="cpu").to_dense()
    assert np.array_equal(field.values < 0, solid)
    assert field.band_width == pytest.approx(3 * float(np.min(grid.voxel_size)))


@pytest.mark.gl
def test_exact_band_gl_matches_brute_force(torus, gl_ctx):
    scene, mesh, grid = torus
    field = signed_distance(scene, grid, band=2.5, backend="gl", ctx=gl_ctx)
    assert field.meta["distance_path"] == "gl"
    extent = float(np.ptp(mesh.vertices))
    check_field(field, mesh, grid, atol=2e-6 * extent)  # float32 positions relative to the grid


def _band_all_meshes() -> list[tuple[str, trimesh.Trimesh, list[float]]]:
    torus = trimesh.creation.torus(1.0, 0.4, major_sections=16, minor_sections=8)
    torus.apply_transform(trimesh.transformations.rotation_matrix(0.5, [1, 1, 0]))
    box = trimesh.creation.box([1.0, 0.6, 1.4])
    box.apply_transform(trimesh.transformations.rotation_matrix(0.7, [0.3, 1, 0.2]))
    pair = trimesh.util.concatenate([trimesh.creation.icosphere(1, 0.5).apply_translation([-0.7, 0, 0]),
                                     trimesh.creation.capsule(1.0, 0.3, count=[8, 8]).apply_translation([0.6, 0.2, -0.3])])
    return [("torus", torus, [0.2, -1.0, 0.35]), ("box", box, [0.0, 0.0, 1.0]), ("pair", pair, [1.0, 0.4, -0.2])]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["torus", "box", "pair"])
def test_band_all_is_exact_at_every_voxel(name):
    _, mesh, view = next(m for m in _band_all_meshes() if m[0] == name)
    scene = Scene.from_arrays(mesh.vertices, mesh.faces, name=name)
    # a grid wider than the mesh, so most voxels lie beyond the 2-voxel seed band
    grid = Grid.for_view(np.concatenate([mesh.vertices * 1.6]), view, resolution=32)
    field = signed_distance(scene, grid, band=None, backend="cpu")
    kji = np.argwhere(np.ones(field.values.shape, bool))
    exact = brute_distance(centres(grid, kji), mesh.vertices[mesh.faces])
    got = np.abs(field.values[kji[:, 0], kji[:, 1], kji[:, 2]]).astype(np.float64)
    far = exact > 2.5 * float(np.min(grid.voxel_size))
    assert far.mean() > 0.5
    assert np.all(np.abs(got - exact) <= np.spacing(exact.astype(np.float32))), np.abs(got - exact).max()


def test_level_set_zero_crossing_within_half_a_voxel(torus):
    scene, mesh, grid = torus
    field = signed_distance(scene, grid, band=3, backend="cpu")
    v = field.values
    edge = float(np.min(grid.voxel_size))
    crossings = []
    for axis in range(3):
        a = np.moveaxis(v, axis, 0)
        sign = (a[:-1] < 0) != (a[1:] < 0)
        for n, p, q in np.argwhere(sign)[::7]:
            t = a[n, p, q] / (a[n, p, q] - a[n + 1, p, q])
            rest = [p, q]
            crossings.append([n + t if d == axis else rest.pop(0) for d in range(3)])  # back to (k, j, i)
    kji = np.array(crossings)
    uvw = np.c_[kji[:, 2] + 0.5, kji[:, 1] + 0.5, kji[:, 0] + 0.5, np.ones(len(kji))]
    points = (uvw @ grid.grid_to_world.T)[:, :3]
    assert len(points) > 100
    assert brute_distance(points, mesh.vertices[mesh.faces]).max() <= edge / 2


def brute_edt(dense: np.ndarray, spacing: np.ndarray, kji: np.ndarray) -> np.ndarray:
    """Distance from each of ``kji``'s centres to the nearest centre of the other kind."""
    out = []
    for k, j, i in kji:
        other = np.argwhere(dense != dense[k, j, i])
        out.append(np.sqrt((((other - [k, j, i]) * spacing) ** 2).sum(1)).min())
    return np.array(out)


def test_distance_from_bits_is_the_exact_euclidean_transform():
    rng = np.random.default_rng(3)
    grid = Grid(24, 20, 32, np.diag([0.5, 0.5, 0.25, 1.0]))
    k, j, i = np.indices(grid.shape)
    dense = ((i - 11) * 0.5) ** 2 + ((j - 9) * 0.5) ** 2 + ((k - 15) * 0.25) ** 2 < 16
    dense |= rng.random(grid.shape) < 0.01
    sm = Slicemap.from_dense(dense, grid, "solid", {})
    field = distance_from_bits(sm, band=None)
    kji = np.argwhere(np.ones(grid.shape, bool))[rng.choice(dense.size, 150, replace=False)]
    e = brute_edt(dense, np.array([0.25, 0.5, 0.5]), kji)
    expected = np.where(dense[kji[:, 0], kji[:, 1], kji[:, 2]], -(e - 0.125), e - 0.125)
    np.testing.assert_allclose(field.values[kji[:, 0], kji[:, 1], kji[:, 2]], expected, rtol=1e-6, atol=1e-6)
    banded = distance_from_bits(sm, band=2)
    assert np.abs(banded.values).max() == pytest.approx(0.5)


def test_sdf_cli_writes_npy_exr_and_vdb(tmp_path, invoke):
    mesh = trimesh.creation.icosphere(2, 1.0)
    obj = tmp_path / "ball.obj"
    mesh.export(obj)
    npy, exr = tmp_path / "ball.npy", tmp_path / "ball.exr"
    result = invoke("sdf", obj, "-r", "32", "--backend", "cpu", "-o", npy, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    values = np.load(npy)
    meta = json.loads(Path(str(npy) + ".json").read_text())
    assert values.dtype == np.float32 and values.shape == (meta["grid"]["width"], meta["grid"]["height"],
                                                            meta["grid"]["slices"])
    assert report["voxels_in_band"] == int((np.abs(values) < meta["band_width"]).sum())
    assert invoke("sdf", obj, "-r", "32", "--backend", "cpu", "-o", exr).exit_code == 0
    import OpenEXR

    with OpenEXR.File(str(exr)) as f:
        header = dict(f.header())
        channels = f.channels()
        planes = np.stack([channels[f"sdf.{k:05d}"].pixels[::-1] for k in range(values.shape[2])])
    assert np.array_equal(planes, values.transpose(2, 1, 0))
    assert np.allclose(np.asarray(header["sdfGridToWorld"]), Grid.from_metadata(meta["grid"]).grid_to_world)
    # from a slicemap: the bits' distance transform
    solid = tmp_path / "ball.solid.exr"
    assert invoke("voxelize", obj, "--mode", "solid", "-r", "32", "--backend", "cpu", "-o", solid).exit_code == 0
    bits = tmp_path / "bits.npy"
    assert invoke("sdf", solid, "-o", bits).exit_code == 0
    assert (np.load(bits) < 0).sum() == Slicemap.read(solid).count()


def test_sdf_cli_refuses_bad_requests(tmp_path, invoke):
    mesh = trimesh.creation.icosphere(1, 1.0)
    obj = tmp_path / "s.obj"
    mesh.export(obj)
    bad_band = invoke("sdf", obj, "--band", "-1", "-o", tmp_path / "a.npy")
    assert bad_band.exit_code == 2 and "--band" in bad_band.stderr
    bad_ext = invoke("sdf", obj, "-o", tmp_path / "a.png")
    assert bad_ext.exit_code == 2 and ".vdb" in bad_ext.stderr
    persp = tmp_path / "p.exr"
    assert invoke("voxelize", obj, "--eye", "0", "0", "5", "--look-at", "0", "0", "0", "-r", "32", "--backend", "cpu",
                  "-o", persp).exit_code == 0
    refused = invoke("sdf", persp, "-o", tmp_path / "p.npy")
    assert refused.exit_code == 1 and "--resample" in refused.stderr and refused.stderr.count("\n") == 1
    assert not (tmp_path / "p.npy").exists()
    same = invoke("sdf", persp, "-o", tmp_path / "p.exr")
    assert same.exit_code == 1 and "input" in same.stderr
