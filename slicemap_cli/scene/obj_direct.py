"""OBJ geometry straight into numpy, piece for piece what the trimesh path gives.

``read_pieces(text, path_name, materials)`` takes the OBJ text as ``obj.py`` decoded it (UTF-8
with or without BOM, else latin-1; ``\\r\\n`` already ``\\n``) and returns, in file order, one
``Piece`` per (material, object, group) key: the name trimesh would give the geometry, its
float64 vertices, int64 triangles, the material trimesh would attach (the ``usemtl`` name when
the first ``mtllib`` defines it) and the UVs it would keep. It reproduces trimesh's OBJ loader
with ``split_objects``, ``split_groups`` and ``group_material`` (what ``obj.py`` asks for):

- pieces are keyed by the (``usemtl``, ``o``, ``g``) state of each face line; keys are ordered by
  their first face, the faces of one key are concatenated in file order, and the names are
  ``object_group[_material]`` (the material only when the first ``mtllib`` defines more than one
  material), made unique as trimesh does (``name_1``...), handing out names from the last piece;
- each piece keeps only the vertices its faces use, ascending; when its faces carry ``vt`` or
  ``vn`` indices a vertex is split per distinct (v, vt[, vn]) index tuple as trimesh's
  ``unmerge_faces`` does, in the same order;
- faces: ``a``, ``a/b``, ``a//c`` and ``a/b/c``. When every face line of a piece holds as many
  numbers, trimesh reads them as one table, each line as the piece's first line reads, and then
  splits polygons: quads into ``[0, 1, 2]`` for all quads then ``[2, 3, 0]``, larger ones into
  fans; when the lines differ (triangles mixed with quads or larger polygons) it reads line by
  line, each quad into ``[0, 1, 2], [2, 3, 0]`` and larger polygons into fans in place, using the
  ``vt`` (``vn``) indices only when every corner of the piece has one. Both are reproduced.
  Positive indices count from 1, negative ones from the end of all the file's vertices (as
  trimesh reads them); ``v`` rows may carry ``w`` or RGB columns (the first three are kept);
- a small piece of a large file finds its vertices by ``np.unique``, not a mask over all of
  them, and each key's lines come from one stable argsort: many pieces cost n log n;
- comments, blank lines, ``s``, ``mtllib``, bare ``g``/``o`` lines are skipped.

Anything else returns None and ``obj.py`` hands the file to trimesh, which knows every corner
and words the errors: a face line of fewer than three corners, a ``+`` or other characters in
a piece read line by line, ``l``/``p``/``vp``/curve lines, an indented line or a keyword
followed by a tab, ``v``/``vt``/``vn`` numbers that do not fill a table as wide as the first
row (trimesh then clips each row) or that numpy cannot parse, an index out of range,
``usemtl`` text outside a ``usemtl`` line, backslash continuations, unusual whitespace (``\\r``,
form feeds, Unicode spaces), non-ASCII bytes in number lines, a first ``mtllib`` that trimesh
might read differently (``trimesh_material_names``), files without faces. The first ``mtllib``
decides the names, as for trimesh; the colours come from ``obj.py``'s own .mtl parse either way.
Nothing here imports trimesh.
"""
from __future__ import annotations

import re
import warnings
from dataclasses import dataclass

import numpy as np

#: whitespace that Python's str.split() knows and the byte-level scan below does not
_ODD_SPACE = re.compile("[\r\x0b\x0c\x1c-\x1f\x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000]")
_SPACE, _TAB, _NL, _SLASH = 32, 9, 10, 47

#: the name of the empty material trimesh attaches to a piece with UVs but no known material;
#: its diffuse is trimesh's default grey, (102, 102, 102, 255)
UNTITLED = "material_0"
UNTITLED_DIFFUSE = (102, 102, 102, 255)

#: False makes ``obj.py`` take the trimesh path for every file (the tests' oracle)
ENABLED = True


class _Unsupported(Exception):
    """The file needs trimesh's reader."""


@dataclass
class Piece:
    name: str
    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (F, 3) int64
    material: str | None  # the usemtl name trimesh attaches, UNTITLED, or None
    uv: np.ndarray | None  # (N, 2) float64 as written (v up), or None


