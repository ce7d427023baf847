"""`make bench` part for `slicemap cull`: the cost of culling and clamping next to the fill it saves.

On the generated many-caster scene (``caster_field`` of tests/cull_oracles.py: boxes over a large
floor, a roof with boxes in its shadow) this times, each as the median of ``--repeats`` runs in one
process after a warm-up run (shader compilation, numba caches):

* building the receiver slicemap from the light (conservative voxelization of the floor),
* building every caster's shadow volume,
* rule (a) and clamping, rule (c), rule (b),

and counts the shadow-volume fill at the camera's resolution with and without culling and
clamping (GL_SAMPLES_PASSED per caster), with the number of differing shadow pixels (must be 0).

    .venv/bin/python bench/cull.py [--casters 400] [--resolution 512] [--size 800 600] [--tiles 1]

``run(...)`` returns the same numbers as a dict (for bench/run.py).
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
for _path in (REPO, REPO / "tests"):  # the package, and tests/cull_oracles.py (the scene)
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))


def run(casters: int = 400, resolution: int = 512, size: tuple[int, int] = (800, 600), tiles: int = 1,
        repeats: int = 3, seed: int = 0) -> dict[str, Any]:
    """Time the cull pipeline on the many-caster scene; returns timings (ms) and fill counts."""
    import numpy as np

    from slicemap_cli import gl
    from cull_oracles import caster_field
    from slicemap_cli.effects import cull
    from slicemap_cli.effects.camera import Camera
    from slicemap_cli.effects.cull import gl as cull_gl
    from slicemap_cli.effects.light import Light

    scene = caster_field(casters, 120.0, seed=seed)
    light = Light.directional((0.35, -1.0, 0.25))
    receiver_objects = cull.select_objects(scene, ["floor"], "receivers")
    caster_objects = [o for o in scene.objects if o.name != "floor"]
    receivers = scene.select(["floor"])
    camera = Camera(np.array([-20.0, 25.0, 35.0]), np.array([-25.0, 0.0, -10.0]), fov=50,
                         width=size[0], height=size[1])
    stages: dict[str, list[float]] = {}

    def timed(name: str, work: Any) -> Any:
        start = time.perf_counter()
        out = work()
        stages.setdefault(name, []).append(time.perf_counter() - start)
        return out

    with gl.context() as ctx:
        renderer = gl.renderer(ctx)
        result = passes = rmap = None
        for attempt in range(repeats + 1):
            grid = timed("grid", lambda: cull.light_grid(light, receivers.used_vertices(), resolution))
            rmap = timed("receiver_slicemap", lambda: cull.build_receiver_map(receivers, grid, ctx=ctx))
            result = timed("cull_and_clamp", lambda: cull.cull_casters(
                scene, light, rmap, caster_objects, camera, tiles=tiles, receivers=["floor"]))
            for key, value in result.seconds.items():
                stages.setdefault(f"  {key}", []).append(value)
            passes = timed("fill_measurement", lambda: cull_gl.measure(ctx, scene, result, camera))
            if attempt == 0:  # warm-up: shader compilation and first-call costs
                stages.clear()
    report = cull.report(result, passes, [o.id for o in receiver_objects])
    totals = report["totals"]
    out = {
        "scene": f"caster_field({casters}, seed={seed}): {len(scene.objects)} objects, {len(scene.faces)} triangles",
        "renderer": renderer,
        "machine": f"{platform.machine()}, python {platform.python_version()}",
        "light_grid": rmap.grid.describe(),
        "camera": f"{size[0]}x{size[1]}",
        "tiles": tiles,
        "repeats": repeats,
        "ms": {k: round(1000 * statistics.median(v), 2) for k, v in stages.items()},
        "casters": totals["casters"],
        "culled_by": totals["culled_by"],
        "kept": totals["kept"],
        "polygons_before": totals["polygons_before"],
        "polygons_after": totals["polygons_after"],
        "fill_before": totals["fill_before"],
        "fill_after": totals["fill_after"],
        "fill_ratio": totals["fill_ratio"],
        "differing_pixels": totals["differing_pixels"],
    }
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--casters", type=int, default=400)
    parser.add_argument("--resolution", type=int, default=512, help="light grid columns on the longest side")
    parser.add_argument("--size", type=int, nargs=2, default=(800, 600), metavar=("W", "H"))
    parser.add_argument("--tiles", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", action="store_true", help="print the result as JSON only")
    args = parser.parse_args(argv)
    result = run(args.casters, args.resolution, tuple(args.size), args.tiles, args.repeats)
    if args.json:
        print(json.dumps(result))
        return result
    print(f"slicemap cull bench: {result['scene']}")
    print(f"  {result['renderer']}; light grid {result['light_grid']}; camera {result['camera']}; "
          f"tiles {result['tiles']}; median of {result['repeats']}")
    for stage, ms in result["ms"].items():
        print(f"  {stage:<24s} {ms:9.2f} ms")
    print(f"  casters {result['casters']}: kept {result['kept']}, culled {result['culled_by']}")
    print(f"  polygons {result['polygons_before']} -> {result['polygons_after']}")
    print(f"  fill {result['fill_before']} -> {result['fill_after']} fragments: {result['fill_ratio']}x less; "
          f"differing shadow pixels {result['differing_pixels']}")
    return result


if __name__ == "__main__":
    main()
