"""The direct OBJ reader (scene.obj_direct) gives exactly what the trimesh path gives.

The oracle is the trimesh path itself, forced by switching the direct reader off
(``obj_direct.ENABLED = False``): every file is read both ways and the Instances (names, order,
transforms, vertices and faces with their dtypes, materials, UVs, Material) and the warnings, or
the error, must be equal. The files are the real .obj scenes in ../shared/scenes and
sample_scenes, and OBJ texts written here for each case the reader takes (objects, groups,
materials with and without their .mtl, comments, CRLF, tabs, w and colour columns, every face
form, quads, negative indices, unreferenced vertices, BOM, latin-1) and for those it must leave
to trimesh (polygons, lines, malformed files), where it must decline rather than guess.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from slicemap_cli.errors import SceneError
from slicemap_cli.scene import load_scene, obj, obj_direct

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SLICEMAP_SHARED_SCENES", REPO.parent / "shared" / "scenes"))
REAL = sorted(SHARED.rglob("*.obj")) + sorted((REPO / "sample_scenes").rglob("*.obj"))


def _read(path: Path, direct: bool, attributes: bool):
    """(instances, warnings) or ('error', message) with the direct reader on or off."""
    saved = obj_direct.ENABLED
    obj_direct.ENABLED = direct
    try:
        warnings: list[str] = []
        return obj.obj_instances(path, path.read_bytes(), False, warnings, attributes=attributes), warnings
    except SceneError as exc:
        return "error", str(exc)
    finally:
        obj_direct.ENABLED = saved


def _same(a, b) -> None:
    assert type(a) is type(b) and type(a) is np.ndarray, (type(a), type(b))
    assert a.dtype == b.dtype and a.shape == b.shape
    assert np.array_equal(a, b)


def assert_same_as_trimesh(path: Path, attributes: bool = False) -> None:
    ours, theirs = _read(path, True, attributes), _read(path, False, attributes)
    if theirs[0] == "error" or ours[0] == "error":
        assert ours == theirs
        return
    (mine, my_warnings), (ref, ref_warnings) = ours, theirs
    assert my_warnings == ref_warnings
    assert [i.name for i in mine] == [i.name for i in ref]
    for a, b in zip(mine, ref):
        assert a.material == b.material, a.name
        _same(np.asarray(a.transform, dtype=np.float64), np.asarray(b.transform, dtype=np.float64))
        _same(np.asarray(a.vertices), np.asarray(b.vertices))
        _same(np.asarray(a.faces), np.asarray(b.faces))
        assert a.source == b.source
        assert (a.uv is None) == (b.uv is None)
        if a.uv is not None:
            _same(a.uv, b.uv)
        ma, mb = a.surface_material, b.surface_material
        assert (ma is None) == (mb is None)
        if ma is not None:
            assert (ma.name, ma.factor) == (mb.name, mb.factor)
            assert (ma.texture is None) == (mb.texture is None)
            if ma.texture is not None:
                assert (ma.texture.name, ma.texture.key) == (mb.texture.name, mb.texture.key)


def _direct(path: Path) -> bool:
    """Whether the direct reader takes the OBJ text (rather than handing it to trimesh)."""
    data = path.read_bytes()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    return obj_direct.read_pieces(text.replace("\r\n", "\n"), path.name, set()) is not None


def _taken(path: Path) -> bool:
    """Whether obj_instances took the direct path (the file and its .mtl)."""
    calls = []
    saved = obj._trimesh_pieces

    def spy(*args, **kwargs):
        calls.append(1)
        return saved(*args, **kwargs)

    obj._trimesh_pieces = spy
    try:
        obj.obj_instances(path, path.read_bytes(), False, [])
    except SceneError:
        pass
    finally:
        obj._trimesh_pieces = saved
    return not calls


@pytest.mark.parametrize("path", REAL, ids=lambda p: p.name)
def test_real_files(path):
    if not REAL:
        pytest.skip("no .obj scenes")
    assert _direct(path), "the common files must take the direct path"
    assert_same_as_trimesh(path, attributes=path.stat().st_size < 1_000_000)


CUBE_V = """v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
"""
QUADS = "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n"
TRIS = "".join(f"f {a} {b} {c}\nf {a} {c} {d}\n" for a, b, c, d in
               [(1, 4, 3, 2), (5, 6, 7, 8), (1, 2, 6, 5), (2, 3, 7, 6), (3, 4, 8, 7), (4, 1, 5, 8)])
VT = "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
VN = "vn 0 0 -1\nvn 0 0 1\nvn 0 -1 0\nvn 1 0 0\nvn 0 1 0\nvn -1 0 0\n"
MTL = "newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 1\nd 0.5\nnewmtl green\nKd 0 1 0\nmap_Kd tex.png\n"
ONE_MTL = "newmtl red\nKd 1 0 0\n"


def _tris(form: str) -> str:
    """TRIS with each corner written as ``form`` (format fields v, t, n)."""
    lines = []
    for k, line in enumerate(TRIS.splitlines()):
        corners = [form.format(v=int(x), t=(int(x) + k) % 4 + 1, n=k // 2 + 1) for x in line.split()[1:]]
        lines.append("f " + " ".join(corners))
    return "\n".join(lines) + "\n"


#: 400 vertices and 40 small groups (two with a material), some indices negative: pieces that
#: use few of the file's vertices
MANY = "".join(f"v {i % 7} {i % 11}.5 -{i % 13}\n" for i in range(400)) + "".join(
    f"g part{g}\n" + ("usemtl red\n" if g == 5 else "usemtl blue\n" if g == 30 else "")
    + f"f {g * 9 + 1} {g * 9 + 2} -{g + 1}\nf {g * 7 + 3} -{g * 3 + 5} {400 - g}\n" for g in range(40))

# (id, OBJ text, .mtl text or None, the direct reader takes it)
CASES = [
    ("many-small-pieces", MANY, None, True),
    ("many-small-pieces-mtl", "mtllib scene.mtl\n" + MANY, MTL, True),
    ("plain", CUBE_V + TRIS, None, True),
    ("quads", CUBE_V + QUADS, None, True),
    ("no-final-newline", (CUBE_V + TRIS).rstrip("\n"), None, True),
    ("comments-blank", "# made by hand\n\n" + CUBE_V + "\n# faces\n" + TRIS + "\n\n# end", None, True),
    ("crlf", (CUBE_V + TRIS).replace("\n", "\r\n"), None, True),
    ("tabs", CUBE_V.replace("v 0", "v 0\t") + TRIS.replace("f 1 ", "f 1\t"), None, True),
    ("w-column", CUBE_V.replace("\n", " 1.0\n") + TRIS, None, True),
    ("colour-columns", CUBE_V.replace("\n", " 0.5 0.25 1\n") + TRIS, None, True),
    ("exponents", CUBE_V.replace("v 1 0 0", "v 1e0 -0.0 2.5E-3").replace("v 0 1 1", "v 0 1.5e+2 1") + TRIS,
     None, True),
    ("unreferenced", CUBE_V + "v 9 9 9\nv 8 8 8\n" + TRIS.replace(" 1 ", " 10 ").replace("f 1 ", "f 10 ")
     .replace(" 1\n", " 10\n"), None, True),
    ("negative", CUBE_V + "".join("f " + " ".join(str(int(x) - 9) for x in line.split()[1:]) + "\n"
                                  for line in TRIS.splitlines()), None, True),
    ("v-t", CUBE_V + VT + _tris("{v}/{t}"), None, True),
    ("v--n", CUBE_V + VN + _tris("{v}//{n}"), None, True),
    ("v-t-n", CUBE_V + VT + VN + _tris("{v}/{t}/{n}"), None, True),
    ("v-t-n-no-vt-lines", CUBE_V + VN + _tris("{v}/{t}/{n}"), None, True),
    ("v--n-no-vn-lines", CUBE_V + _tris("{v}//{n}"), None, True),
    ("quads-v-t", CUBE_V + VT + "\n".join("f " + " ".join(f"{x}/{(int(x) + k) % 4 + 1}" for x in line.split()[1:])
                                         for k, line in enumerate(QUADS.splitlines())) + "\n", None, True),
    ("vt-interleaved", "".join(f"{v}vt 0.{i} 0.5\n" for i, v in enumerate(CUBE_V.splitlines(True)))
     + _tris("{v}/{t}"), None, True),
    ("objects", "o first\n" + CUBE_V + TRIS[:56] + "o second\n" + TRIS[56:], None, True),
    ("groups", CUBE_V + "g a\n" + TRIS[:40] + "g b c\n" + TRIS[40:80] + "g a\n" + TRIS[80:], None, True),
    ("objects-groups", "o x\n" + CUBE_V + "g a\n" + TRIS[:40] + "o y\n" + TRIS[40:80] + "g b\n" + TRIS[80:],
     None, True),
    ("same-name-object-group", CUBE_V + "o a\ng b\n" + TRIS[:40] + "o a_b\n" + TRIS[40:] + "g\n", None, True),
    ("bare-g-o-s", CUBE_V + "g\n" + TRIS[:40] + "s 1\no\n" + TRIS[40:80] + "s off\n" + TRIS[80:], None, True),
    ("usemtl-no-mtllib", CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl blue\n" + TRIS[40:], None, True),
    ("usemtl-missing-mtl", "mtllib missing.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl blue\n"
     + TRIS[40:], None, True),
    ("mtl", "mtllib scene.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl blue\n" + TRIS[40:80]
     + "usemtl red\n" + TRIS[80:], MTL, True),
    ("mtl-unknown-material", "mtllib scene.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl nothere\n"
     + TRIS[40:], MTL, True),
    ("mtl-one-material", "mtllib scene.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl other\n"
     + TRIS[40:], ONE_MTL, True),
    ("mtl-objects-groups", "mtllib scene.mtl\no body\n" + CUBE_V + "g top\nusemtl red\n" + TRIS[:40]
     + "usemtl green\n" + TRIS[40:80] + "g bottom\n" + TRIS[80:], MTL, True),
    ("mtl-outside-folder", "mtllib ../scene.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl blue\n"
     + TRIS[40:], MTL, True),
    ("two-mtllibs", "mtllib one.mtl\nmtllib scene.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl blue\n"
     + TRIS[40:80] + "usemtl green\n" + TRIS[80:], MTL, True),
    ("mtl-first-two", "mtllib scene.mtl\nmtllib one.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl only\n"
     + TRIS[40:], MTL, True),
    ("mtl-odd-colour", "mtllib scene.mtl\n" + CUBE_V + "usemtl red\n" + TRIS, "newmtl red\nKd 1 0\n", False),
    ("mtl-uv", "mtllib scene.mtl\n" + CUBE_V + VT + "usemtl green\n" + _tris("{v}/{t}"), MTL, True),
    ("faces-before-usemtl", "mtllib scene.mtl\n" + CUBE_V + TRIS[:40] + "usemtl red\n" + TRIS[40:], MTL, True),
    ("empty-piece", CUBE_V + "o empty\no full\n" + TRIS, None, True),
    ("names-with-spaces", "mtllib scene.mtl\no my thing \n" + CUBE_V + "usemtl red\n" + TRIS, MTL, True),
    ("bom", "\ufeff" + CUBE_V + TRIS, None, True),
    ("utf8-names", "# caf\u00e9\no caf\u00e9\n" + CUBE_V + TRIS, None, True),
    ("latin1", b"# caf\xe9\no caf\xe9\n" + (CUBE_V + TRIS).encode(), None, True),
    ("trailing-spaces", CUBE_V.replace("\n", "  \n") + TRIS.replace("\n", " \n"), None, True),
    ("mixed-tri-quad", CUBE_V + TRIS[:40] + QUADS, None, True),
    ("mixed-polygons", CUBE_V + "f 1 2 3 4 5\nf 5 6 7\nf 1 2 3 4\nf 8 7 6 5 4 3\nf -1 -2 -3\n", None, True),
    ("mixed-v-t-n", CUBE_V + VT + VN + "f 1/1/1 2/2/1 3/3/1 4/4/1\nf 5/1/2 6/2/2 7/3/2\nf 1/1/3 2/2/3 6/3/3 5/4/3 8/2/4\n",
     None, True),
    ("mixed-v-t-partly", CUBE_V + VT + "f 1/1 2/2 3/3 4/4\nf 5 6 7\nf 1/1 2/2 6/3\n", None, True),
    ("mixed-v--n", CUBE_V + VN + "f 1//1 2//1 3//1 4//1\nf 5//2 6//2 7//2\n", None, True),
    ("mixed-pieces", CUBE_V + "o a\n" + TRIS[:40] + "o b\nf 1 2 3 4\nf 5 6 7\no c\n" + QUADS, None, True),
    ("mixed-negative-4-fields", CUBE_V + VT + VN + "f -8/1/1/9 -7/2/1/9 -6/3/1/9 -5/4/1/9\nf 5/-1/2 6/-2/2 7/-3/2\n",
     None, True),
    ("mixed-mtl-groups", "mtllib scene.mtl\n" + CUBE_V + "g a\nusemtl red\nf 1 2 3 4\nf 5 6 7\nusemtl blue\n"
     + TRIS[:40] + "g b\nusemtl red\nf 1 2 3 4 5 6\nf 2 3 4\n", MTL, True),
    ("pentagons", CUBE_V + "f 1 2 3 4 5\nf 4 5 6 7 8\n", None, True),
    ("hexagons-v-t", CUBE_V + VT + "f 1/1 2/2 3/3 4/4 5/1 6/2\nf 3/1 4/2 5/3 6/4 7/1 8/2\n", None, True),
    # left to trimesh
    ("mixed-plus-sign", CUBE_V + "f +1 2 3 4\nf 5 6 7\n", None, False),
    ("two-corner-line", CUBE_V + TRIS + "f 1 2\n", None, False),
    ("line", CUBE_V + TRIS + "l 1 2\n", None, False),
    ("points-only", CUBE_V, None, False),
    ("indented", CUBE_V + "  f 1 2 3\n" + TRIS, None, False),
    ("index-out-of-range", CUBE_V + TRIS + "f 1 2 30\n", None, False),
    ("bad-number", CUBE_V.replace("v 1 1 0", "v 1 x 0") + TRIS, None, False),
    ("ragged-v-that-fits", CUBE_V.replace("v 1 1 0", "v 1 1").replace("v 0 0 1", "v 0 0 1 2") + TRIS, None, True),
    ("ragged-v", CUBE_V.replace("v 1 1 0", "v 1 1") + TRIS, None, False),
    ("continuation", CUBE_V + "f 1 2 \\\n3\n" + TRIS, None, False),
    ("usemtl-in-comment", CUBE_V + "# usemtl red\n" + TRIS, None, False),
    ("cr-only", (CUBE_V + TRIS).replace("\n", "\r"), None, False),
    ("vp-line", CUBE_V + "vp 0.5 0.5\n" + TRIS, None, False),
    ("point-element", CUBE_V + TRIS + "p 1\n", None, False),
    ("face-comment", CUBE_V + TRIS + "f 1 2 3 # a comment\n", None, False),
    ("tab-keyword", CUBE_V + "o\tname\n" + TRIS, None, False),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_generated(tmp_path, case):
    name, text, mtl, direct = case
    path = tmp_path / "scene.obj"
    path.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    if mtl is not None:
        (tmp_path / "scene.mtl").write_text(mtl)
        (tmp_path / "one.mtl").write_text("newmtl only\nKd 0 1 1\n")
        (tmp_path / "tex.png").write_bytes(b"not read")
    assert _taken(path) == direct
    assert_same_as_trimesh(path)
    assert_same_as_trimesh(path, attributes=True)


def test_whole_scene_equal(tmp_path):
    """load_scene both ways: the joined arrays, objects and warnings are identical."""
    path = tmp_path / "scene.obj"
    path.write_text("mtllib scene.mtl\no body\n" + CUBE_V + "g top\nusemtl red\n" + TRIS[:40]
                    + "usemtl blue\n" + TRIS[40:80] + "g bottom\n" + TRIS[80:])
    (tmp_path / "scene.mtl").write_text(MTL)
    scenes = []
    for flag in (True, False):
        obj_direct.ENABLED = flag
        try:
            scenes.append(load_scene(path))
        finally:
            obj_direct.ENABLED = True
    a, b = scenes
    for field in ("vertices", "faces", "face_object"):
        _same(getattr(a, field), getattr(b, field))
    assert a.objects == b.objects and a.warnings == b.warnings and len(a.objects) == 3


def test_no_trimesh_import(tmp_path):
    """Loading a plain OBJ (with its .mtl) imports neither trimesh nor scipy."""
    path = tmp_path / "scene.obj"
    path.write_text("mtllib scene.mtl\n" + CUBE_V + "usemtl red\n" + TRIS[:40] + "usemtl blue\n" + TRIS[40:])
    (tmp_path / "scene.mtl").write_text(MTL)
    code = (
        "import sys; from slicemap_cli.scene import load_scene; s = load_scene(sys.argv[1]);"
        "assert len(s.objects) == 2, s.objects;"
        "print(sorted(m for m in ('trimesh', 'scipy') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


@given(st.lists(st.sampled_from(["mtllib", "usemtl", " ", "\t", "\n", "\r", "a.mtl", "x", "#"]), max_size=14))
def test_lines_with_keeps_the_regex_matches(words):
    """obj.py runs its line-anchored mtllib/usemtl regexes over only the lines holding the word."""
    text = "".join(words)
    for word in ("mtllib", "usemtl"):
        pattern = rf"^[ \t]*{word}[ \t]+(.+?)[ \t]*$"
        assert re.findall(pattern, obj._lines_with(text, word), flags=re.M) == re.findall(pattern, text, flags=re.M)


NUMBERS = ["0", "1", "-1", "0.5", "2.25", "-0.125", "1e-3", "3.0E2", "-0.0", "7"]
NAMES = ["a", "b", "a_b", "b_1", "red", "blue", "x y"]


@st.composite
def obj_files(draw):
    """(OBJ text, .mtl text or None): random vertices, faces of every form and size, and
    objects, groups, materials, comments and blank lines in any order."""
    number = st.sampled_from(NUMBERS)
    nv, nt, nn = draw(st.integers(3, 9)), draw(st.integers(0, 4)), draw(st.integers(0, 3))
    width = draw(st.sampled_from([3, 3, 4, 6]))
    sep = draw(st.sampled_from([" ", " ", "\t"]))
    vertex_lines = ["v " + sep.join(draw(number) for _ in range(width)) for _ in range(nv)]
    lines = ["vt " + " ".join(draw(number) for _ in range(2)) for _ in range(nt)]
    lines += ["vn " + " ".join(draw(number) for _ in range(3)) for _ in range(nn)]
    lines += vertex_lines
    form = draw(st.sampled_from(["{v}", "{v}/{t}", "{v}//{n}", "{v}/{t}/{n}", "mixed"]))

    def corner():
        v = draw(st.integers(1, nv)) * draw(st.sampled_from([1, 1, 1, -1]))
        t, n = draw(st.integers(1, max(nt, 1))), draw(st.integers(1, max(nn, 1)))
        f = draw(st.sampled_from(["{v}", "{v}/{t}", "{v}//{n}", "{v}/{t}/{n}"])) if form == "mixed" else form
        return f.format(v=v, t=t, n=n)

    sizes = draw(st.sampled_from([[3], [4], [3, 4], [3, 4, 5, 6]]))
    for _ in range(draw(st.integers(1, 12))):
        kind = draw(st.sampled_from(["f"] * 6 + ["o", "g", "usemtl", "s", "bare", "#", "", "v"]))
        if kind == "f":
            lines.append("f " + " ".join(corner() for _ in range(draw(st.sampled_from(sizes)))))
        elif kind in ("o", "g", "usemtl"):
            lines.append(f"{kind} {draw(st.sampled_from(NAMES))}")
        elif kind == "s":
            lines.append("s " + draw(st.sampled_from(["1", "off"])))
        elif kind == "bare":
            lines.append(draw(st.sampled_from(["g", "o"])))
        elif kind == "#":
            lines.append("# " + draw(st.sampled_from(NAMES)))
        elif kind == "v":
            lines.append(draw(st.sampled_from(vertex_lines)))  # vertices after faces
        else:
            lines.append("")
    mtl = None
    if draw(st.booleans()):
        lines.insert(0, "mtllib scene.mtl")
        defined = draw(st.lists(st.sampled_from(["red", "blue", "b", "x y"]), max_size=3, unique=True))
        mtl = "".join(f"newmtl {m}\nKd 0.{i} 0.5 1\n" for i, m in enumerate(defined))
    return "\n".join(lines) + draw(st.sampled_from(["", "\n"])), mtl


@settings(max_examples=150, deadline=None)
@given(obj_files(), st.booleans())
def test_random_files_same_as_trimesh(case, attributes):
    import tempfile

    text, mtl = case
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "scene.obj"
        path.write_text(text)
        if mtl is not None:
            (Path(folder) / "scene.mtl").write_text(mtl)
        assert_same_as_trimesh(path, attributes=attributes)


BAD = sorted((REPO / "tests" / "data" / "bad").glob("*.obj"))


@pytest.mark.parametrize("path", BAD, ids=lambda p: p.name)
def test_bad_files_same_scene_or_error(path):
    """The committed bad files: load_scene gives the same Scene or the same one-line error."""
    results = []
    for flag in (True, False):
        obj_direct.ENABLED = flag
        try:
            s = load_scene(path)
            results.append((s.vertices.tobytes(), s.faces.tobytes(), s.face_object.tobytes(), s.objects, s.warnings))
        except SceneError as exc:
            results.append(str(exc))
        finally:
            obj_direct.ENABLED = True
    assert results[0] == results[1]
