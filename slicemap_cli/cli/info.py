"""``slicemap info``: what is in a slicemap or a scene file."""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from . import options

if TYPE_CHECKING:
    from ..scene import Scene
    from ..slicemap import Slicemap



@click.command(short_help="Describe a slicemap or a scene.")
@click.argument("path", metavar="FILE", callback=options.stdin_input)
@options.format_option
@options.allow_external_uris_option
@options.json_option
@options.force_tty_option
def info(path: str, fmt: str | None, allow_external_uris: bool, as_json: bool) -> None:
    """Describe FILE: a slicemap (.exr, .npy, .u32, or '-' for stdin) or a scene (.glb, .gltf,
    .obj, .ply).

    For a sequence manifest (voxelize --frames): the grid, the animation and each frame's
    time, file and voxels. For a slicemap: W x H x D, voxel size, world bounds, mode, occupied voxels and their
    fraction, bytes; for a fitted grid (voxelize --grid fitted) also the empty columns and the
    mean depth resolution gain over the regular grid. For a scene: triangles, objects with their triangle counts, bounds and
    whether each object is watertight; for an animated glTF its animations (duration, channels),
    skins and morph targets.

    \b
    Examples:
      slicemap info tree.exr
      slicemap info room.gltf --json
      slicemap info walk.json   (a sequence manifest)
      slicemap voxelize tree.glb -o - | slicemap info -
    """
    from .. import formats
    from ..scene import EXTENSIONS, load_scene

    from ..formats.manifest import looks_like_manifest

    if path != "-" and fmt is None and looks_like_manifest(path):
        report = sequence_report(path)
    elif path != "-" and fmt is None and _readable_kind(path) is None and Path(path).suffix.lower() in EXTENSIONS:
        report = scene_report(load_scene(path, allow_external_uris=allow_external_uris))
        animation = animation_report(path, allow_external_uris) if Path(path).suffix.lower() in (".gltf", ".glb") else None
        if animation is not None:
            report["animation"] = animation
    else:
        slicemap = formats.read(path, format=fmt)
        report = slicemap_report(slicemap, path)
    if as_json:
        options.emit_json(report)
    else:
        click.echo(render_text(report))


def _readable_kind(path: str) -> None:
    """Refuse a directory, or a name whose extension is neither a slicemap's nor a scene's."""
    from .. import formats
    from ..errors import SlicemapError
    from ..scene import EXTENSIONS

    if os.path.isdir(path):
        raise SlicemapError(f"{path}: is a folder, not a slicemap or scene file")
    suffix = Path(path).suffix.lower()
    if suffix in EXTENSIONS or suffix[1:] in formats.registry:
        return
    known = (f"slicemaps: {', '.join('.' + name for name in formats.registry)}; "
             f"scenes: {', '.join(sorted(EXTENSIONS))}")
    what = f"unknown file type '{suffix}'" if suffix else "no file extension to tell what it is"
    raise SlicemapError(f"{path}: {what} ({known}); pass --format for a slicemap")


def animation_report(path: str, allow_external_uris: bool) -> dict[str, Any] | None:
    """Animations (name, start, end, duration, channels per path), skins (joints) and morph
    targets of a glTF file; an 'error' entry when its animation data cannot be used; None for a
    file without any of them."""
    from ..errors import SlicemapError
    from ..scene.rig import has_animation_data, load_rig

    if not has_animation_data(path):
        return None
    try:
        rig = load_rig(path, allow_external_uris=allow_external_uris)
    except SlicemapError as exc:
        return {"error": str(exc)}
    skins = rig.header.get("skins", [])
    return {
        "animations": [{"index": i, "name": a.name, "start": a.start, "end": a.end, "duration": a.duration,
                        "channels": len(a.channels), "paths": a.paths} for i, a in enumerate(rig.animations)],
        "skins": [{"index": i, "joints": len(s.get("joints", []))} for i, s in enumerate(skins)],
        "morph_targets": rig.morph_target_count,
    }


def sequence_report(path: str) -> dict[str, Any]:
    from ..formats.manifest import read_manifest

    seq = read_manifest(path)
    grid = seq.grid()
    frames = seq.frames
    return {
        "kind": "sequence", "file": path, "mode": seq.doc.get("mode"), "source": seq.doc.get("source", ""),
        "animation": seq.doc.get("animation"), "grid": grid.describe(),
        "width": grid.width, "height": grid.height, "slices": grid.depth,
        "world_bounds": grid.world_bounds().tolist(),
        "planned": seq.doc.get("planned"), "complete": bool(seq.doc.get("complete")),
        "frames": [dict(f, exists=seq.frame_path(f).is_file()) for f in frames],
    }


def _sequence_text(report: dict[str, Any]) -> str:
    anim = report["animation"] or {}
    lines = [
        f"file:        {report['file']} (sequence manifest)",
        f"grid:        {report['grid']} ({report['mode']})",
        f"world box:   {_vec(report['world_bounds'][0])} .. {_vec(report['world_bounds'][1])}",
        f"source:      {report['source']}, animation '{anim.get('name', '')}' ({anim.get('start', 0):g} to {anim.get('end', 0):g} s)",
        f"frames:      {len(report['frames'])} of {report['planned']}" + ("" if report["complete"] else " (incomplete)"),
    ]
    for f in report["frames"]:
        missing = "" if f["exists"] else "  (missing)"
        lines.append(f"  {f['frame']:>6}  {f['time']:>9.4f} s  {f['file']}  {f['voxels']} voxels{missing}")
    return "\n".join(lines)


