#version 330 core
// Conservative mode: set every voxel whose closed box [i, i+1] x [j, j+1] x [k, k+1] meets the
// triangle, as voxelize_conservative.common.glsl computes it for one column.
// POINTS == 1: drawn as one point sprite per triangle (voxelize_conservative_points.vert.glsl),
// a square that covers the triangle's rectangle; the rectangle is computed again here (the same
// arithmetic) and pixels outside it are dropped first, so exactly the geometry shader's
// rectangle's pixels are shaded. A rectangle wider than u_max_point is the vertex shader's
// marker: it only sets bit 1 of the flag.
// FLAG == 1: the extra target flag (R8UI) follows the slab. OVERFLOW == 1: bit 0 of the flag is
// set by a fragment whose run of voxels reaches outside the rendered slices [u_span.x, u_span.y)
// (see voxelize.frag.glsl).
// Injected: N_TARGETS, POINTS, FLAG, OVERFLOW, FITTED (see the common file).
flat in vec3 g_a;
flat in vec3 g_b;
flat in vec3 g_c;
uniform vec4 u_tile;
uniform int u_first_slice;
uniform int u_depth;
layout(location = 0) out uvec4 slab[N_TARGETS];
#if POINTS
uniform float u_max_point;
const float RECT_MARGIN = 1e-4;   // voxelize_conservative.geom.glsl's MARGIN
#endif
#if FLAG
layout(location = N_TARGETS) out uint flag;
#endif
#if OVERFLOW
uniform ivec2 u_span;
#endif

#include "conservative.common.glsl"

void main() {
    vec2 pixel = floor(gl_FragCoord.xy) + u_tile.xy;
#if POINTS
    {
        vec2 lo = floor(min(min(g_a.xy, g_b.xy), g_c.xy) - RECT_MARGIN);
        vec2 hi = ceil(max(max(g_a.xy, g_b.xy), g_c.xy) + RECT_MARGIN);
        lo = max(lo, u_tile.xy);
        hi = min(hi, u_tile.xy + u_tile.zw);
        if (max(hi.x - lo.x, hi.y - lo.y) > u_max_point) {
            for (int t = 0; t < N_TARGETS; ++t) slab[t] = uvec4(0u);
#if FLAG
            flag = 2u;
#endif
            return;
        }
        if (any(lessThan(pixel, lo)) || any(greaterThanEqual(pixel, hi))) discard;
    }
#endif
    int k_first, k_last;
    if (!voxel_run(pixel, g_a, g_b, g_c, k_first, k_last)) discard;
#if FLAG && OVERFLOW
    flag = (k_first < u_span.x || k_last >= u_span.y) ? 1u : 0u;
#elif FLAG
    flag = 0u;
#endif
    // The run k_first..k_last covers words k_first / 32 .. k_last / 32 (0 <= k_first): those in
    // between are full, the first starts at bit k_first % 32, the last ends at bit k_last % 32.
    int word_first = k_first >> 5;
    int word_last = k_last >> 5;
    uint first_bits = 0xFFFFFFFFu << uint(k_first & 31);
    uint last_bits = 0xFFFFFFFFu >> uint(31 - (k_last & 31));
    for (int t = 0; t < N_TARGETS; ++t) {
        uvec4 word;
        for (int c = 0; c < 4; ++c) {
            int q = (u_first_slice >> 5) + 4 * t + c;   // this word's index in the column
            uint bits = (q == word_first ? first_bits : 0xFFFFFFFFu) & (q == word_last ? last_bits : 0xFFFFFFFFu);
            word[c] = (q < word_first || q > word_last) ? 0u : bits;
        }
        slab[t] = word;
    }
}
