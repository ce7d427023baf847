"""Animated effects (issue 17): ``shadow`` and ``refract`` with --time/--frames, and a glTF light
(KHR_lights_punctual) on an animated node with --light-from-scene.

Oracle: each frame's picture against the picture of that frame's mesh posed by the reference
evaluator (tests/anim_reference.py, no slicemap code), written as an OBJ (17 significant
digits) and rendered as a static scene with the sequence's shared light grid box and camera.
The two poses differ only in float rounding (~1e-16), so the pictures are compared with a
tolerance: at most 0.5% of the pixels may differ (a voxel or a pixel edge on a tie), by any
amount; in practice they are byte-identical.
"""
from __future__ import annotations

import base64
import json
import math

import numpy as np
import pytest

from anim_reference import interpolate, posed, rotate
from anim_scenes import animated_gltf, box

GREY = {"pbrMetallicRoughness": {"baseColorFactor": [0.8, 0.8, 0.8, 1.0]}}  # = an OBJ without .mtl
SMALL = ("--size", "80", "60", "--samples", "1")


def _append_mesh(doc, vertices, faces, name, **node):
    """A static mesh node (its own data: URI buffer) added to the scene."""
    data = np.ascontiguousarray(vertices, "<f4").tobytes()
    index = np.ascontiguousarray(faces.ravel(), "<u4").tobytes()
    doc["buffers"].append({"byteLength": len(data) + len(index),
                           "uri": "data:application/octet-stream;base64," + base64.b64encode(data + index).decode()})
    b = len(doc["buffers"]) - 1
    doc["bufferViews"] += [{"buffer": b, "byteOffset": 0, "byteLength": len(data)},
                           {"buffer": b, "byteOffset": len(data), "byteLength": len(index)}]
    v = len(doc["bufferViews"])
    doc["accessors"] += [{"bufferView": v - 2, "componentType": 5126, "count": len(vertices), "type": "VEC3",
                          "min": vertices.min(0).tolist(), "max": vertices.max(0).tolist()},
                         {"bufferView": v - 1, "componentType": 5125, "count": faces.size, "type": "SCALAR"}]
    a = len(doc["accessors"])
    doc["meshes"].append({"primitives": [{"attributes": {"POSITION": a - 2}, "indices": a - 1}]})
    doc["nodes"].append(dict({"name": name, "mesh": len(doc["meshes"]) - 1}, **node))
    doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 1)


def _with_ground(doc):
    _append_mesh(doc, *box([-3.0, -0.8, -2.0], [3.0, -0.7, 2.0]), "ground")
    doc["materials"] = [GREY]
    for mesh in doc["meshes"]:
        for prim in mesh["primitives"]:
            prim["material"] = 0


def _rigid_only(doc):
    """Only the rigid box (STEP translation, CUBICSPLINE rotation) and the ground."""
    _with_ground(doc)
    for node in (doc["nodes"][1], doc["nodes"][4]):  # the skinned tube and the morphed box go
        for key in ("mesh", "skin", "weights"):
            node.pop(key, None)
    anim = doc["animations"][0]
    anim["channels"] = [c for c in anim["channels"] if c["target"]["node"] == 0]


def _face_counts(scene):
    """Triangles per mesh node in node order (posed()'s order), from the glTF JSON."""
    doc = json.loads(open(scene).read())
    return [sum(doc["accessors"][p["indices"]]["count"] // 3 for p in doc["meshes"][n["mesh"]]["primitives"])
            for n in doc["nodes"] if "mesh" in n]


def _write_obj(path, vertices, faces, counts=None):
    """An OBJ of the posed mesh, one object ('o') per mesh node when ``counts`` gives their faces."""
    counts = counts or [len(faces)]
    with open(path, "w") as fp:
        fp.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in vertices)
        start = 0
        for k, count in enumerate(counts):
            fp.write(f"o part{k}\n")
            fp.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces[start:start + count])
            start += count
    return path


def _pixels(path):
    from PIL import Image

    with Image.open(path) as img:
        return np.asarray(img.convert("RGB"))


def _assert_same_picture(got, expected):
    a, b = _pixels(got), _pixels(expected)
    assert a.shape == b.shape
    differ = np.any(a != b, axis=2).mean()
    assert differ <= 0.005, (got, differ)


