"""Shadow files: the render as PNG, its per-pixel maps as OpenEXR, and the light slicemaps (one
file per opacity layer, each carrying its layer's description and the light)."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import FormatError, SlicemapError
from ...io.atomic import write_atomically
from ...scene import Scene
from ...slicemap import Slicemap
from ..light import Light
from .layers import META_KEY, SHADOW_LIGHTS, Layer, LightMaps, check_opacity
from .render import ShadowRender


def write_maps_exr(render: ShadowRender, path: str | os.PathLike[str], meta: dict[str, Any] | None = None) -> Path:
    """Write T, n and depth as FLOAT channels of an OpenEXR image (row 0 at the top), atomically.

    ``meta`` goes to a ``slicemapShadow`` string attribute as JSON (light, camera, ...).
    """
    try:
        import OpenEXR
    except ImportError:
        raise FormatError(f"{path}: writing .exr needs the OpenEXR python package "
                          "(pip install 'OpenEXR>=3.3')") from None
    channels = {
        "T": np.ascontiguousarray(render.transmittance, dtype=np.float32),
        "n": np.ascontiguousarray(render.blockers, dtype=np.float32),
        "depth": np.ascontiguousarray(render.depth, dtype=np.float32),
    }
    header: dict[str, Any] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if meta:
        header["slicemapShadow"] = json.dumps(meta, sort_keys=True)

    def fill(fp: Any) -> None:
        try:
            OpenEXR.File(header, dict(channels)).write(fp)
        except Exception as exc:  # noqa: BLE001 - OpenEXR raises RuntimeError/ValueError/TypeError
            raise FormatError(f"{path}: OpenEXR could not write the maps ({exc})") from None

    return write_atomically(Path(path), fill)


def layer_paths(path: str | os.PathLike[str], count: int) -> list[Path]:
    """Files of a ``count``-layer set: ``light.exr``, ``light.layer1.exr``, ``light.layer2.exr``..."""
    first = Path(path)
    return [first] + [first.with_name(f"{first.stem}.layer{i}{first.suffix}") for i in range(1, count)]


def save_light_maps(maps: LightMaps, path: str | os.PathLike[str], format: str | None = None) -> list[Path]:
    """Write every layer as a slicemap file (see ``layer_paths``); returns the paths written.

    With no layers (nothing casts a shadow) an empty slicemap marked with 0 layers is written,
    so that the set still carries its grid, light and scene.
    """
    from ... import formats

    layers = maps.layers or [Layer(0.0, Slicemap.empty(maps.grid, meta={}), [])]
    written = []
    for index, (layer, target) in enumerate(zip(layers, layer_paths(path, len(layers)))):
        sm = Slicemap(layer.slicemap.words, maps.grid, layer.slicemap.mode, dict(layer.slicemap.meta))
        sm.meta[META_KEY] = {
            "layer": index,
            "layers": len(maps.layers),
            "alpha": float(layer.alpha),
            "objects": list(layer.objects),
            "light": maps.light.to_metadata(),
        }
        written.append(formats.write(sm, target, format=format))
    return written


def check_belongs(slicemap: Slicemap, scene: Scene, path: str | os.PathLike[str]) -> None:
    """Refuse a slicemap that was not made from ``scene``'s file (by sha256)."""
    name = Path(os.fspath(path)).name
    scene_name = Path(scene.source).name if scene.source else "this scene"
    made_from = slicemap.meta.get("source_sha256") or ""
    if not made_from:
        raise SlicemapError(f"{name} does not say which scene it was made from; make it again from {scene_name}")
    if scene.sha256 and made_from != scene.sha256:
        source = slicemap.meta.get("source") or "another scene"
        if Path(str(source)).name == scene_name:
            raise SlicemapError(f"{name} was made from a different version of {scene_name} "
                                "(sha256 differs); make it again")
        raise SlicemapError(f"{name} was made from {source}, not {scene_name}")


def load_light_maps(
    path: str | os.PathLike[str],
    scene: Scene,
    opacity: float | None = None,
    scope: str = "transparent",
    format: str | None = None,
    files: list[Path] | None = None,
) -> LightMaps:
    """Read a layer set written by ``save_light_maps``, or any orthographic slicemap; each file
    read is appended to ``files`` when given.

    A plain slicemap (from ``slicemap voxelize``) is one layer of alpha ``opacity`` (default 1)
    with the light along its grid's w axis. Every file must come from ``scene``'s file
    (``check_belongs``) and the layers of a set must share one grid and light.
    """
    from ... import formats

    check_opacity(opacity, scope)
    first = formats.read(path, format=format)
    check_belongs(first, scene, path)
    if files is not None:
        files.append(Path(path))
    light = Light.from_grid(first.grid)
    info = first.meta.get(META_KEY)
    if not isinstance(info, dict):
        alpha = 1.0 if opacity is None else float(opacity)
        layer = Layer(alpha, first, list(first.meta.get("objects") or []))
        return LightMaps(light, first.grid, [layer] if alpha > 0 else [])
    count = info.get("layers")
    if not isinstance(count, int) or count < 0 or info.get("layer") != 0:
        raise FormatError(f"{path}: not the first file of a shadow layer set "
                          f"(layer {info.get('layer')!r} of {count!r})")
    light = Light.from_metadata(info.get("light") or {}, SHADOW_LIGHTS)
    layers = []
    for index, target in enumerate(layer_paths(path, max(count, 1))):
        sm = first if index == 0 else _read_layer(target, format)
        if index:
            check_belongs(sm, scene, target)
            if files is not None:
                files.append(target)
        if count == 0:
            break
        part = sm.meta.get(META_KEY)
        if not isinstance(part, dict) or part.get("layer") != index or part.get("layers") != count:
            raise FormatError(f"{target}: not layer {index} of the {count}-layer set {Path(path).name}")
        if not sm.grid.same_as(first.grid):
            raise FormatError(f"{target}: its grid differs from {Path(path).name}'s")
        try:
            alpha = float(part["alpha"])
        except (KeyError, TypeError, ValueError):
            raise FormatError(f"{target}: layer without a valid alpha") from None
        layers.append(Layer(alpha, sm, list(part.get("objects") or [])))
    return LightMaps(light, first.grid, layers).with_opacity(opacity, scope)


def _read_layer(target: Path, format: str | None) -> Slicemap:
    from ... import formats

    if not target.exists():
        raise FormatError(f"{target}: missing layer file of the shadow set")
    return formats.read(target, format=format)