def trimesh_material_names(mtl: bytes) -> set[str] | None:
    """The material names trimesh's ``parse_mtl`` would load from these bytes, or None when
    its reading could differ from ours (not UTF-8, keys that clash with its keyword arguments,
    colours that are not 3 or 4 numbers)."""
    try:
        text = mtl.decode("utf-8")
    except UnicodeDecodeError:
        return None
    names: set[str] = set()
    current = False
    for line in text.strip().splitlines():
        parts = line.split()
        if len(parts) <= 1:
            continue
        key = parts[0].lower()
        if key == "newmtl":
            names.add(" ".join(parts[1:]))
            current = True
        elif key in ("name", "image", "diffuse", "ambient", "specular", "glossiness"):
            return None
        elif current and key in ("kd", "ka", "ks"):
            try:
                [float(x) for x in parts[1:]]
            except ValueError:
                continue  # trimesh skips the line
            if len(parts) not in (4, 5):
                return None
    return names


def read_pieces(text: str, path_name: str, materials: set[str]) -> list[Piece] | None:
    """The pieces trimesh would make of the OBJ text, file order; None: leave it to trimesh.

    ``materials``: the names trimesh loaded from the first ``mtllib`` (empty when none)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # np.fromstring on a bad token: counted below
            return _read(text, path_name, materials)
    except (_Unsupported, IndexError, ValueError):  # numpy 2.4 raises on an unparsable number
        return None


def _read(text: str, path_name: str, materials: set[str]) -> list[Piece]:
    t = text.strip()
    if not t or (not t.isascii() and _ODD_SPACE.search(t)):
        raise _Unsupported
    first_lib = t.find("mtllib")
    if first_lib > 0 and t[first_lib - 1] != "\n":
        raise _Unsupported  # trimesh would take its library name from inside another line
    data = t.encode("utf-8")
    n = len(data)
    buf = np.frombuffer(data + b"\n\0\0\0", dtype=np.uint8)
    ends = np.flatnonzero(buf[: n + 1] == _NL)
    control = np.count_nonzero(buf[:n] < _SPACE)
    if control > len(ends) - 1 and control > len(ends) - 1 + np.count_nonzero(buf[:n] == _TAB):
        raise _Unsupported  # \r, form feeds, NUL ...: str.split() and numpy may disagree
    backslash = np.flatnonzero(buf[:n] == ord("\\"))
    if len(backslash) and np.any(buf[backslash + 1] == _NL):
        raise _Unsupported  # trimesh joins continued lines
    e = np.flatnonzero(buf[:n] == ord("e"))
    if len(e) and np.any((buf[e - 1] == ord("+")) | (buf[e - 1] == ord("-"))):
        raise _Unsupported  # trimesh rewrites '+e' and '-e' inside its vertex lines
    starts = np.empty(len(ends), dtype=np.int64)
    starts[0] = 0
    starts[1:] = ends[:-1] + 1
    c0, c1, c2 = buf[starts], buf[starts + 1], buf[starts + 2]
    is_v = (c0 == ord("v")) & (c1 == _SPACE)
    is_vt = (c0 == ord("v")) & (c1 == ord("t")) & (c2 == _SPACE)
    is_vn = (c0 == ord("v")) & (c1 == ord("n")) & (c2 == _SPACE)
    is_f = (c0 == ord("f")) & (c1 == _SPACE)
    plain = is_v | is_vt | is_vn | is_f | (starts == ends) | (c0 == ord("#"))
    if not is_f.any() or not is_v.any():
        raise _Unsupported
    high = np.flatnonzero(buf[:n] >= 128)
    if len(high) and (plain & ~(c0 == ord("#")) & ~(starts == ends))[np.searchsorted(ends, high)].any():
        raise _Unsupported  # non-ASCII inside a number line

    # directives: o / g / usemtl set the key of the faces after them
    directive_lines, keys = [], []
    state = [None, None, None]  # material, object, group
    usemtl_lines = 0
    for i in np.flatnonzero(~plain).tolist():
        line = data[starts[i] : ends[i]].decode("utf-8")
        if line.startswith(("o ", "g ", "usemtl ")):
            word, _, rest = line.partition(" ")
            name = rest.strip()
            if not name:
                raise _Unsupported
            slot = {"usemtl": 0, "o": 1, "g": 2}[word]
            usemtl_lines += slot == 0
            state[slot] = name
            directive_lines.append(i)
            keys.append(tuple(state))
        elif line.startswith(("s ", "mtllib ")) or line in ("s", "g", "o") or not line.strip():
            continue
        else:
            raise _Unsupported  # l, p, vp, curves, indented or tab-separated keywords ...
    if t.count("usemtl ") != usemtl_lines:
        raise _Unsupported  # trimesh splits at 'usemtl ' wherever it stands

    # a writable copy with the keywords blanked: each kind of line then parses as one text
    wbuf = buf.copy()
    wbuf[starts[is_v | is_vt | is_vn | is_f]] = _SPACE
    wbuf[starts[is_vt | is_vn] + 1] = _SPACE
    v = _rows(wbuf, starts[is_v], ends[is_v])
    if v.shape[1] < 3:
        raise _Unsupported
    v = v[:, :3]
    vt = _rows(wbuf, starts[is_vt], ends[is_vt])[:, :2] if is_vt.any() else None
    has_vn = bool(is_vn.any())
    if has_vn:
        _rows(wbuf, starts[is_vn], ends[is_vn])  # trimesh parses them: same failures

    # faces: numbers per line (a/b/c counts 3, a//c 2) and the numbers themselves
    f_lines = np.flatnonzero(is_f)
    fs, fe = starts[f_lines] + 2, ends[f_lines]
    raw, first = _select(wbuf, starts[f_lines], fe)
    seg = raw.copy()
    seg[seg == _SLASH] = _SPACE
    columns = _tokens(seg, first, slash=False)
    values = np.fromstring(seg.tobytes(), dtype=np.int64, sep=" ")
    if len(values) != columns.sum():
        raise _Unsupported
    offsets = np.zeros(len(columns) + 1, dtype=np.int64)
    np.cumsum(columns, out=offsets[1:])

    # key of each face line: the state after the last directive above it
    segment = np.searchsorted(np.asarray(directive_lines, dtype=np.int64), f_lines, side="right")
    key_list = [(None, None, None)] + keys
    seg_key: dict[tuple, int] = {}
    seg_to_key = np.array([seg_key.setdefault(k, len(seg_key)) for k in key_list], dtype=np.int64)
    line_key = seg_to_key[segment]
    # keys in order of their first face
    uniq, first_face = np.unique(line_key, return_index=True)
    order = uniq[np.argsort(first_face)]
    key_of = {i: k for k, i in seg_key.items()}

    built, corners = [], None
    if len(order) == 1:
        groups_of = {int(order[0]): np.arange(len(line_key))}
    else:  # each key's face lines in file order, without a pass over all lines per key
        by_key = np.argsort(line_key, kind="stable")
        cuts = np.flatnonzero(np.diff(line_key[by_key])) + 1
        groups_of = {int(line_key[g[0]]): g for g in np.split(by_key, cuts)}
    for kid in order.tolist():
        rows = groups_of[kid]
        if np.all(columns[rows] == columns[rows[0]]):
            built.append((key_of[kid], _piece_faces(data, fs, fe, rows, columns, offsets, values)))
            continue
        # lines of different lengths: trimesh reads them one by one (_Corners)
        if corners is None:
            corners = _Corners(raw, first, values)
        built.append((key_of[kid], corners.faces(rows)))

    multi = len(materials) > 1
    taken: set[str] = set()
    pieces: list[Piece] = []
    for (mtl, obj, group), (faces, faces_tex, faces_norm) in reversed(built):
        parts = [p for p in (obj, group) if p is not None]
        if multi and mtl is not None:
            parts.append(mtl)
        name = "_".join(parts) if parts else path_name
        name = _unique_name(name, taken)
        taken.add(name)
        vertices, new_faces, uv = _remap(v, vt, has_vn, faces, faces_tex, faces_norm)
        new_faces = _triangulate(new_faces)
        if mtl in materials:
            attached = mtl
        elif uv is not None:
            attached = UNTITLED  # trimesh gives UVs without a known material its empty one
        else:
            attached = None
        pieces.append(Piece(name, vertices, new_faces, attached, uv))
    pieces.reverse()
    return pieces


def _select(wbuf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The bytes of these lines (newlines kept, keywords already blanked in ``wbuf``) as one
    array, and where each line starts in it. A run of consecutive lines is a plain slice."""
    lengths = ends - starts + 1
    if starts[-1] - starts[0] == lengths[:-1].sum():  # one block of lines
        return wbuf[starts[0] : ends[-1] + 1], starts - starts[0]
    first = np.zeros(len(lengths), dtype=np.int64)
    np.cumsum(lengths[:-1], out=first[1:])
    positions = np.repeat(starts - first, lengths) + np.arange(int(lengths.sum()))
    return wbuf[positions], first


