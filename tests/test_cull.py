"""``slicemap cull``: shadow volumes, their culling and clamping, and the fill they cost.

Oracles: winding numbers of the clamped volumes by solid angles against ray casting through the
caster (trimesh), the GL shadow mask against trimesh ray casts from the visible points, and the
shadow mask with and without culling and clamping against each other (every differing pixel is a
failure).
"""
from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from slicemap_cli.effects import cull
from slicemap_cli.effects.camera import Camera
from slicemap_cli.effects.light import Light
from slicemap_cli.errors import GridError
from slicemap_cli.grid import Grid
from slicemap_cli.scene import Scene, load_scene
from slicemap_cli.slicemap import Slicemap

from cull_oracles import caster_field, ray_cast_shadows


# -- helpers -----------------------------------------------------------------------------------


def winding_numbers(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Winding number of a closed triangle soup (M, 3, 3) at points (N, 3): sum of solid angles
    (van Oosterom & Strackee) over 4 pi."""
    out = np.zeros(len(points))
    for start in range(0, len(points), 500):
        p = points[start : start + 500]
        a, b, c = (triangles[None, :, k, :] - p[:, None, :] for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        num = np.einsum("pti,pti->pt", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pti,pti->pt", a, b) * lc + np.einsum("pti,pti->pt", a, c) * lb
               + np.einsum("pti,pti->pt", b, c) * la)
        out[start : start + 500] = (2 * np.arctan2(num, den)).sum(axis=1) / (4 * math.pi)
    return out


def crossings_towards(mesh: trimesh.Trimesh, points: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """How many times the ray from each point along ``direction`` crosses ``mesh``."""
    rays = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    _, ray_index, _ = rays.intersects_location(points, np.tile(direction, (len(points), 1)), multiple_hits=True)
    return np.bincount(ray_index, minlength=len(points))


def tilted_box(centre: tuple[float, float, float] = (0.0, 2.0, 0.0)) -> trimesh.Trimesh:
    box = trimesh.creation.box((1.0, 0.8, 1.2))
    box.apply_transform(trimesh.transformations.rotation_matrix(0.5, [0.3, 1.0, 0.2]))
    box.apply_translation(centre)
    return box


def slab_receiver_map(grid: Grid, k0: int, k1: int) -> cull.ReceiverMap:
    """A conservative receiver map with every column set in slices k0..k1."""
    dense = np.zeros(grid.shape, bool)
    dense[k0 : k1 + 1] = True
    return cull.ReceiverMap(Slicemap.from_dense(dense, grid, mode="conservative"))


def directed_edge_balance(faces: np.ndarray, vertices: np.ndarray) -> int:
    """Edges (by exact position) left after a -> b and b -> a cancel (0: a closed soup)."""
    keys = [tuple(map(float, v)) for v in vertices]
    count: Counter = Counter()
    for f in faces:
        for k in range(3):
            a, b = keys[f[k]], keys[f[(k + 1) % 3]]
            if a != b:
                count[(a, b)] += 1
                count[(b, a)] -= 1
    return sum(abs(v) for v in count.values()) // 2


LIGHT = (0.2, -1.0, 0.1)


# -- geometry (no GL) --------------------------------------------------------------------------


@pytest.mark.parametrize("tiles", [1, 3])
@pytest.mark.parametrize("open_mesh", [False, True])
def test_clamped_volume_winding_is_the_shadow_count_inside_the_intervals(tiles: int, open_mesh: bool) -> None:
    box = tilted_box()
    faces = box.faces[2:] if open_mesh else box.faces
    caster = trimesh.Trimesh(box.vertices, faces, process=False)
    light = Light.directional(LIGHT)
    floor = trimesh.creation.box((6.0, 0.2, 6.0)).vertices
    grid = Grid.for_view(floor, light.direction, resolution=48)
    rmap = slab_receiver_map(grid, 10, 20)
    result = cull.CasterResult("box", 0, "", len(faces), cull.build_chain(box.vertices, faces, light),
                               cull.Volume.empty())
    assert result.chain.kind == ("per-triangle" if open_mesh else "silhouette")
    cull.clamp_caster(result, grid, rmap, tiles=tiles)
    assert result.kept and result.pieces
    s0 = grid.projective_depth(10 - cull.INTERVAL_MARGIN)
    s1 = grid.projective_depth(21 + cull.INTERVAL_MARGIN)
    for piece in result.pieces:
        assert piece.intervals == [(pytest.approx(s0), pytest.approx(s1))]
    rng = np.random.default_rng(3)
    points = rng.random((1500, 3)) * [5.0, 3.0, 5.0] - [2.5, 0.6, 2.5]
    # and as many along light rays through the box, where shadow and interval boundaries are
    inner = box.sample(1000, seed=4) + rng.random((1000, 1)) * 3.0 * light.direction + rng.normal(0, 0.05, (1000, 3))
    points = np.concatenate([points, inner])
    s = cull.to_light_space(grid, points)[:, 2]
    crossings = crossings_towards(caster, points, -light.direction)
    shadow = (crossings + 1) // 2 if not open_mesh else crossings
    expected = np.where((s > s0) & (s < s1), shadow, 0)
    got = winding_numbers(result.clamped.triangles(), points)
    assert np.abs(got - np.rint(got)).max() < 1e-6
    assert np.count_nonzero(expected > 0) > 200 and np.count_nonzero((expected == 0) & (crossings > 0)) > 100
    assert np.array_equal(np.rint(got).astype(int), expected)


def test_split_keeps_shared_edges_identical() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=2)
    tris = sphere.vertices[sphere.faces]
    plane = np.array([0.3, 1.0, -0.2, 0.1])
    (below, _, _), (above, _, _) = cull.split_triangles(tris, plane)
    both = np.concatenate([below, above])
    points, inverse = np.unique(both.reshape(-1, 3), axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3)
    assert directed_edge_balance(faces, points) == 0  # no crack along the cut
    area = lambda t: np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum() / 2
    assert area(both) == pytest.approx(sphere.area, rel=1e-12)
    assert np.all(below.reshape(-1, 3) @ plane[:3] + plane[3] <= 1e-12)
    assert np.all(above.reshape(-1, 3) @ plane[:3] + plane[3] >= -1e-12)


def test_chain_kind_follows_closedness_and_winding() -> None:
    light = Light.directional(LIGHT)
    box = trimesh.creation.box()
    assert cull.build_chain(box.vertices, box.faces, light).kind == "silhouette"
    assert cull.build_chain(box.vertices, box.faces[1:], light).kind == "per-triangle"
    flipped = box.faces.copy()
    flipped[0] = flipped[0][::-1]
    assert cull.build_chain(box.vertices, flipped, light).kind == "per-triangle"
    chain = cull.build_chain(box.vertices, box.faces, light)
    # a box lit from a generic direction shows 3 faces, with a 6-edge silhouette
    assert len(chain.triangles) == 6 and len(chain.edges) == 6
    normals = np.cross(chain.triangles[:, 1] - chain.triangles[:, 0], chain.triangles[:, 2] - chain.triangles[:, 0])
    assert np.all(normals @ -light.direction > 0)


def test_columns_touched_is_conservative_and_tight() -> None:
    rng = np.random.default_rng(5)
    tris = rng.random((40, 3, 2)) * 12
    tris[:5] = np.round(tris[:5])  # corners on column boundaries
    tri, col = cull.columns_touched(tris, 12, 12)
    found = set(zip(tri.tolist(), col.tolist()))
    # every sampled point of a triangle (edges and corners included) lies in a found column
    w = rng.random((4000, 3)) ** 3
    w /= w.sum(axis=1, keepdims=True)
    w = np.concatenate([w, np.eye(3), [[0.5, 0.5, 0], [0, 0.5, 0.5], [0.5, 0, 0.5]]])
    for t in range(len(tris)):
        p = w @ tris[t]
        for i_off in (0, 1):
            for j_off in (0, 1):
                # a point on a column boundary touches the columns on both sides
                i = np.where(np.isclose(p[:, 0], np.round(p[:, 0])) & (i_off == 1), np.round(p[:, 0]) - 1, np.floor(p[:, 0]))
                j = np.where(np.isclose(p[:, 1], np.round(p[:, 1])) & (j_off == 1), np.round(p[:, 1]) - 1, np.floor(p[:, 1]))
                ok = (i >= 0) & (i < 12) & (j >= 0) & (j < 12)
                for c in set((j[ok] * 12 + i[ok]).astype(int).tolist()):
                    assert (t, c) in found
    # and no found column is farther than a column from the triangle's box
    lo, hi = tris.min(axis=1), tris.max(axis=1)
    i, j = col % 12, col // 12
    assert np.all((i >= np.floor(lo[tri, 0]) - 1) & (i <= hi[tri, 0]) & (j >= np.floor(lo[tri, 1]) - 1) & (j <= hi[tri, 1]))


def test_receiver_intervals_have_margins_and_merge() -> None:
    grid = Grid.for_view(np.array([[0, 0, 0], [10, 10, 10.0]]), (0, 0, 1), resolution=32)
    dense = np.zeros(grid.shape, bool)
    dense[[3, 4, 9, 20, 21, 22], 5, 5] = True
    rmap = cull.ReceiverMap(Slicemap.from_dense(dense, grid, mode="conservative"))
    column = np.array([5 * grid.width + 5])
    assert rmap.intervals(column, -1.0, 4) == [(2.5, 5.5), (8.5, 10.5), (19.5, 23.5)]
    assert rmap.intervals(column, 12.0, 4) == [(19.5, 23.5)]  # only behind the caster
    assert rmap.intervals(column, -1.0, 2) == [(2.5, 10.5), (19.5, 23.5)]
    assert rmap.intervals(column, 30.0, 4) == []
    assert rmap.intervals(np.array([0]), -1.0, 4) == []


def test_point_light_grid_refuses_receivers_around_the_light() -> None:
    light = Light.point((0.0, 1.0, 0.0))
    around = np.array([[-5, 0, -5], [5, 0, 5], [-5, 3, 5], [5, 3, -5.0]])
    with pytest.raises(GridError, match="point light"):
        cull.light_grid(light, around)
    grid = cull.light_grid(Light.point((0.0, 10.0, 0.0)), around, 64)
    assert not grid.is_affine
    uvs = cull.to_light_space(grid, around)
    assert np.all((uvs[:, :2] >= 0) & (uvs[:, :2] <= 64))


def test_caster_field_is_deterministic() -> None:
    a, b = caster_field(50, seed=2), caster_field(50, seed=2)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert a.object_names()[:2] == ["floor", "box_0"] and len(a.objects) == 1 + 50 + 5
    assert not np.array_equal(a.vertices, caster_field(50, seed=3).vertices)


# -- GL ------------------------------------------------------------------------------------------


def run_cull(gl_ctx, scene: Scene, light: Light, receivers: list[str], casters: list[str] | None,
             camera: Camera | None = None, resolution: int = 256, tiles: int = 1, kind: str = "regular"):
    from slicemap_cli.effects.cull import gl as cull_gl

    receiver_objects = cull.select_objects(scene, receivers, "receivers")
    caster_objects = cull.select_objects(scene, casters, "casters")
    sub = scene.select(receivers)
    grid = cull.light_grid(light, sub.used_vertices(), resolution)
    rmap = cull.build_receiver_map(sub, grid, ctx=gl_ctx, kind=kind)
    camera = camera or Camera.framing(sub.used_vertices(), 240, 180)
    result = cull.cull_casters(scene, light, rmap, caster_objects, camera, tiles=tiles, receivers=receivers)
    passes = cull_gl.measure(gl_ctx, scene, result, camera)
    ids = [o.id for o in receiver_objects]
    return result, passes, ids, caster_objects


def check_shadows(scene, light, result, passes, ids, casters, label: str) -> dict:
    report = cull.report(result, passes, ids)
    totals = report["totals"]
    receivers = passes.receiver_mask(ids)
    full = passes.shadow_mask("full", ids)
    differing = int(np.count_nonzero(full != passes.shadow_mask("culled", ids)))
    rays = ray_cast_shadows(passes, scene, casters, light, receivers)
    agree = float(np.count_nonzero((rays == full) & receivers)) / receivers.sum()
    print(f"{label}: {totals['receiver_pixels']} receiver pixels, {totals['shadowed_pixels']} shadowed, "
          f"differing {differing}; ray-cast agreement {100 * agree:.3f}%; fill {totals['fill_before']} -> "
          f"{totals['fill_after']} ({totals['fill_ratio']}x); culled {totals['culled_by']}")
    assert differing == 0 and totals["differing_pixels"] == 0
    assert totals["shadowed_pixels"] > 0
    assert agree >= 0.99
    return report


@pytest.mark.gl
@pytest.mark.parametrize("tiles, kind", [(1, "regular"), (3, "regular"), (1, "fitted")])
def test_room_directional(gl_ctx, sample_scenes: Path, tiles: int, kind: str) -> None:
    scene = load_scene(sample_scenes / "room.gltf")
    light = Light.directional(cull.DEFAULT_LIGHT_DIRECTION)
    casters = [n for n in scene.object_names() if n not in ("floor", "wall_back", "wall_left")]
    result, passes, ids, objs = run_cull(gl_ctx, scene, light, ["floor", "wall_*"], casters, tiles=tiles, kind=kind)
    report = check_shadows(scene, light, result, passes, ids, objs, f"room, {kind} receiver grid, tiles {tiles}")
    assert report["receiver_map"]["mode"] == ("conservative" if kind == "regular" else "surface")
    verdict = {c["name"]: c for c in report["casters"]}
    for far in ("balloon", "satellite"):
        assert verdict[far]["status"] == "culled" and verdict[far]["rule"] in ("a", "c")
    for near in ("table", "chair", "crate_0"):
        assert verdict[near]["status"] == "kept" and verdict[near]["polygons_after"] > 0
    assert report["totals"]["fill_ratio"] > 1.0


@pytest.mark.gl
def test_room_point_light_all_objects(gl_ctx, sample_scenes: Path) -> None:
    scene = load_scene(sample_scenes / "room.gltf")
    light = Light.point((1.5, 6.0, 1.0))
    camera = Camera.framing(scene.select(["floor", "wall_*"]).used_vertices(), 160, 120)
    # every object both casts and receives (except the far ones, which the light frustum cannot hold)
    near = [n for n in scene.object_names() if n not in ("balloon", "satellite")]
    result, passes, ids, objs = run_cull(gl_ctx, scene, light, near, None, camera=camera)
    report = check_shadows(scene, light, result, passes, ids, objs, "room, point light")
    assert report["receiver_map"]["mode"] == "surface" and report["receiver_map"]["footprint_dilation"] == 1


@pytest.mark.gl
def test_many_casters_fill_drops_at_least_twice(gl_ctx) -> None:
    scene = caster_field(300, 120.0, seed=0)
    light = Light.directional((0.35, -1.0, 0.25))
    camera = Camera(np.array([-20.0, 25.0, 35.0]), np.array([-25.0, 0.0, -10.0]), fov=50, width=240, height=180)
    casters = [n for n in scene.object_names() if n != "floor"]
    result, passes, ids, objs = run_cull(gl_ctx, scene, light, ["floor"], casters, camera=camera, resolution=384)
    report = check_shadows(scene, light, result, passes, ids, objs, "300 casters")
    totals = report["totals"]
    assert totals["fill_ratio"] >= 2.0
    verdict = {c["name"]: c for c in report["casters"]}
    assert all(verdict[f"under_roof_{k}"]["rule"] == "b" for k in range(4))
    assert verdict["roof"]["status"] == "kept"
    assert totals["culled_by"]["c"] > 0


# -- CLI -----------------------------------------------------------------------------------------


ROOM_ARGS = ["--receivers", "floor,wall_*", "--casters", "table,lamp,chair,crate_*,balloon,satellite",
             "--size", "200", "150"]


@pytest.mark.gl
def test_cli_outputs(invoke, sample_scenes: Path, tmp_path: Path, gl_ctx) -> None:
    scene = sample_scenes / "room.gltf"
    out = {k: tmp_path / v for k, v in (("report", "cull.json"), ("ply", "volumes.ply"), ("render", "shadows.png"),
                                        ("full", "full.png"))}
    result = invoke("cull", scene, *ROOM_ARGS, "--report", out["report"], "--volumes", out["ply"],
                    "--render", out["render"], "--render-full", out["full"], "--json")
    assert result.exit_code == 0, result.output
    printed = json.loads(result.stdout)
    saved = json.loads(out["report"].read_text())
    assert printed["totals"] == saved["totals"]
    totals = saved["totals"]
    assert totals["differing_pixels"] == 0 and totals["casters"] == 9
    assert totals["fill_after"] < totals["fill_before"]
    assert "0 differ" in result.stderr
    kept = [c for c in saved["casters"] if c["status"] == "kept"]
    for c in saved["casters"]:
        assert (c["rule"] is None) == (c["status"] == "kept")
        if c["status"] == "culled":
            assert c["polygons_after"] == 0 and c["fill_after"] == 0 and c["reason"]
        else:
            assert c["polygons_after"] > 0 and c["fill_before"] > 0
    # the same image with and without culling and clamping
    a, b = np.asarray(Image.open(out["render"])), np.asarray(Image.open(out["full"]))
    assert a.shape == (150, 200, 3) and np.array_equal(a, b)
    # PLY: one object per kept caster, each closed (every edge cancels) with positive volume
    ply = out["ply"].read_bytes()
    header = ply[: ply.index(b"end_header")].decode()
    names = [line.split(" ", 3)[3] for line in header.splitlines() if line.startswith("comment caster")]
    assert names == [c["name"] for c in kept]
    mesh = trimesh.load(out["ply"], process=False)
    caster = np.asarray(mesh.metadata["_ply_raw"]["face"]["data"]["caster"]).reshape(-1)  # trimesh's raw PLY
    assert len(caster) == len(mesh.faces) and set(caster.tolist()) == set(range(len(kept)))
    for k, c in enumerate(kept):
        faces = mesh.faces[caster == k]
        assert len(faces) == c["polygons_after"]
        assert directed_edge_balance(faces, mesh.vertices) == 0
        part = trimesh.Trimesh(mesh.vertices, faces, process=False)
        assert part.volume > 0


@pytest.mark.gl
def test_cli_obj_volumes_and_tiles(invoke, sample_scenes: Path, tmp_path: Path, gl_ctx) -> None:
    target = tmp_path / "volumes.obj"
    result = invoke("cull", sample_scenes / "room.gltf", *ROOM_ARGS, "--tiles", "2", "--volumes", target, "--json")
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["tiles"] == 2 and report["totals"]["differing_pixels"] == 0
    objects: dict[str, int] = {}
    current = None
    for line in target.read_text().splitlines():  # o NAME, then its v and f lines
        if line.startswith("o "):
            current = line[2:].strip()
            objects[current] = 0
        elif line.startswith("f ") and current is not None:
            objects[current] += 1
    kept = {c["name"]: c["polygons_after"] for c in report["casters"] if c["status"] == "kept"}
    assert objects == kept
    table = next(c for c in report["casters"] if c["name"] == "table")
    assert len(table["pieces"]) > 1 and table["intervals"] is None


@pytest.mark.gl
def test_cli_slicemap_round_trip(invoke, sample_scenes: Path, tmp_path: Path, gl_ctx) -> None:
    saved = tmp_path / "receivers.npy"  # (.exr works the same; .npy keeps this test off the EXR header)
    first = invoke("cull", sample_scenes / "room.gltf", *ROOM_ARGS, "--save-slicemap", saved, "--json")
    assert first.exit_code == 0, first.output
    again = invoke("cull", sample_scenes / "room.gltf", *ROOM_ARGS, "--slicemap", saved, "--json")
    assert again.exit_code == 0, again.output
    assert json.loads(first.stdout)["totals"] == json.loads(again.stdout)["totals"]
    other = invoke("cull", sample_scenes / "room.gltf", *ROOM_ARGS, "--slicemap", saved, "--light-dir", "0", "-1", "0")
    assert other.exit_code == 1 and "not made from this light" in other.stderr
    wrong = invoke("cull", sample_scenes / "room.gltf", "--receivers", "floor", "--slicemap", saved)
    assert wrong.exit_code == 1 and "pass the same --receivers" in wrong.stderr


def test_cli_help(invoke) -> None:
    result = invoke("cull", "--help")
    assert result.exit_code == 0
    for phrase in ("--light-dir", "--light-pos", "--tiles", "--render-full", "Culling rules"):
        assert phrase in result.output


@pytest.mark.parametrize("args, code, phrase", [
    (["--light-dir", "0", "-1", "0", "--light-pos", "0", "5", "0"], 2, "not both"),
    (["--light-dir", "0", "0", "0"], 2, "zero vector"),
    (["--volumes", "v.stl"], 2, ".ply or .obj"),
    (["--render", "r.bmp"], 2, ".png, .jpg, .jpeg"),  # .jpg is a picture too (issue 15)
    (["--tiles", "0"], 2, "positive integer"),
    (["--slicemap", "a.exr", "--save-slicemap", "b.exr"], 2, "--save-slicemap"),
])
def test_cli_usage_errors(invoke, sample_scenes: Path, tmp_path: Path, args: list, code: int, phrase: str) -> None:
    result = invoke("cull", sample_scenes / "room.gltf", *[str(tmp_path / a) if a.endswith((".stl", ".bmp")) else a for a in args])
    assert result.exit_code == code, result.output
    assert phrase in result.stderr


def test_cli_unknown_receivers_and_missing_folder(invoke, sample_scenes: Path, tmp_path: Path) -> None:
    result = invoke("cull", sample_scenes / "room.gltf", "--receivers", "ceiling*")
    assert result.exit_code == 2 and "no object matches --receivers ceiling*" in result.stderr
    result = invoke("cull", sample_scenes / "room.gltf", "--report", tmp_path / "missing" / "r.json")
    assert result.exit_code == 1 and "does not exist" in result.stderr
