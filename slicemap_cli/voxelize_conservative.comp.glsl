#version 430
// Conservative mode on GL 4.3+, without the rasterizer: one invocation per triangle walks the
// columns of its pixel-aligned rectangle (voxelize_conservative.geom.glsl's, the same
// arithmetic, clipped to the grid) and ORs the voxels voxel_run finds into u_words with image
// atomics. No per-primitive setup (what costs most on a software rasterizer), and the same
// voxels as the fragment shader path, column for column.
// A rectangle of more than LARGE_PIXELS columns is queued in large[] instead; the LARGE == 1
// variant walks each queued one with a whole work group.
// u_words layer l holds word u_first_word + l of column u_origin + (x, y). A run reaching past
// the layers, or a column past the image, counts in overflow (the caller then falls back).
// Injected: LARGE, FITTED (see the common file).
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Vertices { float vertex_data[]; };   // x, y, z per vertex
layout(std430, binding = 1) readonly buffer Faces { uint face_data[]; };   // 3 indices per triangle
layout(std430, binding = 2) buffer Queue { uint overflow; uint large_count; uint large[]; };
layout(r32ui, binding = 0) uniform coherent uimage2DArray u_words;
uniform ivec2 u_origin;
uniform ivec2 u_size;
uniform int u_layers;
uniform int u_first_word;
uniform vec2 u_grid;   // grid width and height in columns
uniform int u_depth;
uniform uint u_count;  // triangles

const float RECT_MARGIN = 1e-4;   // voxelize_conservative.geom.glsl's MARGIN
const float LARGE_PIXELS = 64.0;

#include "voxelize_conservative.common.glsl"

vec3 vertex(uint v) {
    return vec3(vertex_data[3u * v], vertex_data[3u * v + 1u], vertex_data[3u * v + 2u]);
}

void column(vec2 pixel, vec3 a, vec3 b, vec3 c) {
    int k_first, k_last;
    if (!voxel_run(pixel, a, b, c, k_first, k_last)) return;
    int word_first = k_first >> 5;
    int word_last = k_last >> 5;
    ivec2 texel = ivec2(pixel) - u_origin;
    if (word_first < u_first_word || word_last >= u_first_word + u_layers
            || any(lessThan(texel, ivec2(0))) || any(greaterThanEqual(texel, u_size))) {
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
    uint group = gl_WorkGroupID.x + gl_WorkGroupID.y * gl_NumWorkGroups.x;
#if LARGE
    if (group >= large_count) return;
    uint i = large[group];
#else
    uint i = group * 64u + gl_LocalInvocationID.x;
    if (i >= u_count) return;
#endif
    vec3 a = vertex(face_data[3u * i]), b = vertex(face_data[3u * i + 1u]), c = vertex(face_data[3u * i + 2u]);
    vec2 lo = floor(min(min(a.xy, b.xy), c.xy) - RECT_MARGIN);
    vec2 hi = ceil(max(max(a.xy, b.xy), c.xy) + RECT_MARGIN);
    lo = max(lo, vec2(0.0));
    hi = min(hi, u_grid);
    if (any(greaterThanEqual(lo, hi))) return;
    vec2 size = hi - lo;
#if LARGE
    uint width = uint(size.x), n = uint(size.x) * uint(size.y);
    for (uint p = gl_LocalInvocationID.x; p < n; p += 64u) {
        column(lo + vec2(float(p % width), float(p / width)), a, b, c);
    }
#else
    if (size.x * size.y > LARGE_PIXELS) {
        large[atomicAdd(large_count, 1u)] = i;
        return;
    }
    for (float y = lo.y; y < hi.y; y += 1.0) {
        for (float x = lo.x; x < hi.x; x += 1.0) {
            column(vec2(x, y), a, b, c);
        }
    }
#endif
}
