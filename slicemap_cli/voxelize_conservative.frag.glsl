#version 330 core
// Conservative mode: set every voxel whose closed box [i, i+1] x [j, j+1] x [k, k+1] meets the
// triangle. The triangle meets the closed column (i, j) in a convex polygon whose corners are
// (a) triangle corners inside the pixel square, (b) square corners inside the triangle's
// projection (on the triangle's plane) and (c) crossings of triangle edges with square sides.
// Its depth range [w_lo, w_hi] is the range over those points, and the voxels met are exactly
// k = ceil(w_lo) - 1 .. floor(w_hi). The candidates are enumerated without arrays (llvmpipe
// spills dynamically indexed arrays). A relative MARGIN widens the square and the range so
// float32 rounding never drops an exact contact: the result is a superset of the exact set by
// at most such ties.
// Injected: N_TARGETS.
flat in vec3 g_a;
flat in vec3 g_b;
flat in vec3 g_c;
uniform vec4 u_tile;
uniform int u_first_slice;
uniform int u_depth;
layout(location = 0) out uvec4 slab[N_TARGETS];

const float MARGIN = 1e-5;

vec2 square_lo;
vec2 square_hi;
float w_lo;
float w_hi;

void take(float w) {
    w_lo = min(w_lo, w);
    w_hi = max(w_hi, w);
}

void corner(vec3 p) {
    if (all(greaterThanEqual(p.xy, square_lo)) && all(lessThanEqual(p.xy, square_hi))) take(p.z);
}

// Crossings of edge p-q with the four sides of the square.
void edge(vec3 p, vec3 q) {
    vec3 d = q - p;
    if (d.x != 0.0) {
        for (int s = 0; s < 2; ++s) {
            float x = s == 0 ? square_lo.x : square_hi.x;
            float t = (x - p.x) / d.x;
            float y = p.y + t * d.y;
            if (t >= 0.0 && t <= 1.0 && y >= square_lo.y && y <= square_hi.y) take(p.z + t * d.z);
        }
    }
    if (d.y != 0.0) {
        for (int s = 0; s < 2; ++s) {
            float y = s == 0 ? square_lo.y : square_hi.y;
            float t = (y - p.y) / d.y;
            float x = p.x + t * d.x;
            if (t >= 0.0 && t <= 1.0 && x >= square_lo.x && x <= square_hi.x) take(p.z + t * d.z);
        }
    }
}

void main() {
    vec2 pixel = floor(gl_FragCoord.xy) + u_tile.xy;
    float m = MARGIN * max(max(abs(pixel.x), abs(pixel.y)), 1.0);
    square_lo = pixel - m;
    square_hi = pixel + 1.0 + m;
    w_lo = 3.0e38;
    w_hi = -3.0e38;
    corner(g_a);
    corner(g_b);
    corner(g_c);
    edge(g_a, g_b);
    edge(g_b, g_c);
    edge(g_c, g_a);
    // Square corners inside the projected triangle: the plane's depth there.
    vec2 e1 = g_b.xy - g_a.xy, e2 = g_c.xy - g_a.xy;
    float area = e1.x * e2.y - e1.y * e2.x;
    if (area != 0.0) {
        for (int s = 0; s < 4; ++s) {
            vec2 p = vec2((s & 1) == 0 ? square_lo.x : square_hi.x, (s & 2) == 0 ? square_lo.y : square_hi.y);
            vec2 r = p - g_a.xy;
            float l1 = (r.x * e2.y - r.y * e2.x) / area;
            float l2 = (e1.x * r.y - e1.y * r.x) / area;
            if (l1 >= 0.0 && l2 >= 0.0 && l1 + l2 <= 1.0) take(g_a.z + l1 * (g_b.z - g_a.z) + l2 * (g_c.z - g_a.z));
        }
    }
    if (w_lo > w_hi) discard;
    float mw = MARGIN * max(max(abs(w_lo), abs(w_hi)), 1.0);
    // Clamp before int conversion; the closed-box rule keeps contacts with the faces w = 0, D.
    float depth = float(u_depth);
    int k_first = max(int(ceil(clamp(w_lo - mw, -1.0, depth + 1.0))) - 1, 0);
    int k_last = min(int(floor(clamp(w_hi + mw, -1.0, depth + 1.0))), u_depth - 1);
    if (k_first > k_last) discard;
    for (int t = 0; t < N_TARGETS; ++t) {
        uvec4 word;
        for (int c = 0; c < 4; ++c) {
            int lo = u_first_slice + 128 * t + 32 * c;
            int a = clamp(k_first - lo, 0, 32);        // first bit of the run in this word
            int b = clamp(k_last - lo + 1, 0, 32);     // one past its last bit
            uint upto_b = b >= 32 ? 0xFFFFFFFFu : ((1u << uint(b)) - 1u);
            uint from_a = a >= 32 ? 0u : (0xFFFFFFFFu << uint(a));
            word[c] = upto_b & from_a;
        }
        slab[t] = word;
    }
}
