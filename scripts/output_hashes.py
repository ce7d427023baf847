"""Hash what the CLI writes for a fixed set of scene x grid x mode x path cases, so that a
refactor can be checked to leave every output byte-identical.

    python scripts/output_hashes.py > before.json      # on the old code
    python scripts/output_hashes.py --compare before.json

Each case runs the real ``slicemap`` group in this process (one GL context per command, as a
user's run has). Files are hashed whole; JSON printed on stdout is hashed with its timing and
memory fields dropped, since those change run to run.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

from click.testing import CliRunner

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_scenes"
# ../shared/scenes beside the checkout (or beside a folder above it, for a git worktree)
SHARED = next((p / "shared" / "scenes" for p in REPO.parents if (p / "shared" / "scenes").is_dir()),
              REPO.parent / "shared" / "scenes")

# keys whose values differ between identical runs
VOLATILE = re.compile(r"(time|seconds|elapsed|rss|_ms$|^ms$|_s$|timings|stages)", re.I)


def scrub(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: scrub(v) for k, v in value.items() if not VOLATILE.search(k)}
    if isinstance(value, list):
        return [scrub(v) for v in value]
    return value


def cases() -> list[tuple[str, dict[str, str], list[str]]]:
    """(name, env, argv) with ``{out}`` for the case's output folder."""
    scenes = {"creature": SAMPLES / "creature.obj", "room": SAMPLES / "room.gltf", "tree": SAMPLES / "tree.glb"}
    bunny = SHARED / "classic" / "stanford-bunny.obj"
    if bunny.is_file():
        scenes["bunny"] = bunny
    grids = {
        "regular": [],
        "fitted": ["--grid", "fitted"],
        "viewdir": ["--view-dir", "-0.4", "-1", "-0.3"],
        "persp": ["--eye", "2", "3", "1", "--look-at", "0", "0", "0", "--fov", "70"],
        "axisy": ["--axis", "y", "--size", "48", "40", "64"],
    }
    paths = {"cpu": ({}, ["--backend", "cpu"]), "raster": ({"SLICEMAP_GL_SCAN": "raster"}, []),
             "compute": ({"SLICEMAP_GL_SCAN": "compute"}, [])}
    out: list[tuple[str, dict[str, str], list[str]]] = []
    for sname, scene in scenes.items():
        for gname, gargs in grids.items():
            for mode in ("surface", "solid", "conservative"):
                for pname, (env, pargs) in paths.items():
                    if mode == "conservative" and pname == "raster":
                        continue  # conservative has one GL path
                    res = [] if gname == "axisy" else ["-r", "48"]
                    out.append((f"vox/{sname}/{gname}/{mode}/{pname}", env,
                                ["voxelize", str(scene), "--mode", mode, *res, *gargs, *pargs,
                                 "-o", "{out}/v.exr", "--json"]))
    c, t, r = str(scenes["creature"]), str(scenes["tree"]), str(scenes["room"])
    more = [
        ("vox/robust", {}, ["voxelize", t, "--mode", "solid", "--robust", "-r", "40", "-o", "{out}/v.exr"]),
        ("vox/npy", {}, ["voxelize", c, "--mode", "solid", "-r", "40", "-o", "{out}/v.npy"]),
        ("vox/u32", {}, ["voxelize", r, "-r", "40", "-o", "{out}/v.u32"]),
        ("vox/bounds", {}, ["voxelize", c, "--bounds", "0", "0", "0", "1", "1", "1", "-r", "32", "-o", "{out}/v.exr"]),
        ("vox/voxsize", {}, ["voxelize", r, "--voxel-size", "0.1", "-o", "{out}/v.exr"]),
        ("vox/ndc", {}, ["voxelize", r, "--eye", "2", "3", "1", "--look-at", "0", "0", "0", "--fov", "70",
                         "--slice-spacing", "ndc", "-r", "40", "-o", "{out}/v.exr"]),
        ("vox/stream", {}, ["voxelize", c, "--mode", "solid", "-r", "96", "--stream", "--band-memory", "1",
                            "-o", "{out}/v.exr"]),
        ("vox/stream-npy", {}, ["voxelize", c, "--mode", "conservative", "-r", "96", "--stream", "--band-memory", "1",
                                "-o", "{out}/v.npy"]),
        ("vox/stream-fitted", {}, ["voxelize", t, "--grid", "fitted", "-r", "96", "--stream", "--band-memory", "1",
                                   "-o", "{out}/v.exr"]),
        ("vox/batch", {}, ["voxelize", c, t, "-r", "32", "-o", "{out}/"]),
        ("check/cons", {}, ["check", c, "--mode", "conservative", "-r", "48", "--json"]),
        ("check/solid", {}, ["check", c, "--mode", "solid", "-r", "48", "--json"]),
        ("check/fitted", {}, ["check", t, "--mode", "conservative", "--grid", "fitted", "-r", "48", "--json"]),
        ("volume/scene", {}, ["volume", c, "-r", "64", "--json"]),
        ("volume/room", {}, ["volume", r, "-r", "64", "--json"]),
        ("shadow/tree", {}, ["shadow", t, "-o", "{out}/s.png", "--size", "240", "180", "--light-resolution", "128",
                             "--save-slicemap", "{out}/light.exr", "--json"]),
        ("shadow/spot", {}, ["shadow", r, "-o", "{out}/s.png", "--size", "200", "150", "--light-pos", "2", "4", "2",
                             "--light-target", "0", "0", "0", "--light-fov", "60", "--json"]),
        ("refract/creature", {}, ["refract", c, "-o", "{out}/r.png", "--size", "200", "150", "-r", "96",
                                  "--absorb", "0.6", "0.25", "0.08", "--json"]),
        ("cull/room", {}, ["cull", r, "--receivers", "floor,wall_*", "--casters",
                           "table,lamp,chair,crate_*,balloon,satellite", "--light-resolution", "128",
                           "--render", "{out}/c.png", "--report", "{out}/c.json", "--save-slicemap", "{out}/rec.exr",
                           "--volumes", "{out}/vol.ply", "--size", "200", "150"]),
        ("cull/point", {}, ["cull", r, "--light-pos", "0.3", "6", "0.2", "--receivers", "floor", "--light-resolution", "96", "--report", "{out}/c.json",
                            "--tiles", "2"]),
        ("view/scene", {}, ["view", c, "-o", "{out}/v.png", "--size", "200", "150", "--json"]),
    ]
    out.extend(more)
    return out


