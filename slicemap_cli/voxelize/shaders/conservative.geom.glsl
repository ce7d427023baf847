#version 330 core
// Conservative coverage: instead of the triangle, draw the pixel-aligned rectangle of every
// column whose closed square may touch it (its bounding box pushed out to pixel boundaries,
// with a hair of margin so that exact contacts on a pixel edge are kept). The fragment shader
// decides exactly which of those columns the triangle reaches, and over which depths, from the
// three corners handed over as flat varyings.
// CULL_SMALL == 1: only rectangles wider than u_max_point pixels (the rest were drawn as points,
// voxelize_conservative_points.vert.glsl, which decides with the same arithmetic).
// ATTRS == 1 (voxelize --attributes, attributes_conservative.frag.glsl): also hands over the
// triangle's index.
// Injected: CULL_SMALL, ATTRS.
#ifndef ATTRS
#define ATTRS 0
#endif
layout(triangles) in;
layout(triangle_strip, max_vertices = 4) out;

in vec3 v_grid[];
uniform vec4 u_tile;   // (u0, v0, tile width, tile height) in pixels
flat out vec3 g_a;
flat out vec3 g_b;
flat out vec3 g_c;
#if ATTRS
flat out uint g_face;
#endif

const float MARGIN = 1e-4;
#if CULL_SMALL
uniform float u_max_point;
#endif

void emit(vec2 corner, vec3 a, vec3 b, vec3 c) {
    g_a = a;
    g_b = b;
    g_c = c;
#if ATTRS
    g_face = uint(gl_PrimitiveIDIn);
#endif
    gl_Position = vec4(2.0 * (corner - u_tile.xy) / u_tile.zw - 1.0, 0.0, 1.0);
    EmitVertex();
}

void main() {
    vec3 a = v_grid[0], b = v_grid[1], c = v_grid[2];
    vec2 lo = floor(min(min(a.xy, b.xy), c.xy) - MARGIN);
    vec2 hi = ceil(max(max(a.xy, b.xy), c.xy) + MARGIN);
    lo = max(lo, u_tile.xy);
    hi = min(hi, u_tile.xy + u_tile.zw);
    if (any(greaterThanEqual(lo, hi))) return;
#if CULL_SMALL
    if (!(max(hi.x - lo.x, hi.y - lo.y) > u_max_point)) return;
#endif
    emit(vec2(lo.x, lo.y), a, b, c);
    emit(vec2(hi.x, lo.y), a, b, c);
    emit(vec2(lo.x, hi.y), a, b, c);
    emit(vec2(hi.x, hi.y), a, b, c);
    EndPrimitive();
}
