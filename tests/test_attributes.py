"""voxelize --attributes: colour, material and normal per voxel (issue 19).

The oracles here share no code with the library: the checkerboard's expected texel, the
barycentric colours, sRGB encoding, the record order and the file layouts are all derived in
this file from the specs (glTF 2.0, docs/FORMAT.md section 7), and the exports are read back by
pyvox, midvoxio, plyfile and numpy.
"""
from __future__ import annotations

import base64
import io
import json
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = next((p for p in (REPO.parent / "shared" / "scenes", REPO.parent.parent / "shared" / "scenes")
               if p.is_dir()), None)


# -- independent helpers -------------------------------------------------------------------

def srgb8(linear):
    c = np.clip(np.asarray(linear, dtype=np.float64), 0, 1)
    return np.round(255 * np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)).astype(int)


def png_bytes(rgba: np.ndarray) -> bytes:
    """A PNG written by hand (no Pillow): 8-bit RGBA, filter 0 per row."""
    h, w, _ = rgba.shape
    raw = b"".join(b"\x00" + rgba[y].astype(np.uint8).tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def huge_png_header(w: int, h: int) -> bytes:
    """A PNG that claims w x h pixels but holds almost nothing (a decompression bomb's header)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


def write_gltf(folder: Path, positions, uvs=None, colors=None, image: str | None = None,
               nearest: bool = False, factor=(1, 1, 1, 1), name: str = "scene.gltf") -> Path:
    """A one-primitive glTF (indices-free triangles) with an optional texture file ``image``."""
    positions = np.asarray(positions, np.float32)
    blobs, attributes, views, accessors = [], {}, [], []

    def add(array: np.ndarray, kind: str) -> int:
        offset = sum(len(b) for b in blobs)
        data = np.ascontiguousarray(array, np.float32).tobytes()
        blobs.append(data)
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data)})
        acc = {"bufferView": len(views) - 1, "componentType": 5126, "count": len(array), "type": kind}
        if kind == "VEC3" and len(accessors) == 0:
            acc["min"] = positions.min(axis=0).tolist()
            acc["max"] = positions.max(axis=0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    attributes["POSITION"] = add(positions, "VEC3")
    if uvs is not None:
        attributes["TEXCOORD_0"] = add(np.asarray(uvs), "VEC2")
    if colors is not None:
        attributes["COLOR_0"] = add(np.asarray(colors), "VEC4")
    buffer = b"".join(blobs)
    pbr = {"baseColorFactor": list(factor)}
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
           "nodes": [{"mesh": 0, "name": "thing"}],
           "meshes": [{"primitives": [{"attributes": attributes, "material": 0}]}],
           "materials": [{"name": "paint", "pbrMetallicRoughness": pbr}],
           "buffers": [{"byteLength": len(buffer),
                        "uri": "data:application/octet-stream;base64," + base64.b64encode(buffer).decode()}],
           "bufferViews": views, "accessors": accessors}
    if image is not None:
        pbr["baseColorTexture"] = {"index": 0}
        doc["textures"] = [{"source": 0, "sampler": 0}]
        doc["images"] = [{"uri": image}]
        doc["samplers"] = [{"magFilter": 9728 if nearest else 9729, "wrapS": 33071, "wrapT": 33071}]
    path = folder / name
    path.write_text(json.dumps(doc))
    return path


def records_in_order(words: np.ndarray) -> np.ndarray:
    """(N, 3) (i, j, k) in the documented record order: rows j, then columns i, then k."""
    q, h, w = words.shape
    out = []
    for j in range(h):
        for i in range(w):
            for k in range(q * 32):
                if (int(words[k // 32, j, i]) >> (k % 32)) & 1:
                    out.append((i, j, k))
    return np.array(out, dtype=np.int64).reshape(-1, 3)


def quad_front(z: float) -> np.ndarray:
    """The square [0,1]^2 at depth z as two triangles, glTF UV u = x, v = 1 - y."""
    p = np.array([[0, 0, z], [1, 0, z], [1, 1, z], [0, 0, z], [1, 1, z], [0, 1, z]], np.float64)
    return p


CHECKER = 8  # texels per side


def checker() -> np.ndarray:
    """8 x 8 texels, row 0 at the image top: texel (tx, ty) red where tx + ty is even, else blue."""
    img = np.zeros((CHECKER, CHECKER, 4), np.uint8)
    ty, tx = np.mgrid[0:CHECKER, 0:CHECKER]
    even = (tx + ty) % 2 == 0
    img[even] = (255, 0, 0, 255)
    img[~even] = (0, 0, 255, 255)
    return img


def voxelize_cli(invoke, scene: Path, out: Path, *args: str):
    return invoke("voxelize", scene, "-o", out, "--backend", "cpu", *args)


# -- analytic ------------------------------------------------------------------------------

@pytest.mark.parametrize("nearest", [True, False])
def test_checkerboard_texel_under_each_voxel_centre(tmp_path, invoke, nearest):
    from slicemap_cli.formats import read

    (tmp_path / "checker.png").write_bytes(png_bytes(checker()))
    pos = quad_front(0.0)
    uv = np.stack([pos[:, 0], 1.0 - pos[:, 1]], axis=1)
    scene = write_gltf(tmp_path, pos, uvs=uv, image="checker.png", nearest=nearest)
    result = voxelize_cli(invoke, scene, tmp_path / "c.npy", "--bounds", "0", "0", "0", "1", "1", "1",
                          "-r", "32", "--attributes", "color")
    assert result.exit_code == 0, result.output
    sm = read(tmp_path / "c.npy")
    ijk = records_in_order(sm.words)
    assert len(ijk) == 32 * 32 and np.all(ijk[:, 2] == 0)
    u = (ijk[:, 0] + 0.5) / 32
    v = 1.0 - (ijk[:, 1] + 0.5) / 32
    colors = sm.attributes.color.astype(int)
    img = checker().astype(np.float64) / 255.0
    if nearest:
        expected = (checker()[(v * CHECKER).astype(int), (u * CHECKER).astype(int)]).astype(int)
        assert np.array_equal(colors, expected)
        return
    # bilinear between texel centres in linear light (clamped at the border), sRGB stored
    lin = np.where(img <= 0.04045, img / 12.92, ((img + 0.055) / 1.055) ** 2.4)
    fx, fy = u * CHECKER - 0.5, v * CHECKER - 0.5
    x0, y0 = np.floor(fx).astype(int), np.floor(fy).astype(int)
    ax, ay = (fx - x0)[:, None], (fy - y0)[:, None]
    cx = lambda x: np.clip(x, 0, CHECKER - 1)  # noqa: E731
    texel = lambda x, y: lin[cx(y), cx(x)]  # noqa: E731
    blend = ((1 - ay) * ((1 - ax) * texel(x0, y0) + ax * texel(x0 + 1, y0))
             + ay * ((1 - ax) * texel(x0, y0 + 1) + ax * texel(x0 + 1, y0 + 1)))
    assert np.abs(colors[:, :3] - srgb8(blend[:, :3])).max() <= 1
    # the texel under the centre dominates: red stays redder than blue there, and vice versa
    under = checker()[(v * CHECKER).astype(int), (u * CHECKER).astype(int)].astype(int)
    assert np.all((colors[:, 0] > colors[:, 2]) == (under[:, 0] > under[:, 2]))


def test_vertex_colours_interpolate_barycentrically(tmp_path, invoke):
    from slicemap_cli.formats import read

    pos = np.array([[0, 0, 0.5], [1, 0, 0.5], [0, 1, 0.5]], np.float64)
    cols = np.array([[1, 0, 0, 1], [0, 1, 0, 0.5], [0, 0, 1, 0]], np.float64)
    scene = write_gltf(tmp_path, pos, colors=cols, factor=(1, 1, 1, 1))
    result = voxelize_cli(invoke, scene, tmp_path / "t.exr", "--bounds", "0", "0", "0", "1", "1", "1",
                          "-r", "32", "--attributes", "color,normal,material")
    assert result.exit_code == 0, result.output
    sm = read(tmp_path / "t.exr")
    ijk = records_in_order(sm.words)
    x, y = (ijk[:, 0] + 0.5) / 32, (ijk[:, 1] + 0.5) / 32
    bary = np.stack([1 - x - y, x, y], axis=1)
    expected = bary @ cols
    got = sm.attributes.color.astype(int)
    assert np.abs(got[:, :3] - srgb8(expected[:, :3])).max() <= 1
    assert np.abs(got[:, 3] - np.round(255 * expected[:, 3])).max() <= 1
    assert np.allclose(sm.attributes.normal, [0, 0, 1], atol=1e-6)
    assert set(sm.attributes.material.tolist()) == {0} and sm.attributes.materials[0] == "paint"
    assert np.all(sm.attributes.coverage == 1)


def test_majority_ties_go_to_the_lower_material():
    from slicemap_cli.voxelize.attributes import majority

    rec = np.array([0, 0, 1, 1, 1, 2, 2, 2, 2])
    mat = np.array([3, 1, 2, 2, 0, 5, 4, 5, 4], np.int32)
    assert majority(rec, mat, 4).tolist() == [1, 2, 4, 0xFFFFFFFF]


# -- files ---------------------------------------------------------------------------------

def _duck(tmp_path, invoke, out: str, *extra: str):
    if SHARED is None:
        pytest.skip("../shared/scenes is not present")
    result = voxelize_cli(invoke, SHARED / "gltf" / "Duck.glb", tmp_path / out, "-r", "32",
                          "--attributes", "color,material,normal", *extra)
    assert result.exit_code == 0, result.output
    return tmp_path / out


def test_sparse_layout_in_npy_and_exr_as_documented(tmp_path, invoke):
    from slicemap_cli.formats import read

    npy = _duck(tmp_path, invoke, "d.npy")
    exr = _duck(tmp_path, invoke, "d.exr")
    side = json.loads((tmp_path / "d.npy.json").read_text())["attributes"]
    assert side["fields"] == ["offsets", "coverage", "color", "normal", "material"]
    words = np.load(npy)
    q, h, w = words.shape
    n = side["count"]
    data = (tmp_path / "d.npy.attrs").read_bytes()
    assert len(data) == 8 * h * w + n * (4 + 4 + 12 + 4)
    offsets = np.frombuffer(data, "<u8", h * w).reshape(h, w)
    counts = np.array([[sum(bin(int(words[qq, j, i])).count("1") for qq in range(q)) for i in range(w)]
                       for j in range(h)])
    assert np.array_equal(offsets.ravel(), np.concatenate([[0], np.cumsum(counts.ravel())[:-1]]))
    color = np.frombuffer(data, "u1", 4 * n, offset=8 * h * w + 4 * n).reshape(n, 4)
    a, b = read(npy), read(exr)
    assert np.array_equal(a.attributes.color, color)
    for field in ("coverage", "color", "normal", "material"):
        assert np.array_equal(getattr(a.attributes, field), getattr(b.attributes, field))
    assert a.attributes.materials == ["blinn3-fx", "default"]


def test_vox_palette_read_back_by_pyvox_and_midvoxio(tmp_path, invoke):
    pyvox = pytest.importorskip("pyvox.parser")
    midvoxio = pytest.importorskip("midvoxio.parser")
    from slicemap_cli.formats import read

    vox = _duck(tmp_path, invoke, "d.vox")
    sm = read(_duck(tmp_path, invoke, "d.exr"))
    colors = {tuple(c) for c in sm.attributes.color.tolist()}
    parsed = pyvox.VoxParser(str(vox)).parse()
    model = parsed.models[0]
    assert len(model.voxels) == sm.count()
    # MagicaVoxel's rule: index c (1..255) is the RGBA chunk's entry c - 1
    seen = {tuple(parsed.palette[v.c - 1]) for v in model.voxels}
    assert seen == colors  # at most 255 colours here: the palette is exact
    again = midvoxio.Parser(str(vox)).parse()
    palette = np.array(again.palettes[0])
    voxels = np.array(again.voxels[0])
    assert len(voxels) == sm.count()
    assert {tuple(c) for c in palette[voxels[:, 3] - 1].tolist()} == colors


def test_vox_palette_of_many_colours_is_quantized_with_its_error():
    from slicemap_cli.exchange.colors import palette

    rng = np.random.default_rng(3)
    colors = np.concatenate([rng.integers(0, 256, (3000, 3)), np.full((3000, 1), 255)], axis=1).astype(np.uint8)
    index, entries, error = palette(colors)
    assert len(entries) <= 255 and index.max() < len(entries)
    assert error["colors"] == len({tuple(c) for c in colors.tolist()})
    # independent CIE76 check of the reported mean error
    def lab(rgb):
        c = rgb / 255.0
        lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
        xyz = lin @ np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
                              [0.0193339, 0.1191920, 0.9503041]]).T / [0.95047, 1.0, 1.08883]
        f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
        return np.stack([116 * f[:, 1] - 16, 500 * (f[:, 0] - f[:, 1]), 200 * (f[:, 1] - f[:, 2])], axis=1)
    delta = np.linalg.norm(lab(colors[:, :3].astype(float)) - lab(entries[index, :3].astype(float)), axis=1)
    assert abs(delta.mean() - error["mean_delta_e"]) < 0.05 and delta.max() <= error["max_delta_e"] + 0.05
    assert error["mean_delta_e"] < 8.0  # 3000 random colours in 255 entries (6.1 here)


def test_ply_points_colours_read_back_by_plyfile(tmp_path, invoke):
    plyfile = pytest.importorskip("plyfile")
    from slicemap_cli.formats import read

    ply = _duck(tmp_path, invoke, "d.ply")
    sm = read(_duck(tmp_path, invoke, "d.exr"))
    vertex = plyfile.PlyData.read(str(ply))["vertex"]
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
    ijk, inside = sm.grid.voxel_of(xyz)
    assert inside.all()
    order = records_in_order(sm.words)
    lookup = {tuple(v): r for r, v in enumerate(order.tolist())}
    rec = np.array([lookup[tuple(v)] for v in ijk.tolist()])
    rgba = np.stack([vertex["red"], vertex["green"], vertex["blue"], vertex["alpha"]], axis=1)
    assert np.array_equal(rgba, sm.attributes.color[rec])
    assert np.array_equal(vertex["material"], sm.attributes.material[rec].astype(np.int64))


def test_npz_rgba_and_labels(tmp_path, invoke):
    from slicemap_cli.formats import read

    z = np.load(_duck(tmp_path, invoke, "d.npz"))
    sm = read(_duck(tmp_path, invoke, "d.exr"))
    occ = z["occupancy"]
    assert z["rgba"].shape == occ.shape + (4,) and z["labels"].shape == occ.shape
    assert np.array_equal(z["labels"] >= 0, occ)
    ijk = records_in_order(sm.words)
    assert np.array_equal(z["rgba"][ijk[:, 0], ijk[:, 1], ijk[:, 2]], sm.attributes.color)
    assert list(z["materials"]) == ["blinn3-fx", "default"]


def test_glb_box_mesh_has_the_voxel_colours(tmp_path, invoke):
    import trimesh

    from slicemap_cli.formats import read

    mesh = trimesh.load(_duck(tmp_path, invoke, "d.glb"), force="mesh")
    sm = read(_duck(tmp_path, invoke, "d.exr"))
    colors = {tuple(c) for c in sm.attributes.color.tolist()}
    got = {tuple(c) for c in np.asarray(mesh.visual.vertex_colors).tolist()}
    assert got <= colors and len(got) > 1


def test_files_without_attributes_stay_single_part(tmp_path, invoke, sample_scenes):
    result = voxelize_cli(invoke, sample_scenes / "tree.glb", tmp_path / "t.exr", "-r", "32")
    assert result.exit_code == 0
    version = struct.unpack_from("<I", (tmp_path / "t.exr").read_bytes(), 4)[0]
    assert version & 0x1000 == 0
    assert not (tmp_path / "t.npy.attrs").exists()


# -- both glTF readers, bad input ----------------------------------------------------------

def test_direct_and_trimesh_gltf_paths_give_the_same_attributes(monkeypatch):
    if SHARED is None:
        pytest.skip("../shared/scenes is not present")
    import slicemap_cli.scene.gltf as gltf
    from slicemap_cli.scene import load_scene

    path = SHARED / "gltf" / "CesiumMilkTruck.glb"
    direct = load_scene(path, attributes=True)
    monkeypatch.setattr(gltf, "direct_placements", lambda *a: None)
    other = load_scene(path, attributes=True)
    for name in ("face_material", "corner_uv", "corner_color"):
        assert np.array_equal(getattr(direct.surface, name), getattr(other.surface, name))
    assert [m.name for m in direct.surface.materials] == [m.name for m in other.surface.materials]


@pytest.mark.parametrize("content", [None, b"not a png at all"])
def test_missing_or_corrupt_texture_warns_and_uses_the_factor(tmp_path, invoke, content):
    from slicemap_cli.formats import read

    if content is not None:
        (tmp_path / "t.png").write_bytes(content)
    pos = quad_front(0.0)
    scene = write_gltf(tmp_path, pos, uvs=pos[:, :2], image="t.png", factor=(0.5, 0.25, 1.0, 1.0))
    args = ("--bounds", "0", "0", "0", "1", "1", "1", "-r", "32", "--attributes", "color")
    result = voxelize_cli(invoke, scene, tmp_path / "o.npy", *args)
    assert result.exit_code == 0
    assert "factor colour" in result.stderr and "Traceback" not in result.stderr
    assert np.all(read(tmp_path / "o.npy").attributes.color == [*srgb8([0.5, 0.25, 1.0]), 255])
    strict = voxelize_cli(invoke, scene, tmp_path / "s.npy", *args, "--strict")
    assert strict.exit_code == 1 and strict.stderr.count("\n") == 1 and "t.png" in strict.stderr


def test_huge_texture_is_refused_before_decoding(tmp_path, invoke):
    (tmp_path / "big.png").write_bytes(huge_png_header(50000, 50000))
    pos = quad_front(0.0)
    scene = write_gltf(tmp_path, pos, uvs=pos[:, :2], image="big.png")
    result = voxelize_cli(invoke, scene, tmp_path / "o.exr", "-r", "16", "--attributes", "color")
    assert result.exit_code == 1
    errors = [line for line in result.stderr.splitlines() if line.startswith("Error:")]
    assert len(errors) == 1 and "50000 x 50000" in errors[0] and "Traceback" not in result.stderr


def test_usage_errors(tmp_path, invoke, sample_scenes):
    tree = sample_scenes / "tree.glb"
    assert voxelize_cli(invoke, tree, tmp_path / "o.exr", "--attributes", "smell").exit_code == 2
    assert voxelize_cli(invoke, tree, tmp_path / "o.exr", "--fill-attributes").exit_code == 2


def test_solid_fill_gives_every_voxel_a_colour(tmp_path, invoke):
    from slicemap_cli.formats import read

    plain = read(_duck(tmp_path, invoke, "s.npy", "--mode", "solid"))
    filled = read(_duck(tmp_path, invoke, "f.npy", "--mode", "solid", "--fill-attributes"))
    assert np.array_equal(plain.words, filled.words)
    inner = plain.attributes.coverage == 0
    assert inner.any() and np.all(plain.attributes.material[inner] == 0xFFFFFFFF)
    assert np.all(filled.attributes.material != 0xFFFFFFFF)
    assert np.all(filled.attributes.color[:, 3] == 255)


def test_material_list_path_equals_the_dense_tally(monkeypatch):
    """Scenes with too many (records x materials) for a dense tally take the sample list: same
    result (here forced on the truck: 4 materials + default)."""
    if SHARED is None:
        pytest.skip("../shared/scenes is not present")
    from slicemap_cli.grid import Grid
    from slicemap_cli.scene import load_scene
    from slicemap_cli.voxelize import attributes, voxelize

    scene = load_scene(SHARED / "gltf" / "CesiumMilkTruck.glb", attributes=True)
    sm = voxelize(scene, Grid.for_bounds(scene.bounds(), resolution=48), "surface", "cpu")
    dense = attributes.voxel_attributes(scene, sm, ["material"])
    monkeypatch.setattr(attributes, "TALLY_ENTRIES", 0)
    listed = attributes.voxel_attributes(scene, sm, ["material"])
    assert np.array_equal(dense.material, listed.material) and len(set(dense.material.tolist())) >= 3


# -- what loading keeps, and the decode ahead of the pass ------------------------------------

def test_vertex_colours_are_kept_only_where_the_mesh_has_some(tmp_path):
    from slicemap_cli.scene import load_scene

    p = quad_front(0.5)
    plain = load_scene(write_gltf(tmp_path, p, name="plain.gltf"), attributes=True).surface
    assert plain.vertex_color is None and not plain.has_vertex_color
    assert plain.corner_color.shape == (2, 3, 4) and np.all(plain.corner_color == 1.0)
    colors = np.linspace(0.1, 0.9, 24).reshape(6, 4)
    coloured = load_scene(write_gltf(tmp_path, p, colors=colors, name="c.gltf"), attributes=True).surface
    assert coloured.has_vertex_color
    assert np.allclose(coloured.corner_color, colors.reshape(2, 3, 4).astype(np.float32))
    assert plain.select(np.array([1])).vertex_color is None
    assert coloured.select(np.array([1])).corner_color.shape == (1, 3, 4)


def test_scene_ahead_decodes_the_textures_into_the_cache(tmp_path):
    from slicemap_cli.scene import textures
    from slicemap_cli.scene.ahead import SceneAhead

    rgba = np.zeros((8, 8, 4), np.uint8)
    rgba[..., 0] = np.arange(8)[None, :] * 30  # unlike any other test's image: a fresh SHA-1
    rgba[..., 3] = 255
    (tmp_path / "ahead.png").write_bytes(png_bytes(rgba))
    uv = quad_front(0.5)[:, :2] * [1, -1] + [0, 1]
    path = write_gltf(tmp_path, quad_front(0.5), uvs=uv, image="ahead.png")
    before = len(textures._cache)
    ahead = SceneAhead(path, attributes=True, textures=True)
    scene = ahead.scene()
    ahead.watertight()  # the thread's work is done
    assert len(textures._cache) == before + 1
    decoded = [t for t in textures.decode_textures(scene.surface.materials, "scene") if t is not None]
    assert len(decoded) == 1 and np.array_equal(decoded[0].pixels, rgba)
    # a texture that cannot be read is left to the caller's decode, which warns
    (tmp_path / "ahead.png").write_bytes(b"not a png")
    warnings: list[str] = []
    ahead = SceneAhead(path, attributes=True, textures=True)
    ahead.watertight()
    assert not any(textures.decode_textures(ahead.scene().surface.materials, "scene", False, warnings))
    assert len(warnings) == 1 and "cannot be decoded" in warnings[0]


def _glb_with_image(path: Path, image: bytes) -> Path:
    """A one-triangle .glb whose material's base colour texture is ``image`` in its BIN chunk."""
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32).tobytes()
    uv = np.array([[0, 0], [1, 0], [0, 1]], np.float32).tobytes()
    pad = b"\x00" * (-len(image) % 4)
    binary = positions + uv + image + pad
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "material": 0}]}],
           "materials": [{"name": "m", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}],
           "textures": [{"source": 0}], "images": [{"bufferView": 2, "mimeType": "image/png"}],
           "buffers": [{"byteLength": len(binary)}],
           "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                           {"buffer": 0, "byteOffset": 36, "byteLength": 24},
                           {"buffer": 0, "byteOffset": 60, "byteLength": len(image)}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                          "min": [0, 0, 0], "max": [1, 1, 0]},
                         {"bufferView": 1, "componentType": 5126, "count": 3, "type": "VEC2"}]}
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(binary), b"BIN\x00") + binary
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)
    return path