def _tokens(seg: np.ndarray, first: np.ndarray, slash: bool) -> np.ndarray:
    """Tokens per line: runs of bytes other than space, tab, newline (and '/')."""
    sep = seg <= _SPACE  # only tab, newline and space are left below 33
    if slash:
        sep |= seg == _SLASH
    start = ~sep
    start[1:] &= sep[:-1]  # every line begins with its blanked keyword
    count = np.zeros(len(seg) + 1, dtype=np.int32)
    np.cumsum(start, out=count[1:])
    bounds = np.append(first, len(seg))
    return count[bounds[1:]] - count[bounds[:-1]]


def _rows(wbuf: np.ndarray, starts: np.ndarray, stops: np.ndarray) -> np.ndarray:
    """(rows, columns) float64 of the 'v'/'vt'/'vn' lines, as many columns as the first row has."""
    seg, first = _select(wbuf, starts, stops)
    # trimesh takes the width from the first row and reshapes when the count fits: so here
    width = len(seg[: (first[1] if len(first) > 1 else len(seg))].tobytes().split())
    if width == 0:
        raise _Unsupported
    values = np.fromstring(seg.tobytes(), dtype=np.float64, sep=" ")
    if len(values) != width * len(first):
        raise _Unsupported
    return values.reshape(-1, width)


