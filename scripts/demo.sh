#!/usr/bin/env bash
# The `make demo` job: voxelize each scene in sample_scenes/ into out/ and
# describe each result with `slicemap info`. Stops at the first failure and
# echoes every command before running it.
#
# Environment: SLICEMAP (default .venv/bin/slicemap), OUT (default out),
# RESOLUTION (optional: passed as --resolution N to every voxelize).
set -euo pipefail
cd "$(dirname "$0")/.."

SLICEMAP=${SLICEMAP:-.venv/bin/slicemap}
OUT=${OUT:-out}
SCENES=sample_scenes

resolution_opt=()
if [[ -n ${RESOLUTION:-} ]]; then
    resolution_opt=(--resolution "$RESOLUTION")
fi

run() {
    printf '+ %s\n' "$*"
    "$@"
}

# voxelize SCENE_FILE MODE: writes $OUT/NAME.MODE.exr, then prints its summary.
voxelize() {
    local scene=$1 mode=$2
    local name
    name=$(basename "${scene%.*}")
    local target=$OUT/$name.$mode.exr
    run "$SLICEMAP" voxelize "$scene" --mode "$mode" "${resolution_opt[@]}" -o "$target"
    run "$SLICEMAP" info "$target"
}

mkdir -p "$OUT"

# Surface voxelization: every scene, closed or not.
voxelize "$SCENES/creature.obj" surface
voxelize "$SCENES/room.gltf" surface
voxelize "$SCENES/tree.glb" surface

# Solid voxelization fills the inside, so it needs a closed (watertight) mesh:
# only the creature is one.
voxelize "$SCENES/creature.obj" solid

# The paper's surface mode leaves holes; conservative mode does not, and check proves it.
voxelize "$SCENES/tree.glb" conservative
echo "# check runs the numba CPU oracle: compiled by the bootstrap, else on this first use (~20 s, then cached)"
run "$SLICEMAP" check "$SCENES/creature.obj" --mode conservative -r 128

# Volume of the closed creature from its solid slicemap (trimesh's exact volume: 0.215756).
run "$SLICEMAP" volume "$OUT/creature.solid.exr"

# Effects: transmittance shadows of the tree's semi-transparent leaves, and the creature as glass.
run "$SLICEMAP" shadow "$SCENES/tree.glb" -o "$OUT/shadow_tree.png" \
    --eye -4.5 4.2 6 --look-at -0.9 1.0 -0.6 --fov 45 --size 960 720
run "$SLICEMAP" refract "$SCENES/creature.obj" -o "$OUT/refract_creature.png" \
    --size 960 720 -r 512 --absorb 0.6 0.25 0.08

# Shadow-volume culling and clamping in the room: the fill saved, with identical shadows.
run "$SLICEMAP" cull "$SCENES/room.gltf" --receivers 'floor,wall_*' \
    --casters 'table,lamp,chair,crate_*,balloon,satellite' \
    --eye 5.2 4.6 5.0 --look-at 0.4 0.5 -0.9 --fov 42 \
    --render "$OUT/cull_room.png" --report "$OUT/cull.json"

# Formats other tools read.
run "$SLICEMAP" convert "$OUT/creature.solid.exr" "$OUT/creature.binvox"
run "$SLICEMAP" convert "$OUT/creature.solid.exr" "$OUT/creature.vox"

# The machine-readable summary, as a script would consume it.
run "$SLICEMAP" info "$OUT/creature.solid.exr" --json

echo "demo: results in $OUT/"