def test_image_sizes_from_png_and_jpeg_headers():
    from PIL import Image

    from slicemap_cli.scene.texture_ahead import header_size

    assert header_size(png_bytes(np.zeros((5, 7, 4), np.uint8))) == (7, 5)
    assert header_size(huge_png_header(50_000, 40_000)) == (50_000, 40_000)
    out = io.BytesIO()
    Image.fromarray(np.zeros((9, 13, 3), np.uint8)).save(out, format="JPEG")
    assert header_size(out.getvalue()) == (13, 9)
    assert header_size(b"GIF89a....") is None


def test_glb_images_decoded_ahead_are_what_the_loader_decodes(tmp_path, monkeypatch):
    """texture_ahead reads the .glb's image and decodes it on its thread; textures takes that
    image for the same bytes (then the thread holds nothing), equal to its own decode."""
    from slicemap_cli.scene import load_scene, texture_ahead, textures

    rgba = np.zeros((16, 8, 4), np.uint8)
    rgba[..., 1] = np.arange(16)[:, None] * 13 + 3  # unlike any other test's image
    rgba[..., 3] = 200
    path = _glb_with_image(tmp_path / "ahead.glb", png_bytes(rgba))
    monkeypatch.setattr(texture_ahead, "_worker", None)
    monkeypatch.setattr(texture_ahead, "_images", {})
    monkeypatch.setattr(textures, "_cache", type(textures._cache)())
    texture_ahead.start(path)
    texture_ahead._worker.join()
    assert len(texture_ahead._images) == 1
    scene = load_scene(path, attributes=True)
    decoded = [t for t in textures.decode_textures(scene.surface.materials, "ahead.glb") if t is not None]
    assert len(decoded) == 1 and np.array_equal(decoded[0].pixels, rgba)
    assert texture_ahead._images == {}  # taken
    texture_ahead.start(path)  # once per process
    assert texture_ahead._images == {}


