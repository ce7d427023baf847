// Conservative mode's test of one triangle against one column, shared by
// voxelize_conservative.frag.glsl and voxelize_conservative.comp.glsl (gl.shader_source
// includes it), so both compute exactly the same voxels.
// The triangle meets the closed column (i, j) in a convex polygon whose corners are
// (a) triangle corners inside the pixel square, (b) square corners inside the triangle's
// projection (on the triangle's plane) and (c) crossings of triangle edges with square sides.
// Its depth range [w_lo, w_hi] is the range over those points, and the voxels met are exactly
// k = ceil(w_lo) - 1 .. floor(w_hi). The candidates are enumerated without arrays (llvmpipe
// spills dynamically indexed arrays). A relative MARGIN widens the square and the range so
// float32 rounding never drops an exact contact: the result is a superset of the exact set by
// at most such ties. Needs: uniform int u_depth.
// FITTED == 1: column (i, j) has its own slices, voxel k spanning base depths
// [near + k s, near + (k+1) s] with s = (far - near) / D, (near, far) from u_range at the column
// (empty columns: far < near). The same range [w_lo, w_hi] then meets the slabs
// k = ceil((w_lo - near) / s) - 1 .. floor((w_hi - near) / s): the range is taken into the
// column's slices before the rule above.
const float MARGIN = 1e-5;
#if FITTED
uniform sampler2D u_range;   // (near, far) per column of the whole grid, base slices
#endif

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

// The voxels k_first..k_last of column ``pixel`` (its lower corner) that triangle (a, b, c)
// meets; false when it meets none.
bool voxel_run(vec2 pixel, vec3 a, vec3 b, vec3 c, out int k_first, out int k_last) {
    float m = MARGIN * max(max(abs(pixel.x), abs(pixel.y)), 1.0);
    square_lo = pixel - m;
    square_hi = pixel + 1.0 + m;
    w_lo = 3.0e38;
    w_hi = -3.0e38;
    corner(a);
    corner(b);
    corner(c);
    edge(a, b);
    edge(b, c);
    edge(c, a);
    // Square corners inside the projected triangle: the plane's depth there.
    vec2 e1 = b.xy - a.xy, e2 = c.xy - a.xy;
    float area = e1.x * e2.y - e1.y * e2.x;
    if (area != 0.0) {
        for (int s = 0; s < 4; ++s) {
            vec2 p = vec2((s & 1) == 0 ? square_lo.x : square_hi.x, (s & 2) == 0 ? square_lo.y : square_hi.y);
            vec2 r = p - a.xy;
            float l1 = (r.x * e2.y - r.y * e2.x) / area;
            float l2 = (e1.x * r.y - e1.y * r.x) / area;
            if (l1 >= 0.0 && l2 >= 0.0 && l1 + l2 <= 1.0) take(a.z + l1 * (b.z - a.z) + l2 * (c.z - a.z));
        }
    }
    if (w_lo > w_hi) return false;
    float mw = MARGIN * max(max(abs(w_lo), abs(w_hi)), 1.0);
#if FITTED
    vec2 range = texelFetch(u_range, ivec2(pixel), 0).xy;
    if (!(range.y > range.x)) return false;
    float scale = float(u_depth) / (range.y - range.x);
    w_lo = (w_lo - range.x) * scale;
    w_hi = (w_hi - range.x) * scale;
    mw *= scale;
#endif
    // Clamp before int conversion; the closed-box rule keeps contacts with the faces w = 0, D.
    float depth = float(u_depth);
    k_first = max(int(ceil(clamp(w_lo - mw, -1.0, depth + 1.0))) - 1, 0);
    k_last = min(int(floor(clamp(w_hi + mw, -1.0, depth + 1.0))), u_depth - 1);
    return k_first <= k_last;
}
