"""What a surface looks like, for ``voxelize --attributes``: materials, UVs, vertex colours.

Read only when ``load_scene(..., attributes=True)`` asks (the voxels of a plain run never need
them). The model is glTF's and OBJ's common part:

- a ``Material`` per glTF material (file order) or OBJ ``newmtl`` (first use order), then one
  ``default`` material for faces without one (glTF's spec default: white; OBJ: grey 0.8);
- its colour is ``factor`` (linear RGBA: glTF ``baseColorFactor``, OBJ ``Kd`` and ``d``) times
  the texture (``TextureRef``: glTF ``baseColorTexture`` with its sampler and
  ``KHR_texture_transform``, OBJ ``map_Kd``) sampled at the face's UVs, times the vertex colour
  (glTF ``COLOR_0``, linear);
- UVs are in glTF's convention (0, 0) = the image's top-left corner; OBJ's ``vt`` (origin at the
  bottom) is flipped to it at load time, and ``KHR_texture_transform`` is applied at load time
  too (it is affine, so it commutes with interpolation).

Textures are referenced here and decoded later, only for the colour attribute
(``scene.textures.decode_textures``), with limits on their decoded size.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

#: glTF sampler wrap modes and filters (spec 5.26).
REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT = 10497, 33071, 33648
NEAREST, LINEAR = 9728, 9729
WRAP_MODES = (REPEAT, CLAMP_TO_EDGE, MIRRORED_REPEAT)


@dataclass
class TextureRef:
    """A base-colour texture not yet decoded.

    ``load`` returns the encoded bytes (PNG, JPEG ...) or raises OSError / ValueError; ``name``
    says where they come from, for messages. ``wrap_s``/``wrap_t`` are glTF wrap codes and
    ``nearest`` is True where the sampler's magFilter is NEAREST (else bilinear).
    """

    name: str
    load: Callable[[], bytes]
    wrap_s: int = REPEAT
    wrap_t: int = REPEAT
    nearest: bool = False
    key: str = ""  # one decode per distinct image


@dataclass
class Material:
    """One material of a scene: its label (name, index in ``Scene.materials``) and colour."""

    name: str
    factor: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    texture: TextureRef | None = None


@dataclass
class SurfaceAttributes:
    """Per-face and per-corner attributes of a Scene (``Scene.surface``), in its face order.

    Attributes
    ----------
    materials : list of Material
    face_material : (F,) int32
        Index into ``materials``.
    vertex_uv : (V, 2) float64
        UV of each vertex of the parsed instances, joined, in the material's texCoord set (glTF
        convention, transform applied); 0 where the mesh has none.
    corner_index : (F, 3) int32 or int64
        Row of ``vertex_uv`` (and of ``vertex_color``'s source) of each corner: the UVs stay
        per vertex, as the file has them, until a pass asks for ``corner_uv``.
    vertex_color : (F, 3, 4) float64 or None
        Linear RGBA vertex colour of each corner (1 for an instance without); None where no
        instance has vertex colours (``has_vertex_color``).
    warnings : list of str
        What could not be read (a missing UV set, an unreadable accessor).

    ``corner_uv`` (F, 3, 2) and ``corner_color`` (F, 3, 4) float64 are made on first use: the
    CPU kernels read them per corner; the GL pass gathers its float32 table from the vertices.
    """

    materials: list[Material]
    face_material: np.ndarray
    vertex_uv: np.ndarray
    corner_index: np.ndarray
    vertex_color: np.ndarray | None
    warnings: list[str] = field(default_factory=list)
    _corner_uv: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def has_vertex_color(self) -> bool:
        return self.vertex_color is not None

    @property
    def corner_uv(self) -> np.ndarray:
        if self._corner_uv is None:
            self._corner_uv = self.vertex_uv[self.corner_index]
        return self._corner_uv

    @property
    def corner_color(self) -> np.ndarray:
        if self.vertex_color is None:
            return np.ones((len(self.face_material), 3, 4))
        return self.vertex_color

    def select(self, rows: np.ndarray) -> "SurfaceAttributes":
        color = None if self.vertex_color is None else self.vertex_color[rows]
        return SurfaceAttributes(self.materials, self.face_material[rows], self.vertex_uv, self.corner_index[rows],
                                 color, list(self.warnings))


def texture_transform(info: dict) -> tuple[np.ndarray | None, int | None]:
    """(2x3 matrix or None, texCoord override or None) of a textureInfo's KHR_texture_transform.

    uv' = T(offset) . R(rotation) . S(scale) . (u, v, 1), with R = [[cos, sin], [-sin, cos]] as
    the extension specifies.
    """
    ext = info.get("extensions", {}) if isinstance(info, dict) else {}
    tt = ext.get("KHR_texture_transform") if isinstance(ext, dict) else None
    if not isinstance(tt, dict):
        return None, None
    offset = np.asarray(tt.get("offset", [0.0, 0.0]), dtype=np.float64).reshape(2)
    rotation = float(tt.get("rotation", 0.0))
    scale = np.asarray(tt.get("scale", [1.0, 1.0]), dtype=np.float64).reshape(2)
    c, s = np.cos(rotation), np.sin(rotation)
    rs = np.array([[c, s], [-s, c]]) @ np.diag(scale)
    matrix = np.hstack([rs, offset[:, None]])
    tex_coord = tt.get("texCoord")
    return matrix, int(tex_coord) if isinstance(tex_coord, int) and not isinstance(tex_coord, bool) else None


def apply_uv_transform(uv: np.ndarray, matrix: np.ndarray | None) -> np.ndarray:
    """(V, 2) UVs through a 2x3 affine matrix (None: unchanged)."""
    if matrix is None:
        return uv
    return uv @ matrix[:, :2].T + matrix[:, 2]