def derived(scratch: Path) -> list[tuple[str, dict[str, str], list[str]]]:
    """Cases that read a slicemap written by an earlier case."""
    solid = scratch / "vox/creature/regular/solid/cpu/v.exr"
    fitted = scratch / "vox/tree/fitted/surface/cpu/v.exr"
    out = []
    for ext in ("binvox", "vox", "npz", "ply", "obj", "glb", "npy", "u32"):
        out.append((f"convert/solid/{ext}", {}, ["convert", str(solid), "{out}/o." + ext]))
    out += [
        ("convert/fitted/ply", {}, ["convert", str(fitted), "{out}/o.ply"]),
        ("convert/fitted/resample", {}, ["convert", str(fitted), "{out}/o.binvox", "--resample"]),
        ("convert/mc", {}, ["convert", str(solid), "{out}/o.obj", "--mesh", "marching-cubes"]),
        ("convert/back", {}, ["convert", str(scratch / "convert/solid/binvox/o.binvox"), "{out}/b.exr"]),
        ("info/solid", {}, ["info", str(solid), "--json"]),
        ("info/fitted", {}, ["info", str(fitted), "--json"]),
        ("volume/solid", {}, ["volume", str(solid), "--json"]),
        ("volume/fitted", {}, ["volume", str(scratch / "vox/creature/fitted/solid/cpu/v.exr"), "--json"]),
        ("view/slicemap", {}, ["view", str(solid), "-o", "{out}/v.png", "--size", "160", "120"]),
        ("view/montage", {}, ["view", str(solid), "-o", "{out}/m.png", "--montage", "--tile", "48"]),
        ("refract/slicemap", {}, ["refract", str(SAMPLES / "creature.obj"), "--slicemap", str(solid),
                                  "-o", "{out}/r.png", "--size", "160", "120"]),
        ("shadow/slicemap", {}, ["shadow", str(SAMPLES / "tree.glb"), "--slicemap",
                                 str(scratch / "shadow/tree/light.exr"), "-o", "{out}/s.png", "--size", "160", "120"]),
    ]
    return out


