#version 430
// voxelize --attributes in conservative mode on the rasterizer path: the words pass's rectangles
// again (conservative.vert.glsl, conservative.geom.glsl with ATTRS, same tiles); each fragment's
// column gets the run of voxels conservative.common.glsl's voxel_run finds (the words pass's own
// test), and each voxel of it one contact sample (attributes.common.glsl's add_contact; the rules
// of attributes_conservative, the oracle). Writes nothing to its target.
// Injected: WANT_COLOR, TALLY, WANT_NORMAL, CONSERVATIVE (= 1), FITTED (conservative.common.glsl).
flat in vec3 g_a;
flat in vec3 g_b;
flat in vec3 g_c;
flat in uint g_face;
uniform vec4 u_tile;
uniform int u_depth;
#include "triangles.common.glsl"
layout(location = 0) out uint nothing;

#include "attributes.common.glsl"
#include "conservative.common.glsl"

// The middle of voxel (pixel, k) in base slices (fitted: of the column's slab k).
float voxel_centre_w(vec2 pixel, int k) {
#if FITTED
    vec2 range = texelFetch(u_range, ivec2(pixel), 0).xy;
    return range.x + (float(k) + 0.5) * (range.y - range.x) / float(u_depth);
#else
    return float(k) + 0.5;
#endif
}

void main() {
    vec2 pixel = floor(gl_FragCoord.xy) + u_tile.xy;
    nothing = 0u;
    int k_first, k_last;
    if (!voxel_run(pixel, g_a, g_b, g_c, k_first, k_last)) discard;
    for (int k = k_first; k <= k_last; ++k) add_contact(g_face, ivec2(pixel), k, voxel_centre_w(pixel, k), u_depth);
}
