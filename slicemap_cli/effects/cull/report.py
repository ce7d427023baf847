"""The cull report (JSON-ready: per caster verdict, intervals, polygons and fill; totals) and the
files ``slicemap cull`` writes: the clamped volumes as a mesh, renders as PNG."""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from ...errors import SlicemapError
from ...grid import Grid
from .results import RULES, CullResult


def interval_report(grid: Grid, intervals: Sequence[tuple[float, float]]) -> dict[str, Any]:
    """Intervals as slices (grid w) and, on orthographic grids, as metres along the light from the
    grid's first slice."""
    s = np.asarray(intervals, dtype=np.float64).reshape(-1, 2)
    w = grid.slice_coordinate(s)
    out: dict[str, Any] = {"slices": [[round(float(a), 4), round(float(b), 4)] for a, b in w]}
    if grid.is_affine:
        step = float(grid.voxel_size[2])
        out["metres"] = [[round(float(a) * step, 6), round(float(b) * step, 6)] for a, b in w]
    return out


def report(result: CullResult, passes: Any = None, receiver_ids: Sequence[int] = ()) -> dict[str, Any]:
    """The JSON-ready report: per caster verdict, intervals, polygons and fill; totals.

    ``passes`` (``gl.Passes``) adds fill and the shadow-mask comparison; without it those
    fields are None.
    """
    grid = result.receiver_map.grid
    casters = []
    for c in result.casters:
        pieces = [{"columns": list(p.columns), "tiles": p.tiles, **interval_report(grid, p.intervals)}
                  for p in c.pieces]
        near = float(grid.slice_coordinate(np.array([c.s_near]))[0]) if math.isfinite(c.s_near) else None
        casters.append({
            "name": c.name,
            "id": c.object_id,
            "volume": c.kind,
            "faces": c.faces,
            "status": c.status,
            "rule": c.rule,
            "reason": RULES.get(c.rule or "", None),
            "near_slice": None if near is None or not math.isfinite(near) else round(near, 4),
            "footprint_columns": c.footprint,
            "intervals": pieces[0]["slices"] if len(pieces) == 1 else None,
            "pieces": pieces,
            "polygons_before": c.full.triangle_count,
            "polygons_after": c.clamped.triangle_count if c.kept else 0,
            "fill_before": c.fill_before,
            "fill_after": c.fill_after if c.kept else (0 if c.fill_after is not None else None),
        })
    kept = sum(1 for c in result.casters if c.kept)
    fill_before = sum(c["fill_before"] for c in casters) if passes is not None else None
    fill_after = sum(c["fill_after"] for c in casters) if passes is not None else None
    totals: dict[str, Any] = {
        "casters": len(casters),
        "kept": kept,
        "culled": len(casters) - kept,
        "culled_by": result.culled_by(),
        "polygons_before": sum(c["polygons_before"] for c in casters),
        "polygons_after": sum(c["polygons_after"] for c in casters),
        "fill_before": fill_before,
        "fill_after": fill_after,
        "fill_ratio": (None if fill_before is None else
                       (round(fill_before / fill_after, 4) if fill_after else (None if fill_before else 1.0))),
    }
    if passes is not None:
        receivers = passes.receiver_mask(receiver_ids)
        full = passes.shadow_mask("full", receiver_ids)
        culled = passes.shadow_mask("culled", receiver_ids)
        totals.update({
            "receiver_pixels": int(receivers.sum()),
            "shadowed_pixels": int(full.sum()),
            "differing_pixels": int(np.count_nonzero(full != culled)),
        })
    rmap = result.receiver_map
    return {
        "light": result.light.to_metadata(),
        "receivers": list(result.receivers),
        "receiver_map": {
            "grid": grid.describe(),
            "mode": rmap.slicemap.mode,
            "voxels_set": rmap.slicemap.count(),
            "footprint_dilation": rmap.dilation,
            "depth_pad_slices": round(float(rmap.pad), 4),
            "grid_metadata": grid.to_metadata(),
        },
        "camera": result.camera.to_metadata() if result.camera is not None else None,
        "tiles": result.tiles,
        "max_intervals": result.max_intervals,
        "casters": casters,
        "totals": totals,
    }


VOLUME_FORMATS = (".obj", ".ply")


def write_volumes(result: CullResult, path: Any) -> Any:
    """Write the kept casters' clamped volumes, one object per caster, atomically.

    OBJ: one ``o NAME`` per caster. PLY: one mesh with a face property ``caster`` (the caster's
    index in the header comments ``comment caster K NAME``). Faces keep their orientation
    (outwards); vertices are not merged.
    """
    from pathlib import Path

    import trimesh

    from ...io.atomic import write_atomically

    target = Path(path)
    ext = target.suffix.lower()
    if ext not in VOLUME_FORMATS:
        raise SlicemapError(f"{target}: unknown volume mesh format '{ext or target.name}' "
                            f"(known: {', '.join(VOLUME_FORMATS)})")
    kept = [c for c in result.casters if c.kept and c.clamped.triangle_count]
    meshes = []
    for c in kept:
        tris = c.clamped.triangles()
        meshes.append(trimesh.Trimesh(tris.reshape(-1, 3), np.arange(len(tris) * 3).reshape(-1, 3), process=False))
    if ext == ".obj":
        tscene = trimesh.Scene()
        for c, mesh in zip(kept, meshes):
            tscene.add_geometry(mesh, geom_name=c.name, node_name=c.name)
        text = tscene.export(file_type="obj") if meshes else "# no volumes: every caster was culled\n"
        data = text.encode("utf-8") if isinstance(text, str) else text
    else:
        from trimesh.exchange.ply import export_ply

        if meshes:
            mesh = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
            mesh.face_attributes["caster"] = np.repeat(np.arange(len(meshes), dtype=np.int32),
                                                       [len(m.faces) for m in meshes])
        else:
            mesh = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64), process=False)
        data = export_ply(mesh, encoding="binary", include_attributes=True)
        comments = "".join(f"comment caster {k} {c.name}\n" for k, c in enumerate(kept)).encode("utf-8")
        head = data.index(b"\n", data.index(b"format")) + 1
        data = data[:head] + comments + data[head:]
    return write_atomically(target, lambda fp: fp.write(data))