@pytest.mark.parametrize("image", [huge_png_header(50_000, 50_000), b"\x89PNG\r\n\x1a\n but broken"])
def test_images_ahead_leave_refusals_and_errors_to_the_loader(tmp_path, monkeypatch, invoke, image):
    """Too large or undecodable: nothing is decoded ahead, and the command says what the loader
    says (an error for the bomb, a warning for the broken image), with no warning text of Pillow's."""
    from slicemap_cli.scene import texture_ahead

    path = _glb_with_image(tmp_path / "bad.glb", image)
    monkeypatch.setattr(texture_ahead, "_worker", None)
    monkeypatch.setattr(texture_ahead, "_images", {})
    result = invoke("voxelize", path, "-r", "16", "--attributes", "color", "-o", tmp_path / "bad.npy")
    assert texture_ahead._worker is not None and texture_ahead._images == {}
    if image[12:16] == b"IHDR":
        assert result.exit_code != 0 and "over the limit" in result.output
    else:
        assert result.exit_code == 0 and "cannot be decoded" in result.output
    assert "Warning" not in result.output and "Traceback" not in result.output


def _palette_images():
    """Palette images of every kind Pillow makes RGBA from, and a few that are not palettes."""
    from PIL import Image

    rng = np.random.default_rng(11)
    index = rng.integers(0, 54, (9, 13)).astype(np.uint8)
    made = []
    for transparency in (None, bytes(rng.integers(0, 256, 20).tolist()), 7):
        image = Image.fromarray(index, mode="P")
        image.putpalette(rng.integers(0, 256, 54 * 3).astype(np.uint8).tobytes())
        if transparency is not None:
            image.info["transparency"] = transparency
        made.append(image)
    rgba_palette = Image.fromarray(index, mode="P")
    rgba_palette.putpalette(rng.integers(0, 256, 54 * 4).astype(np.uint8).tobytes(), rawmode="RGBA")
    made.append(rgba_palette)
    # through PNG bytes, as textures arrive: PLTE + tRNS chunks
    for image in list(made[:3]):
        out = io.BytesIO()
        image.save(out, format="PNG", **({"transparency": image.info["transparency"]}
                                        if "transparency" in image.info else {}))
        made.append(Image.open(io.BytesIO(out.getvalue())))
    made += [Image.fromarray(rng.integers(0, 256, (5, 6, 3)).astype(np.uint8)),
             Image.fromarray(rng.integers(0, 256, (5, 6)).astype(np.uint8)),
             Image.fromarray(rng.integers(0, 256, (5, 6, 2)).astype(np.uint8), mode="LA")]
    return made


def test_rgba_pixels_equal_pillows_conversion():
    from slicemap_cli.scene.textures import rgba_pixels

    images = _palette_images()
    if SHARED is not None:
        from PIL import Image

        from slicemap_cli.scene import load_scene

        for name in ("CesiumMilkTruck.glb", "Duck.glb"):
            for m in load_scene(SHARED / "gltf" / name, attributes=True).surface.materials:
                if m.texture is not None:
                    images.append(Image.open(io.BytesIO(m.texture.load())))
    for image in images:
        image.load()
        expected = np.asarray(image.convert("RGBA"), dtype=np.uint8)
        got = rgba_pixels(image)
        assert got.dtype == np.uint8 and got.shape == expected.shape
        assert np.array_equal(got, expected), (image.mode, image.info.get("transparency"))