# the cases whose outputs derived() reads: run even when --only leaves them out
PREREQUISITES = {"vox/creature/regular/solid/cpu", "vox/tree/fitted/surface/cpu", "vox/creature/fitted/solid/cpu",
                 "shadow/tree", "convert/solid/binvox"}


def neutral(data: bytes, scratch: Path) -> bytes:
    """Text with the run's folders replaced by fixed names, so that where the checkout and the
    scratch folder lie does not change a hash."""
    for folder, name in ((scratch, b"<scratch>"), (SHARED, b"<shared>"), (REPO, b"<repo>")):
        data = data.replace(str(folder).encode(), name)
    return data


def run_case(cli: Any, scratch: Path, name: str, env: dict[str, str], argv: list[str]) -> dict[str, Any]:
    folder = scratch / name
    folder.mkdir(parents=True, exist_ok=True)
    args = [a.replace("{out}", str(folder)) for a in argv]
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        result = CliRunner().invoke(cli, ["-q", *args], catch_exceptions=True)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    record: dict[str, Any] = {"exit": result.exit_code}
    if result.exit_code:
        message = (getattr(result, "stderr", "") or result.output or repr(result.exception)).strip()
        record["error"] = neutral(message.encode(), scratch).decode().splitlines()[-1][:300] if message else ""
    stdout = neutral(result.stdout_bytes if hasattr(result, "stdout_bytes") else result.output.encode(), scratch)
    try:
        doc = json.loads(stdout)
        record["stdout"] = hashlib.sha256(json.dumps(scrub(doc), sort_keys=True).encode()).hexdigest()[:16]
    except ValueError:
        record["stdout"] = hashlib.sha256(stdout).hexdigest()[:16] if stdout else ""
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            data = path.read_bytes()
            if path.suffix == ".json":
                try:
                    data = json.dumps(scrub(json.loads(neutral(data, scratch))), sort_keys=True).encode()
                except ValueError:
                    pass
            record[str(path.relative_to(folder))] = hashlib.sha256(data).hexdigest()[:16]
    return record


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--compare", type=Path, help="a JSON written by an earlier run")
    parser.add_argument("--keep", type=Path, help="keep the outputs in this folder")
    parser.add_argument("--only", action="append", default=[], metavar="PREFIX",
                        help="run only the cases whose name starts with PREFIX (repeatable)")
    opts = parser.parse_args()
    from slicemap_cli.cli.main import cli

    scratch = Path(tempfile.mkdtemp(prefix="slicemap-hashes-")) if opts.keep is None else opts.keep
    results: dict[str, Any] = {}
    try:
        wanted = tuple(opts.only)
        for name, env, argv in cases():
            if not wanted or name.startswith(wanted) or name in PREREQUISITES:
                results[name] = run_case(cli, scratch, name, env, argv)
        for name, env, argv in derived(scratch):
            if not wanted or name.startswith(wanted) or name in PREREQUISITES:
                results[name] = run_case(cli, scratch, name, env, argv)
    finally:
        if opts.keep is None:
            shutil.rmtree(scratch, ignore_errors=True)
    if opts.compare is None:
        json.dump(results, sys.stdout, indent=1, sort_keys=True)
        print()
        return 0
    before = json.loads(opts.compare.read_text())
    names = set(results) if opts.only else set(before) | set(results)
    changed = [k for k in sorted(names) if before.get(k) != results.get(k)]
    for k in changed:
        print(f"CHANGED {k}: {before.get(k)} -> {results.get(k)}")
    print(f"{len(results)} cases, {len(changed)} changed")
    return 1 if changed else 0


if __name__ == "__main__":
    sys.exit(main())
