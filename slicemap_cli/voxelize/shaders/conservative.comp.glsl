#version 430
// Conservative mode on GL 4.3+, without the rasterizer: one invocation per triangle walks the
// columns of its pixel-aligned rectangle (voxelize_conservative.geom.glsl's, the same
// arithmetic, clipped to the grid) and ORs the voxels voxel_run finds into u_words with image
// atomics. No per-primitive setup (what costs most on a software rasterizer), and the same
// voxels as the fragment shader path, column for column.
// ATTRS == 1: voxelize --attributes instead of the words: each voxel of the run is one contact
// sample (attributes.common.glsl's add_contact) in the words made before; the image is not written.
// Injected: LARGE, FITTED (see the common file), ATTRS (and, with ATTRS, WANT_COLOR, TALLY and
// CONSERVATIVE = 1).
#ifndef ATTRS
#define ATTRS 0
#endif
#include "compute.common.glsl"
#if ATTRS
#include "attributes.common.glsl"
#endif

const float RECT_MARGIN = 1e-4;   // voxelize_conservative.geom.glsl's MARGIN
#include "conservative.common.glsl"

#if ATTRS
// The middle of voxel (pixel, k) in base slices (fitted: of the column's slab k).
float voxel_centre_w(vec2 pixel, int k) {
#if FITTED
    vec2 range = texelFetch(u_range, ivec2(pixel), 0).xy;
    return range.x + (float(k) + 0.5) * (range.y - range.x) / float(u_depth);
#else
    return float(k) + 0.5;
#endif
}
#endif

void column(uint t, vec2 pixel, vec3 a, vec3 b, vec3 c) {
    int k_first, k_last;
    if (!voxel_run(pixel, a, b, c, k_first, k_last)) return;
#if ATTRS
    for (int k = k_first; k <= k_last; ++k) add_contact(t, ivec2(pixel), k, voxel_centre_w(pixel, k), u_depth);
    return;
#endif
    int word_first = k_first >> 5;
    int word_last = k_last >> 5;
    ivec2 texel = ivec2(pixel) - u_origin;
    if (word_first < u_first_word || word_last >= u_first_word + u_layers) {
        atomicAdd(overflow, 1u);
        return;
    }
    uint first_bits = 0xFFFFFFFFu << uint(k_first & 31);
    uint last_bits = 0xFFFFFFFFu >> uint(31 - (k_last & 31));
    for (int q = word_first; q <= word_last; ++q) {
        uint bits = (q == word_first ? first_bits : 0xFFFFFFFFu) & (q == word_last ? last_bits : 0xFFFFFFFFu);
        imageAtomicOr(u_words, ivec3(texel, q - u_first_word), bits);
    }
}

void main() {
    uint i;
    vec3 a, b, c;
    if (!this_triangle(i, a, b, c)) return;
    vec2 lo = floor(min(min(a.xy, b.xy), c.xy) - RECT_MARGIN);
    vec2 hi = ceil(max(max(a.xy, b.xy), c.xy) + RECT_MARGIN);
    // inside the grid and this image's columns (the caller's other bands take the rest)
    lo = max(lo, max(vec2(0.0), vec2(u_origin)));
    hi = min(hi, min(u_grid, vec2(u_origin + u_size)));
    if (any(greaterThanEqual(lo, hi))) return;
    vec2 size = hi - lo;
#if LARGE
    uint width = uint(size.x), n = uint(size.x) * uint(size.y);
    for (uint p = gl_LocalInvocationID.x; p < n; p += 64u) {
        column(i, lo + vec2(float(p % width), float(p / width)), a, b, c);
    }
#else
    if (size.x * size.y > LARGE_PIXELS) {
        large[atomicAdd(large_count, 1u)] = i;
        return;
    }
    for (float y = lo.y; y < hi.y; y += 1.0) {
        for (float x = lo.x; x < hi.x; x += 1.0) {
            column(i, vec2(x, y), a, b, c);
        }
    }
#endif
}
