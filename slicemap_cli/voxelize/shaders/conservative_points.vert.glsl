#version 330 core
// Conservative mode without a geometry shader (slow on software rasterizers): one point per
// triangle, its corner indices as the attribute and the grid-space vertices in u_vertices
// (RGB32F, vertex i at texel (i % VERTEX_ROW, i / VERTEX_ROW)). The point is the square around
// the pixel-aligned rectangle the geometry shader draws (voxelize_conservative.geom.glsl, the
// same arithmetic), its side the rectangle's longer side; the fragment shader (POINTS == 1)
// computes the rectangle again and drops the square's pixels outside it. A rectangle wider than
// u_max_point pixels is left to the geometry shader (CULL_SMALL == 1 there draws exactly those):
// it becomes a one-pixel marker on tile pixel u_marker that only sets bit 1 of the fragment
// shader's flag target, so the caller knows to run that pass. Empty rectangles are not drawn.
// Only the corners are varyings: each one costs the rasterizer's setup time per point.
// Injected: VERTEX_ROW.
in uvec3 in_face;
uniform sampler2D u_vertices;
uniform vec4 u_tile;   // (u0, v0, tile width, tile height) in pixels
uniform float u_max_point;
uniform vec2 u_marker;   // a pixel of the tile that is cleared and read back
flat out vec3 g_a;
flat out vec3 g_b;
flat out vec3 g_c;

const float MARGIN = 1e-4;

vec3 vertex(uint i) {
    return texelFetch(u_vertices, ivec2(int(i % uint(VERTEX_ROW)), int(i / uint(VERTEX_ROW))), 0).xyz;
}

void main() {
    vec3 a = vertex(in_face.x), b = vertex(in_face.y), c = vertex(in_face.z);
    vec2 lo = floor(min(min(a.xy, b.xy), c.xy) - MARGIN);
    vec2 hi = ceil(max(max(a.xy, b.xy), c.xy) + MARGIN);
    lo = max(lo, u_tile.xy);
    hi = min(hi, u_tile.xy + u_tile.zw);
    g_a = a;
    g_b = b;
    g_c = c;
    if (any(greaterThanEqual(lo, hi))) {
        // Nothing to draw: an empty rectangle, far outside the viewport.
        gl_PointSize = 1.0;
        gl_Position = vec4(4.0, 4.0, 0.0, 1.0);
        return;
    }
    float side = max(hi.x - lo.x, hi.y - lo.y);
    if (side > u_max_point) {
        gl_PointSize = 1.0;
        gl_Position = vec4(2.0 * (u_marker + 0.5) / u_tile.zw - 1.0, 0.0, 1.0);
        return;
    }
    gl_PointSize = side;
    gl_Position = vec4(2.0 * (0.5 * (lo + hi) - u_tile.xy) / u_tile.zw - 1.0, 0.0, 1.0);
}
