#version 430
// Surface and solid modes on GL 4.3+ without the rasterizer, for drivers where per-triangle
// setup is what costs most (a software rasterizer spends it on every small triangle): one
// invocation per triangle tests the pixel centres of its bounding box with raster_cpu's rules
// (canonical edges, simulation-of-simplicity ties, the plane through the corners) in float32,
// and sets each covered centre's bit with an image atomic:
//   SOLID == 0: the bit of slice min(floor(w), D - 1) for 0 <= w <= D, OR-combined;
//   SOLID == 1: one toggle bit at kstart = floor(w - 0.5) + 1 clamped to [0, D] (none at D),
//               XOR-combined; voxelize_prefix.comp.glsl then turns toggles into spans.
// Both triangles of a shared edge evaluate it bit for bit alike, so every centre of a closed
// mesh is crossed by exactly one of them and column parity holds (what solid needs).
// Centres outside the image's columns (u_origin, u_size) are left to the caller's other bands;
// a bit outside the layers counts in overflow.
// u_eye_ratio != 1 (eye-linear slices) and FITTED == 1 (each column's own (near, far) from
// u_range, the whole grid's; empty columns (0, -1)) remap w in voxelize_depth.common.glsl,
// the steps voxelize.frag.glsl takes too.
// ATTRS == 1: voxelize --attributes instead of the words: each covered centre is one sample
// (attributes.common.glsl) in the set voxels of the words made before (surface: its slice; solid:
// the two slices whose centres straddle the crossing); the image is not written.
// Injected: SOLID, LARGE, FITTED, ATTRS (and, with ATTRS, WANT_COLOR, TALLY and DEFER).
#ifndef ATTRS
#define ATTRS 0
#endif
#include "compute.common.glsl"
uniform float u_eye_ratio;   // near / far when slices are uniform in eye depth, else 1
#if FITTED
uniform sampler2D u_range;   // RG32F (near, far), texel (i, j) = column (i, j)
#endif
#include "depth.common.glsl"
#if ATTRS
#include "attributes.common.glsl"
#endif

// Edge p -> q in canonical order (lexicographically smaller (u, v) first): origin, direction,
// and the sign that makes sign * E(point) > 0 mean "on the inner side".
struct Edge { vec2 origin; vec2 direction; float sign; };

Edge canonical(vec2 p, vec2 q, float orient) {
    if (p.x < q.x || (p.x == q.x && p.y < q.y)) return Edge(p, q - p, orient);
    return Edge(q, p - q, -orient);
}

bool inside(Edge e, vec2 point) {
    precise float value = e.direction.x * (point.y - e.origin.y) - e.direction.y * (point.x - e.origin.x);
    // A centre on the edge counts as point + (eps, eps^2): the sign of -dv, else of du.
    if (value == 0.0) value = e.direction.y <= 0.0 ? 1.0 : -1.0;
    return value * e.sign > 0.0;
}

void set_bit(ivec2 column, int slice) {
    int layer = (slice >> 5) - u_first_word;
    ivec2 texel = column - u_origin;
    if (layer < 0 || layer >= u_layers) {
        atomicAdd(overflow, 1u);
        return;
    }
    uint bit = 1u << uint(slice & 31);
#if SOLID
    imageAtomicXor(u_words, ivec3(texel, layer), bit);
#else
    imageAtomicOr(u_words, ivec3(texel, layer), bit);
#endif
}

// Centre (i + 0.5, j + 0.5) against the triangle: its bit when covered.
void test_centre(uint t, ivec2 column, Edge e0, Edge e1, Edge e2, vec3 a, vec2 gradient) {
    vec2 centre = vec2(column) + 0.5;
    if (!inside(e0, centre) || !inside(e1, centre) || !inside(e2, centre)) return;
    float w = a.z + gradient.x * (centre.x - a.x) + gradient.y * (centre.y - a.y);
#if FITTED
    vec2 range = texelFetch(u_range, column, 0).xy;
#else
    vec2 range = vec2(0.0);
#endif
    if (!slice_depth(w, range)) return;
#if ATTRS && SOLID
    int ks = clamp(int(floor(w - 0.5)) + 1, 0, u_depth);
    take_sample(t, column, ks - 1, ks, u_depth);
#elif ATTRS
    if (w < 0.0 || w > float(u_depth)) return;
    int k = min(int(floor(w)), u_depth - 1);
    take_sample(t, column, k, k, u_depth);
#elif SOLID
    int kstart = clamp(int(floor(w - 0.5)) + 1, 0, u_depth);   // first slice whose centre is beyond w
    if (kstart < u_depth) set_bit(column, kstart);
#else
    if (w < 0.0 || w > float(u_depth)) return;
    set_bit(column, min(int(floor(w)), u_depth - 1));
#endif
}

void main() {
    uint t;
    vec3 a, b, c;
    if (!this_triangle(t, a, b, c)) return;
    precise float area = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
    if (area == 0.0 || isnan(area) || isinf(area)) return;
    float orient = area > 0.0 ? 1.0 : -1.0;
    Edge e0 = canonical(a.xy, b.xy, orient), e1 = canonical(b.xy, c.xy, orient), e2 = canonical(c.xy, a.xy, orient);
    vec2 gradient = vec2((b.z - a.z) * (c.y - a.y) - (c.z - a.z) * (b.y - a.y),
                         (c.z - a.z) * (b.x - a.x) - (b.z - a.z) * (c.x - a.x)) / area;
    // Centres i + 0.5 in [min, max] of the corners, inside the grid and this image's columns.
    vec2 lo = max(ceil(min(min(a.xy, b.xy), c.xy) - 0.5), max(vec2(0.0), vec2(u_origin)));
    vec2 hi = min(floor(max(max(a.xy, b.xy), c.xy) - 0.5), min(u_grid, vec2(u_origin + u_size)) - 1.0);
    if (any(greaterThan(lo, hi)) || any(isnan(lo)) || any(isnan(hi))) return;
    ivec2 first = ivec2(lo), size = ivec2(hi) - first + 1;
#if LARGE
    uint width = uint(size.x), n = uint(size.x) * uint(size.y);
    for (uint p = gl_LocalInvocationID.x; p < n; p += 64u) {
        test_centre(t, first + ivec2(int(p % width), int(p / width)), e0, e1, e2, a, gradient);
    }
#else
    if (float(size.x) * float(size.y) > LARGE_PIXELS) {
        large[atomicAdd(large_count, 1u)] = t;
        return;
    }
    for (int y = 0; y < size.y; ++y) {
        for (int x = 0; x < size.x; ++x) {
            test_centre(t, first + ivec2(x, y), e0, e1, e2, a, gradient);
        }
    }
#endif
}