def _corners(bounds):
    lo, hi = np.asarray(bounds)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


@pytest.mark.slow
def test_shadow_frames_equal_the_posed_mesh_rendered_statically(tmp_path, invoke, monkeypatch):
    from PIL import Image

    from slicemap_cli.effects.shadow import run_shadow

    monkeypatch.chdir(tmp_path)
    scene = animated_gltf(tmp_path / "gen.gltf", _with_ground)
    result = invoke("shadow", scene, "--frames", "0:36:12f", "--light-resolution", "64", *SMALL,
                    "-o", "gen.png", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output[result.output.index("{"):])
    assert [f["file"] for f in doc["frames"]] == ["gen_0000.png", "gen_0012.png", "gen_0024.png", "gen_0036.png"]
    assert doc["animated"] and doc["fps"] == pytest.approx(2.0)
    with Image.open("gen.png") as animation:
        assert animation.format == "PNG" and animation.n_frames == 4
    grids = {json.dumps(f["run"]["light_grid"], sort_keys=True) for f in doc["frames"]}
    cameras = {json.dumps(f["run"]["camera"], sort_keys=True) for f in doc["frames"]}
    assert len(grids) == 1 and len(cameras) == 1  # one light grid and one camera for the sequence
    _assert_resident(doc, 4)
    assert doc["resident"]["camera_frames"] == 4  # the camera pass's corners built on the GPU too
    camera = doc["frames"][0]["run"]["camera"]
    pictures = []
    for frame in doc["frames"]:
        obj = _write_obj(tmp_path / f"posed_{frame['frame']}.obj", *posed(scene, frame["time"]), _face_counts(scene))
        static = tmp_path / f"static_{frame['frame']}.png"
        run_shadow(str(obj), str(static), light_resolution=64, light_fit="scene", cover=_corners(doc["bounds"]),
                   eye=camera["eye"], look_at=camera["look_at"], size=(80, 60), samples=1)
        _assert_same_picture(frame["file"], static)
        pictures.append(_pixels(frame["file"]))
    assert any(not np.array_equal(pictures[0], p) for p in pictures[1:])  # it moves
    # one pose: the posed scene rendered exactly as the static command renders it
    one = invoke("shadow", scene, "--time", "0.7", *SMALL, "-o", "one.png")
    assert one.exit_code == 0, one.output
    _write_obj(tmp_path / "at07.obj", *posed(scene, 0.7), _face_counts(scene))
    static = invoke("shadow", "at07.obj", *SMALL, "-o", "at07.png")
    assert static.exit_code == 0, static.output
    _assert_same_picture("one.png", "at07.png")


def _assert_resident(doc, frames):
    """Every frame's voxels came from the resident rig: per frame only matrices and weights went up."""
    resident = doc["resident"]
    assert resident["frames"] == frames, resident
    assert 0 < resident["bytes_per_frame"] < resident["bytes_once"], resident


@pytest.mark.parametrize("backend,scan,kind", [("gl", "compute", "regular"), ("gl", "raster", "regular"),
                                               ("cpu", None, "regular"), ("gl", "raster", "fitted")])
