#version 330 core
// One fragment per covered pixel centre. Its depth w (grid units) becomes bits of the column:
//   SOLID == 0 (surface): the bit of slice min(floor(w), D-1), for 0 <= w <= D; OR-combined.
//   SOLID == 1: the bits of every slice whose centre lies beyond w (k + 0.5 > w); XOR-combined,
//               so a closed surface leaves exactly the slices whose centres are inside.
// The pass covers slices [u_first_slice, u_first_slice + 128 * N_TARGETS): 4 uint words per target.
// FITTED == 1: each column's slices span its own (near, far) in base slices, read from u_range
// (this tile's columns; empty columns hold (0, -1)): w = D (w - near) / (far - near), clamped.
// OVERFLOW == 1: the passes render only the words [u_span.x, u_span.y) / 32 (the geometry's
// depth range); a fragment whose bits would reach outside them (or, for solid, whose bits above
// them would not all be set) writes 1 to the extra target overflow, and the caller renders
// every word instead. Below the span words stay 0; above it (solid) they repeat slice
// u_span.y - 1. A bound that is the grid's own edge is passed as -/+2^30.
// Injected: N_TARGETS, SOLID, FITTED, OVERFLOW.
noperspective in float v_depth;
uniform int u_first_slice;
uniform int u_depth;
uniform float u_eye_ratio;   // near / far when slices are uniform in eye depth, else 1
#if FITTED
uniform sampler2D u_range;   // RG32F (near, far), texel (x, y) = tile pixel (x, y)
#endif
layout(location = 0) out uvec4 slab[N_TARGETS];
#if OVERFLOW
uniform ivec2 u_span;
layout(location = N_TARGETS) out uint overflow;
#endif

#include "depth.common.glsl"

void main() {
    float w = v_depth;
#if FITTED
    vec2 range = texelFetch(u_range, ivec2(gl_FragCoord.xy), 0).xy;
#else
    vec2 range = vec2(0.0);
#endif
    if (!slice_depth(w, range)) discard;
#if SOLID
    int first_inside = int(floor(w - 0.5)) + 1;   // first slice whose centre is beyond w
#if OVERFLOW
    overflow = (first_inside < u_span.x || first_inside >= u_span.y) ? 1u : 0u;
#endif
    for (int t = 0; t < N_TARGETS; ++t) {
        uvec4 word;
        for (int c = 0; c < 4; ++c) {
            int lo = u_first_slice + 128 * t + 32 * c;
            int shift = first_inside - lo;
            word[c] = shift <= 0 ? 0xFFFFFFFFu : (shift >= 32 ? 0u : (0xFFFFFFFFu << uint(shift)));
        }
        slab[t] = word;
    }
#else
    if (w < 0.0 || w > float(u_depth)) discard;
    int local = min(int(floor(w)), u_depth - 1) - u_first_slice;
#if OVERFLOW
    int slice = local + u_first_slice;
    overflow = (slice < u_span.x || slice >= u_span.y) ? 1u : 0u;
    if ((local < 0 || local >= 128 * N_TARGETS) && overflow == 0u) discard;
#else
    if (local < 0 || local >= 128 * N_TARGETS) discard;
#endif
    uvec4 word = uvec4(0u);
    word[(local >> 5) & 3] = 1u << uint(local & 31);
    for (int t = 0; t < N_TARGETS; ++t) {
        slab[t] = (t == (local >> 7)) ? word : uvec4(0u);
    }
#endif
}