def _piece_faces(data: bytes, fs, fe, rows, columns, offsets, values):
    """(faces, faces_tex, faces_norm) of a piece whose face lines all hold as many numbers:
    trimesh reads them as one table, each line as its first line reads (0-based indices)."""
    width = int(columns[rows[0]])
    sample = data[fs[rows[0]] : fe[rows[0]]].decode("ascii").strip()
    groups = len(sample.split())
    if groups < 3 or width % groups or width // groups not in (1, 2, 3):
        raise _Unsupported
    if len(rows) == len(columns):
        array = values.reshape(-1, width).copy()
    else:
        array = values[offsets[rows][:, None] + np.arange(width)]
    array[array > 0] -= 1
    index = np.arange(groups) * (width // groups)
    faces, faces_tex, faces_norm = array[:, index], None, None
    if width == 2 * groups:
        slashes = "".join(tok.strip("/") for tok in sample.split()).count("/")
        if slashes == width:
            faces_norm = array[:, index + 1]
        elif slashes == width // 2:
            faces_tex = array[:, index + 1]
        else:
            raise _Unsupported
    elif width == 3 * groups:
        faces_tex, faces_norm = array[:, index + 1], array[:, index + 2]
    return faces, faces_tex, faces_norm


class _Corners:
    """The face lines token by token, for pieces whose lines differ in length: trimesh then reads
    each line itself, triangle as is, quad as [0, 1, 2], [2, 3, 0], larger polygons as fans
    [0, i + 1, i + 2]; a corner's ``v/vt/vn`` fields are Python ints (so only ``-?digits`` are
    taken here), and the vt (vn) indices are used only when every corner of the piece has one."""

    def __init__(self, raw: np.ndarray, first: np.ndarray, values: np.ndarray):
        space = raw <= _SPACE
        slash = raw == _SLASH
        digit = (raw - np.uint8(48)) < 10
        minus = raw == ord("-")
        if not np.all(space | slash | digit | minus):
            raise _Unsupported
        sep = space | slash
        after_sep = np.ones(len(raw), dtype=bool)
        after_sep[1:] = sep[:-1]
        before_digit = np.zeros(len(raw), dtype=bool)
        before_digit[:-1] = digit[1:]
        if np.any(minus & ~(after_sep & before_digit)):
            raise _Unsupported  # '-' only as a sign
        token_start = ~space
        token_start[1:] &= space[:-1]
        if np.any(token_start & ~(digit | minus)):
            raise _Unsupported  # every corner starts with its vertex index
        run_start = np.flatnonzero(~sep & after_sep)
        if len(run_start) != len(values):
            raise _Unsupported
        run_end = np.flatnonzero(~sep & np.append(sep[1:], True))
        if np.any(run_end - run_start >= 18):
            raise _Unsupported  # Python ints and numpy's int64 part ways past 18 digits
        tokens = np.cumsum(token_start)
        slashes = np.cumsum(slash)
        token_pos = np.flatnonzero(token_start)
        run_token = tokens[run_start] - 1
        run_field = slashes[run_start] - slashes[token_pos[run_token]]
        count = len(token_pos)
        self.fields = []
        for k in range(3):
            chosen = run_field == k
            value = np.zeros(count, dtype=np.int64)
            value[run_token[chosen]] = values[chosen]
            has = np.zeros(count, dtype=bool)
            has[run_token[chosen]] = True
            self.fields.append((value, has))
        bounds = np.append(first, len(raw))
        before = np.concatenate(([0], tokens))
        self.line_first = before[bounds[:-1]]
        self.line_tokens = before[bounds[1:]] - self.line_first

    def faces(self, rows: np.ndarray) -> tuple:
        groups = self.line_tokens[rows]
        if np.any(groups < 3):
            raise _Unsupported  # trimesh skips such lines
        per_line = groups - 2
        line = np.repeat(np.arange(len(rows)), per_line)
        before = np.zeros(len(rows), dtype=np.int64)
        np.cumsum(per_line[:-1], out=before[1:])
        j = np.arange(len(line)) - before[line]
        local = np.stack([np.zeros_like(j), j + 1, j + 2], axis=1)
        local[(groups[line] == 4) & (j == 1)] = (2, 3, 0)
        corner = self.line_first[rows][line][:, None] + local
        out = []
        for k, (value, has) in enumerate(self.fields):
            if k and not has[corner].all():
                out.append(None)
                continue
            array = value[corner]
            array[array > 0] -= 1
            out.append(array)
        return tuple(out)


def _triangulate(faces: np.ndarray) -> np.ndarray:
    """trimesh's triangulate_quads for a table of polygons of one size: all the quads' [0, 1, 2]
    then all their [2, 3, 0]; larger polygons as fans, polygon after polygon."""
    size = faces.shape[1]
    if size == 3:
        return faces
    if size == 4:
        return np.vstack((faces[:, [0, 1, 2]], faces[:, [2, 3, 0]]))
    fan = [(0, j + 1, j + 2) for j in range(size - 2)]
    return faces[:, np.asarray(fan).reshape(-1)].reshape(-1, 3)


def _remap(v, vt, has_vn, faces, faces_tex, faces_norm):
    """(vertices, faces, uv) of one piece: only the vertices it uses, split per attribute."""
    uv = None
    if faces_tex is not None:
        if faces_norm is not None and len(faces_norm) == len(faces):
            new_faces, mask_v, mask_vt, _ = _unmerge(faces, faces_tex, faces_norm)
        else:
            new_faces, mask_v, mask_vt = _unmerge(faces, faces_tex)
        if vt is not None:
            try:
                uv = vt[mask_vt]
            except IndexError:
                uv = None
        return v[mask_v], new_faces, uv
    if has_vn and faces_norm is not None and faces_norm.shape == faces.shape:
        new_faces, mask_v, _ = _unmerge(faces, faces_norm)
        return v[mask_v], new_faces, None
    if faces.size * 16 < len(v):  # a small piece of a large file: no pass over all vertices
        wrapped = np.where(faces < 0, faces + len(v), faces)
        if wrapped.min() < 0 or wrapped.max() >= len(v):
            raise _Unsupported  # trimesh raises IndexError
        used = np.unique(wrapped)  # ascending, as trimesh's mask keeps them
        return v[used], np.searchsorted(used, wrapped), None
    used = np.zeros(len(v), dtype=bool)
    used[faces] = True
    inverse = np.zeros(len(v), dtype=np.int64)
    inverse[used] = np.arange(int(used.sum()))
    return v[used], inverse[faces], None


def _unmerge(faces: np.ndarray, *others: np.ndarray) -> list[np.ndarray]:
    """One vertex per distinct (v, vt[, vn]) index tuple, ordered as trimesh orders them.

    trimesh packs each tuple into one uint64 (64 // k bits a column, offset to be positive),
    takes np.unique of those (so tuples sorted by their last column first, first occurrence),
    then argsorts the tuples by vertex index; the same arithmetic gives the same order.
    """
    stack = np.column_stack([faces.reshape(-1)] + [o.reshape(-1) for o in others])
    bits = 64 // stack.shape[1]
    limit = 2 ** (bits - 1) - 1
    if not (stack.max() < limit and stack.min() > -limit):
        raise _Unsupported  # trimesh hashes the raw bytes instead
    packed = np.zeros(len(stack), dtype=np.uint64)
    for k, column in enumerate((stack.T + (limit + 1)).astype(np.uint64)):
        np.bitwise_xor(packed, column << (k * bits), out=packed)
    _, unique, inverse = np.unique(packed, return_index=True, return_inverse=True)
    pairs = stack[unique]
    order = pairs[:, 0].argsort()
    pairs = pairs[order]
    remap = np.zeros(len(order), dtype=np.int64)
    remap[order] = np.arange(len(order))
    return [remap[inverse].reshape((-1, faces.shape[1]))] + list(pairs.T)


def _unique_name(start: str, taken: set[str]) -> str:
    """trimesh's util.unique_name: the name, else name_N counting on from a trailing _N."""
    if start and start not in taken:
        return start
    if start:
        fmt, increment = start + "_{}", 0
        head, sep, tail = start.rpartition("_")
        if sep:
            try:
                increment = int(tail)
                fmt = head + "_{}"
            except ValueError:
                pass
    else:
        fmt, increment = "geometry_{}", 0
    for i in range(increment + 1, 2 + increment + len(taken)):
        if fmt.format(i) not in taken:
            return fmt.format(i)
    raise _Unsupported