def test_refract_frames_of_rigid_motion_equal_static_renders(tmp_path, invoke, monkeypatch, backend, scan, kind):
    from slicemap_cli.effects.refract import run_refract

    monkeypatch.chdir(tmp_path)
    if scan:
        monkeypatch.setenv("SLICEMAP_GL_SCAN", scan)
    scene = animated_gltf(tmp_path / "rigid.gltf", _rigid_only)
    result = invoke("refract", scene, "--frames", "0.2:1.7:0.75", "-r", "32", *SMALL, "-o", "rigid.png",
                    "--backend", backend, "--grid", kind, "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output[result.output.index("{"):])
    if backend == "gl":
        _assert_resident(doc, 3)
    else:  # numba poses the solid on the CPU (nothing goes up for it); no frame takes the static route
        assert doc["resident"]["frames"] == 3
    # the camera pass's triangles and normals came from the resident rig too: per frame only
    # the matrix table (3x4 float32 per slot; a rigid scene has no morph weights) of the camera's
    # pose pass and (GL) the solid's, with a 24-byte box reset where the GPU reduces the box
    # (fitted): fewer bytes than one frame's corners would be (72 per triangle)
    from slicemap_cli.scene.rig import load_rig

    table, resident = 48 * len(load_rig(scene).slots), doc["resident"]
    assert resident["camera_frames"] == 3, resident
    assert table <= resident["bytes_per_frame"] <= 2 * table + 24 < 72 * 24, resident
    assert [f["file"] for f in doc["frames"]] == ["rigid_0000.png", "rigid_0001.png", "rigid_0002.png"]
    from PIL import Image

    with Image.open("rigid.png") as animation:
        assert animation.format == "PNG" and animation.n_frames == 3
    # one grid for the sequence (fitted: each frame's solid fitted on that one grid, as its static render is)
    assert len({json.dumps({k: v for k, v in f["run"]["grid"].items() if k != "fitted"}, sort_keys=True)
                for f in doc["frames"]}) == 1
    for frame in doc["frames"]:
        obj = _write_obj(tmp_path / f"rigid_{frame['frame']}.obj", *posed(scene, frame["time"]), _face_counts(scene))
        static = tmp_path / f"static_{frame['frame']}.png"
        run_refract(str(obj), str(static), resolution=32, bounds=np.asarray(doc["bounds"]), size=(80, 60),
                    samples=1, backend=backend, grid_kind=kind)
        _assert_same_picture(frame["file"], static)


@pytest.mark.parametrize("backend", ["gl", "cpu"])
def test_refract_camera_pass_from_the_resident_rig_matches_the_posed_scene(tmp_path, gl_ctx, backend):
    """The GPU-built corners (world position, smooth normal) of each frame against the static
    render's upload (float64 posing, trimesh's angle-weighted normals, cast to float32), on a
    scene whose node mirrors in some frames (winding reversed) and squashes to 2% in x: float32
    posing and normals, so within 1e-6 of the scene's size and 1e-5 per normal component."""
    from test_anim_topology import TIMES, _scene

    from slicemap_cli.effects.refract.render import vertex_normals
    from slicemap_cli.effects.sequence.effects import ResidentSurface, ResidentVoxels
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene.rig import load_rig

    rig = load_rig(_scene(tmp_path / "mirror.gltf"))
    resident = ResidentVoxels(rig, backend, gl_ctx)
    surface = ResidentSurface(resident)
    try:
        for t in TIMES:
            resident.pose = rig.pose(t, 0)
            scene = rig.scene_at(resident.pose)
            resident.grid = Grid.for_bounds(scene.bounds(), axis="z", resolution=32)
            buffer = surface(gl_ctx, scene)
            assert buffer is not None and surface(gl_ctx, scene) is buffer  # built once per frame
            got = np.frombuffer(buffer.read(), np.float32).reshape(-1, 6)
            corners = scene.faces.reshape(-1)
            want = np.hstack([scene.vertices[corners], vertex_normals(scene)[corners]]).astype(np.float32)
            assert np.abs(got[:, :3] - want[:, :3]).max() <= 1e-6 * np.abs(scene.vertices).max(), t
            assert np.abs(got[:, 3:] - want[:, 3:]).max() <= 1e-5, t
        assert surface.summary()["camera_frames"] == len(TIMES)
        part = scene.select(["band*"])  # not the whole rig: the caller uploads the posed scene's own
        assert len(part.faces) < len(rig.faces) and surface(gl_ctx, part) is None
    finally:
        surface.release()
        resident.release()


def _light_scene(doc, kind="directional"):
    """The ground scene plus a KHR_lights_punctual light on a node turning about y (LINEAR)."""
    _with_ground(doc)
    half = math.sqrt(0.5)
    tilt = [math.sin(-0.6), 0.0, 0.0, math.cos(-0.6)]  # -Z tilted down by 1.2 rad about x
    doc["extensions"] = {"KHR_lights_punctual": {"lights": [{"type": kind, "name": "sun",
                                                             "spot": {"outerConeAngle": 0.7}}]}}
    doc.setdefault("extensionsUsed", []).append("KHR_lights_punctual")
    doc["nodes"].append({"name": "sun", "translation": [0.5, 4.0, 3.0], "rotation": [0, 0, 0, 1],
                         "children": [len(doc["nodes"]) + 1]})
    doc["nodes"].append({"name": "tilt", "rotation": tilt, "extensions": {"KHR_lights_punctual": {"light": 0}}})
    doc["scenes"][0]["nodes"].append(len(doc["nodes"]) - 2)
    keys = np.array([[0, 0, 0, 1], [0, half, 0, half], [0, 1, 0, 0], [0, half, 0, -half]], float)
    times = np.array([0.0, 0.5, 1.0, 2.0])
    data = times.astype("<f4").tobytes() + keys.astype("<f4").tobytes()
    doc["buffers"].append({"byteLength": len(data),
                           "uri": "data:application/octet-stream;base64," + base64.b64encode(data).decode()})
    b = len(doc["buffers"]) - 1
    doc["bufferViews"] += [{"buffer": b, "byteOffset": 0, "byteLength": 16},
                           {"buffer": b, "byteOffset": 16, "byteLength": 64}]
    v = len(doc["bufferViews"])
    doc["accessors"] += [{"bufferView": v - 2, "componentType": 5126, "count": 4, "type": "SCALAR",
                          "min": [0.0], "max": [2.0]},
                         {"bufferView": v - 1, "componentType": 5126, "count": 4, "type": "VEC4"}]
    a = len(doc["accessors"])
    anim = doc["animations"][0]
    anim["samplers"].append({"input": a - 2, "output": a - 1, "interpolation": "LINEAR"})
    anim["channels"].append({"sampler": len(anim["samplers"]) - 1,
                             "target": {"node": len(doc["nodes"]) - 2, "path": "rotation"}})
    return keys, times, tilt


def _reference_light_direction(keys, times, tilt, t):
    q = interpolate(times, keys, "LINEAR", t, True)
    return rotate(q, rotate(tilt, np.array([0.0, 0.0, -1.0])))


@pytest.mark.parametrize("scan", ["compute", "raster"])
def test_light_from_scene_moves_with_its_animated_node(tmp_path, invoke, monkeypatch, scan):
    from slicemap_cli.effects.shadow import run_shadow

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SLICEMAP_GL_SCAN", scan)
    captured = {}
    scene = animated_gltf(tmp_path / "lit.gltf", lambda d: captured.setdefault("light", _light_scene(d)))
    result = invoke("shadow", scene, "--frames", "0:1.5:0.5", "--light-from-scene", "--light-resolution", "64",
                    *SMALL, "-o", "lit.png", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output[result.output.index("{"):])
    camera = doc["frames"][0]["run"]["camera"]
    _assert_resident(doc, 4)  # a light grid per frame (the light turns), the rig resident
    assert len({json.dumps(f["run"]["light_grid"], sort_keys=True) for f in doc["frames"]}) == 4
    directions = []
    for frame in doc["frames"]:
        light = frame["run"]["light"]
        expected = _reference_light_direction(*captured["light"], frame["time"])
        assert light["kind"] == "directional"
        assert np.allclose(light["direction"], expected, atol=1e-9), (frame["time"], light, expected)
        directions.append(expected)
        # the frame equals the posed mesh lit statically along the reference's direction
        obj = _write_obj(tmp_path / f"lit_{frame['frame']}.obj", *posed(scene, frame["time"]), _face_counts(scene))
        static = tmp_path / f"static_{frame['frame']}.png"
        run_shadow(str(obj), str(static), light_dir=expected, light_resolution=64, light_fit="scene",
                   cover=_corners(doc["bounds"]), eye=camera["eye"], look_at=camera["look_at"], size=(80, 60),
                   samples=1)
        _assert_same_picture(frame["file"], static)
    a, b = (np.array([d[0], d[2]]) / np.hypot(d[0], d[2]) for d in (directions[0], directions[-1]))
    assert np.degrees(np.arccos(np.clip(np.dot(a, b), -1, 1))) > 90  # it turned about y


@pytest.mark.parametrize("scan", ["compute", "raster"])
def test_spot_light_frames_are_resident_on_their_perspective_grid(tmp_path, invoke, monkeypatch, scan):
    """A spot light's light grid is a perspective one: its frames come from the resident rig too
    (the pose pass divides) and equal the posed mesh rendered statically."""
    from slicemap_cli.effects.shadow import run_shadow

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SLICEMAP_GL_SCAN", scan)
    scene = animated_gltf(tmp_path / "spot.gltf", _with_ground)
    light = ("--light-pos", "1.5", "5", "3", "--light-target", "0", "0", "0")
    result = invoke("shadow", scene, "--frames", "0:36:18f", *light, "--light-resolution", "48", *SMALL,
                    "-o", "spot.png", "--json")
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output[result.output.index("{"):])
    assert doc["frames"][0]["run"]["light"]["kind"] == "spot"
    _assert_resident(doc, 3)
    assert doc["resident"]["camera_frames"] == 3
    camera = doc["frames"][0]["run"]["camera"]
    for frame in doc["frames"]:
        obj = _write_obj(tmp_path / f"spot_{frame['frame']}.obj", *posed(scene, frame["time"]), _face_counts(scene))
        static = tmp_path / f"static_{frame['frame']}.png"
        run_shadow(str(obj), str(static), light_pos=(1.5, 5, 3), light_target=(0, 0, 0), light_resolution=48,
                   light_fit="scene", cover=_corners(doc["bounds"]), eye=camera["eye"], look_at=camera["look_at"],
                   size=(80, 60), samples=1)
        _assert_same_picture(frame["file"], static)


def test_light_from_scene_spot_and_point_at_one_time(tmp_path, invoke, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for kind in ("spot", "point"):
        scene = animated_gltf(tmp_path / f"{kind}.gltf", lambda d, k=kind: _light_scene(d, k))
        result = invoke("shadow", scene, "--time", "0.5", "--light-from-scene", "--light-resolution", "32",
                        *SMALL, "-o", f"{kind}.png", "--json")
        assert result.exit_code == 0, result.output
        light = json.loads(result.output[result.output.index("{"):])["light"]
        assert light["kind"] == "spot" and np.allclose(light["position"], [0.5, 4.0, 3.0])
        if kind == "spot":  # the square frustum round the outer cone, along the node's -Z
            assert light["fov"] == pytest.approx(2 * math.degrees(0.7))
            axis = np.asarray(light["target"]) - np.asarray(light["position"])
            keys, times, tilt = _light_scene(json.loads((tmp_path / "spot.gltf").read_text()))
            assert np.allclose(axis / np.linalg.norm(axis), _reference_light_direction(keys, times, tilt, 0.5))


def test_animated_effects_bad_input_is_one_line(tmp_path, invoke, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scene = animated_gltf(tmp_path / "gen.gltf", _with_ground)
    cases = [
        (("refract", scene, "--time", "0.5", "-o", "r.png"), 1, "rigid motion only"),
        (("shadow", scene, "--time", "0.5", "--light-from-scene", "-o", "s.png"), 1, "KHR_lights_punctual"),
        (("shadow", scene, "--frames", "0:1:0.5", "--maps", "m.exr", "-o", "s.png"), 2, "--maps goes with one pose"),
        (("shadow", scene, "--frames", "0:1:0.5", "-o", "s.jpg"), 2, ".png (APNG) or .gif"),
        (("shadow", scene, "--frames", "0:1:0.5", "--light-fit", "shadows", "-o", "s.png"), 2, "--light-fit scene"),
        (("shadow", scene, "--time", "1", "--light-from-scene", "--light-dir", "0", "-1", "0", "-o", "s.png"), 2,
         "--light-from-scene"),
        (("refract", scene, "--frames", "0:1:0.5", "--slicemap", "x.exr", "-o", "r.png"), 2, "--slicemap"),
        (("shadow", scene, "--time", "0.5", "--animation", "nope", "-o", "s.png"), 1, "no animation 'nope'"),
    ]
    _write_obj(tmp_path / "static.obj", *box([0, 0, 0], [1, 1, 1]))
    cases.append((("shadow", "static.obj", "--time", "0.5", "-o", "s.png"), 1, "needs a glTF scene"))
    for args, code, message in cases:
        result = invoke(*args)
        assert result.exit_code == code, (args, result.output)
        assert message in result.output and "Traceback" not in result.output, (args, result.output)
    assert not list(tmp_path.glob("*.png"))