def _animation_text(anim: dict[str, Any]) -> list[str]:
    if "error" in anim:
        return [f"animation:   not usable ({anim['error']})"]
    lines = []
    for a in anim["animations"]:
        paths = ", ".join(f"{n} {p}" for p, n in a["paths"].items())
        lines.append(f"animation:   {a['index']}: '{a['name']}' {a['duration']:.4g} s ({a['start']:g} to "
                     f"{a['end']:g}), {a['channels']} channels ({paths})")
    for skin in anim["skins"]:
        lines.append(f"skin:        {skin['index']}: {skin['joints']} joints")
    if anim["morph_targets"]:
        lines.append(f"morph:       {anim['morph_targets']} morph target weights")
    return lines


def slicemap_report(slicemap: Slicemap, path: str) -> dict[str, Any]:
    from ..grid import fitted_summary

    grid = slicemap.grid
    count = slicemap.count()
    voxels = grid.width * grid.height * grid.depth
    return {
        "kind": "slicemap",
        "file": path,
        "mode": slicemap.mode,
        "width": grid.width,
        "height": grid.height,
        "slices": grid.depth,
        "view": grid.view,
        "voxel_size": grid.voxel_size.tolist() if grid.is_affine else None,
        "grid": grid.describe(),
        "slice_mapping": grid.slice_mapping,
        "world_bounds": grid.world_bounds().tolist(),
        "grid_to_world": grid.grid_to_world.tolist(),
        "voxels": voxels,
        "voxels_set": count,
        "fraction": count / voxels,
        "bits_bytes": slicemap.nbytes,
        "file_bytes": os.path.getsize(path) if path != "-" and os.path.isfile(path) else None,
        "source": slicemap.meta.get("source", ""),
        "source_sha256": slicemap.meta.get("source_sha256", ""),
        "fitted": fitted_summary(grid),
    }


def scene_report(scene: Scene) -> dict[str, Any]:
    counts = {o.id: o.face_count for o in scene.objects}
    return {
        "kind": "scene",
        "file": scene.source,
        "sha256": scene.sha256,
        "triangles": scene.triangle_count,
        "bounds": scene.bounds().tolist(),
        "watertight": all(o.watertight for o in scene.objects),
        "objects": [
            {"id": o.id, "name": o.name, "triangles": counts[o.id], "watertight": o.watertight,
             "opacity": o.opacity, "alpha_mode": o.alpha_mode}
            for o in scene.objects
        ],
        "warnings": list(scene.warnings),
    }


def _vec(values: Any) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in values) + ")"


def render_text(report: dict[str, Any]) -> str:
    if report["kind"] == "sequence":
        return _sequence_text(report)
    if report["kind"] == "slicemap":
        size = report["voxel_size"]
        if size is None:
            edge = "varies (perspective grid)"
        elif max(size) - min(size) <= 1e-12 * max(size):
            edge = f"{size[0]:.6g}"
        else:
            edge = " x ".join(f"{s:.6g}" for s in size)
        lines = [
            f"file:        {report['file']}",
            f"grid:        {report['grid']} ({report['mode']})",
            f"voxel size:  {edge}" + (" (regular grid; a fitted column's slices are (far - near) / D of a regular slice)"
                                      if report.get("fitted") else ""),
            f"world box:   {_vec(report['world_bounds'][0])} .. {_vec(report['world_bounds'][1])}",
            f"occupied:    {report['voxels_set']} of {report['voxels']} ({100 * report['fraction']:.4g}%)",
            f"bits:        {report['bits_bytes']} bytes in memory"
            + (f", {report['file_bytes']} bytes on disk" if report["file_bytes"] is not None else ""),
        ]
        fit = report.get("fitted")
        if fit is not None:
            gain = "n/a" if fit["mean_depth_gain"] is None else f"{fit['mean_depth_gain']:.4g}x"
            lines.append(f"fitted:      depth fitted per column; {fit['empty_columns']} of {fit['columns']} "
                         f"columns empty; mean depth resolution gain {gain} over the regular grid")
        if report["source"]:
            lines.append(f"source:      {report['source']} (sha256 {report['source_sha256'][:16]}...)")
        return "\n".join(lines)
    lines = [
        f"file:        {report['file']}",
        f"triangles:   {report['triangles']}",
        f"bounds:      {_vec(report['bounds'][0])} .. {_vec(report['bounds'][1])}",
        f"watertight:  {'yes' if report['watertight'] else 'no'}",
        f"objects:     {len(report['objects'])}",
    ]
    width = max((len(o["name"]) for o in report["objects"]), default=4)
    for o in report["objects"]:
        flags = [] if o["watertight"] else ["open"]
        if o["opacity"] < 1:
            flags.append(f"opacity {o['opacity']:.3g}")
        lines.append(f"  {o['id']:>4}  {o['name']:<{width}}  {o['triangles']:>9} triangles"
                     + (f"  ({', '.join(flags)})" if flags else ""))
    lines += _animation_text(report["animation"]) if report.get("animation") else []
    for warning in report["warnings"]:
        lines.append(f"warning:     {warning}")
    return "\n".join(lines)
