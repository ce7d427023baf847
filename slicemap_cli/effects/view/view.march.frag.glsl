#version 330 core
#extension GL_ARB_gpu_shader5 : enable
// Per pixel: the camera ray through a slicemap's voxels, to the first set one (effects/view.py).
//
// The ray p(t) = eye + t d (|d| = 1, t a world distance) in homogeneous grid coordinates is
// H(t) = h0 + t h1 with h0 = world_to_grid (eye, 1) and h1 = world_to_grid (d, 0); the grid
// point is H.xyz / H.w. A projective map takes lines to lines, so one traversal serves affine
// and perspective grids alike, and every boundary crossing is solved exactly in t:
//   coordinate a = c  <=>  t = (c h0.w - h0[a]) / (h1[a] - c h1.w).
// The march is a 2D DDA (Amanatides & Woo) over the columns (u, v); in each column it takes the
// slice range the ray's segment spans and finds the first set bit in ray order among those
// words (findLSB / findMSB), so its cost is ~ columns crossed + D / 32 words, not D steps.
// Third coordinate: the projective depth s; slices w = slice_of(s) (eye-linear grids), and on
// fitted grids w = D (w_b - near) / (far - near) with the column's range from u_range.
//
// Injected: EYE_LINEAR (0/1), FITTED (0/1).
// Words sit 4 to a texel: word q of column (i, j) is component q % 4 of layer q / 4.

uniform usampler2DArray u_bits;
uniform sampler2D u_range;      // FITTED: (near, far) of each column in base slices; NaN: empty
uniform ivec3 u_dims;           // W, H, D
uniform ivec3 u_lo;             // first column, row and slice holding a set voxel
uniform ivec3 u_hi;             // one past the last
uniform vec3 u_clip_lo;         // box the ray is clipped to, in (u, v, s)
uniform vec3 u_clip_hi;
uniform vec4 u_row0;            // rows of world_to_grid
uniform vec4 u_row1;
uniform vec4 u_row2;
uniform vec4 u_row3;
uniform vec4 u_h0;              // world_to_grid (eye, 1), from float64 on the CPU
uniform float u_ratio;          // EYE_LINEAR: near / far

uniform vec2 u_size;            // image W, H
uniform vec3 u_right;           // camera frame, unit
uniform vec3 u_up;
uniform vec3 u_forward;
uniform vec2 u_half_extent;     // tan(fov / 2) * aspect, tan(fov / 2)

uniform vec3 u_to_light;        // unit, world
uniform float u_ambient;
uniform vec3 u_color_near;      // linear colours at u_depth_range.x and .y (equal: one colour)
uniform vec3 u_color_far;
uniform vec2 u_depth_range;     // ray distances the colour ramp spans
uniform vec3 u_background;      // linear

layout(location = 0) out vec4 f_color;   // gamma-encoded; a = 0 on the background
layout(location = 1) out vec4 f_hit;     // t, world normal towards the camera; t = -1: background
layout(location = 2) out ivec4 f_voxel;  // i, j, k, face axis (0 u, 1 v, 2 w, 3 eye inside); -1: none

const float BIG = 1e30;
// Slices: a column's slice range is shrunk by this much so that a segment that only touches a
// slice boundary (float rounding) does not test the slice beyond it.
const float EPS = 1e-3;

vec4 h0;
vec4 h1;

#ifdef GL_ARB_gpu_shader5
int lowest_bit(uint x) { return findLSB(x); }
int highest_bit(uint x) { return findMSB(x); }
#else
// GLSL 3.30 has no findLSB/findMSB: binary searches (x != 0).
int lowest_bit(uint x) {
    int n = 0;
    if ((x & 0x0000FFFFu) == 0u) { n += 16; x >>= 16u; }
    if ((x & 0x000000FFu) == 0u) { n += 8; x >>= 8u; }
    if ((x & 0x0000000Fu) == 0u) { n += 4; x >>= 4u; }
    if ((x & 0x00000003u) == 0u) { n += 2; x >>= 2u; }
    if ((x & 0x00000001u) == 0u) { n += 1; }
    return n;
}
int highest_bit(uint x) {
    int n = 31;
    if ((x & 0xFFFF0000u) == 0u) { n -= 16; x <<= 16u; }
    if ((x & 0xFF000000u) == 0u) { n -= 8; x <<= 8u; }
    if ((x & 0xF0000000u) == 0u) { n -= 4; x <<= 4u; }
    if ((x & 0xC0000000u) == 0u) { n -= 2; x <<= 2u; }
    if ((x & 0x80000000u) == 0u) { n -= 1; }
    return n;
}
#endif

vec4 row(int a) { return a == 0 ? u_row0 : (a == 1 ? u_row1 : u_row2); }

// Grid coordinate a (0 u, 1 v, 2 s) at ray distance t.
float coord(int a, float t) { return (h0[a] + t * h1[a]) / (h0.w + t * h1.w); }

// Ray distance where coordinate a equals c; BIG when the ray runs parallel to that plane, or
// meets it only on the far side of a perspective grid's eye plane (H.w <= 0): there u = H.x / H.w
// runs on another branch, and along the ray's own branch u only tends to h1.x / h1.w.
float cross_at(int a, float c) {
    float den = h1[a] - c * h1.w;
    if (abs(den) <= 1e-30) return BIG;
    float t = (c * h0.w - h0[a]) / den;
    return h0.w + t * h1.w > 0.0 ? t : BIG;
}

// Projective depth s -> slice coordinate w, and back (grid.py: slice_coordinate / projective_depth).
float slice_of(float s) {
#if EYE_LINEAR
    float x = s / float(u_dims.z);
    float den = 1.0 - x * (1.0 - u_ratio);
    return den > 0.0 ? float(u_dims.z) * u_ratio * x / den : float(u_dims.z) + 1.0;
#else
    return s;
#endif
}

float depth_of(float w) {
#if EYE_LINEAR
    float x = w / float(u_dims.z);
    return float(u_dims.z) * x / (u_ratio + x * (1.0 - u_ratio));
#else
    return w;
#endif
}

// Keep the part of [t0, t1] where a + b t >= 0; a lower bound that moves t0 names the face.
void clip(float a, float b, int face, inout float t0, inout float t1, inout int entry) {
    if (b > 0.0) {
        float t = -a / b;
        if (t > t0) { t0 = t; entry = face; }
    } else if (b < 0.0) {
        t1 = min(t1, -a / b);
    } else if (a < 0.0) {
        t1 = -BIG;
    }
}

int cached_layer = -1;
uvec4 cached_texel = uvec4(0u);

uint word_at(ivec2 column, int q) {
    int layer = q >> 2;
    if (layer != cached_layer) {
        cached_layer = layer;
        cached_texel = texelFetch(u_bits, ivec3(column, layer), 0);
    }
    return cached_texel[q & 3];
}

// First set slice of the column among k0..k1 (k0 <= k1) in ray order, or -1.
int first_set(ivec2 column, int k0, int k1, bool rising) {
    cached_layer = -1;
    int q0 = k0 >> 5, q1 = k1 >> 5;
    for (int n = 0; n <= q1 - q0; ++n) {
        int q = rising ? q0 + n : q1 - n;
        uint word = word_at(column, q);
        if (q == q0) word &= 0xFFFFFFFFu << uint(k0 & 31);
        if (q == q1) word &= 0xFFFFFFFFu >> uint(31 - (k1 & 31));
        if (word != 0u) return q * 32 + (rising ? lowest_bit(word) : highest_bit(word));
    }
    return -1;
}

void main() {
    vec2 ndc = 2.0 * gl_FragCoord.xy / u_size - 1.0;
    vec3 d = normalize(u_forward + ndc.x * u_half_extent.x * u_right + ndc.y * u_half_extent.y * u_up);
    h0 = u_h0;
    h1 = vec4(dot(u_row0.xyz, d), dot(u_row1.xyz, d), dot(u_row2.xyz, d), dot(u_row3.xyz, d));

    // lo <= H[a] / H.w <= hi as two linear forms in t; together they also keep H.w > 0 (in
    // front of a perspective grid's eye).
    float t0 = 0.0, t1 = BIG;
    int entry = -1;
    for (int a = 0; a < 3; ++a) {
        clip(h0[a] - u_clip_lo[a] * h0.w, h1[a] - u_clip_lo[a] * h1.w, a, t0, t1, entry);
        clip(u_clip_hi[a] * h0.w - h0[a], u_clip_hi[a] * h1.w - h1[a], a + 3, t0, t1, entry);
    }

    float t_hit = -1.0;
    int axis_hit = -1;
    float plane_hit = 0.0;
    ivec3 voxel = ivec3(-1);
    if (t0 < t1) {
        // The column the ray enters first; on a side face of the clip box, that face's column.
        int i = clamp(int(floor(coord(0, t0))), u_lo.x, u_hi.x - 1);
        int j = clamp(int(floor(coord(1, t0))), u_lo.y, u_hi.y - 1);
        if (entry == 0) i = u_lo.x;
        if (entry == 3) i = u_hi.x - 1;
        if (entry == 1) j = u_lo.y;
        if (entry == 4) j = u_hi.y - 1;
        int axis_in = entry < 0 ? 3 : entry % 3;
        float plane_in = entry < 0 ? 0.0 : (entry < 3 ? u_clip_lo[entry] : u_clip_hi[entry - 3]);
        // du/dt = (h1.x h0.w - h0.x h1.w) / H.w^2: one sign along the whole ray.
        int su = int(sign(h1.x * h0.w - h0.x * h1.w));
        int sv = int(sign(h1.y * h0.w - h0.y * h1.w));
        int nu = su > 0 ? i + 1 : i;
        int nv = sv > 0 ? j + 1 : j;
        float tu = su != 0 ? cross_at(0, float(nu)) : BIG;
        float tv = sv != 0 ? cross_at(1, float(nv)) : BIG;
        float ta = t0;
        int columns = (u_hi.x - u_lo.x) + (u_hi.y - u_lo.y) + 1;
        for (int n = 0; n < columns; ++n) {
            float tb = min(min(tu, tv), t1);
            float wa = slice_of(coord(2, ta));
            float wb = slice_of(coord(2, tb));
            bool empty_column = false;
#if FITTED
            vec2 range = texelFetch(u_range, ivec2(i, j), 0).xy;
            empty_column = isnan(range.x);
            float scale = empty_column ? 0.0 : float(u_dims.z) / (range.y - range.x);
            wa = (wa - range.x) * scale;
            wb = (wb - range.x) * scale;
#endif
            if (!empty_column) {
                bool rising = wb >= wa;
                // Clamp in float before the int conversion: a fitted column's w may lie far out.
                float lo = clamp(min(wa, wb), -2.0, float(u_dims.z) + 2.0);
                float hi = clamp(max(wa, wb), -2.0, float(u_dims.z) + 2.0);
                int k0, k1;
                if (hi - lo < 2.0 * EPS) {
                    k0 = k1 = int(floor(0.5 * (lo + hi)));
                } else {
                    k0 = int(floor(lo + EPS));
                    k1 = int(floor(hi - EPS));
                }
                k0 = max(k0, u_lo.z);
                k1 = min(k1, u_hi.z - 1);
                int k = k0 <= k1 ? first_set(ivec2(i, j), k0, k1, rising) : -1;
                if (k >= 0) {
                    voxel = ivec3(i, j, k);
                    // The ray meets voxel k on the face it enters the column by, when the column
                    // segment starts inside slice k; otherwise on slice k's near face.
                    float wk = rising ? float(k) : float(k + 1);
                    bool at_entry = rising ? wk <= wa + EPS : wk >= wa - EPS;
                    if (at_entry) {
                        t_hit = ta;
                        axis_hit = axis_in;
                        plane_hit = plane_in;
                    } else {
                        float wbase = wk;
#if FITTED
                        wbase = range.x + wk * (range.y - range.x) / float(u_dims.z);
#endif
                        plane_hit = depth_of(wbase);
                        t_hit = clamp(cross_at(2, plane_hit), ta, tb);
                        axis_hit = 2;
                    }
                    break;
                }
            }
            if (tb >= t1) break;
            if (tu <= tv) {
                i += su;
                ta = tu;
                axis_in = 0;
                plane_in = float(nu);
                nu += su;
                tu = cross_at(0, float(nu));
                if (i < u_lo.x || i >= u_hi.x) break;
            } else {
                j += sv;
                ta = tv;
                axis_in = 1;
                plane_in = float(nv);
                nv += sv;
                tv = cross_at(1, float(nv));
                if (j < u_lo.y || j >= u_hi.y) break;
            }
        }
    }

    if (t_hit < 0.0) {
        f_color = vec4(pow(u_background, vec3(1.0 / 2.2)), 0.0);
        f_hit = vec4(-1.0, 0.0, 0.0, 0.0);
        f_voxel = ivec4(-1);
        return;
    }
    // World normal of the plane "coordinate a = c": row a - c row 3 (planes map by the
    // transpose of world_to_grid), turned towards the camera. Eye inside a voxel: face the eye.
    vec3 normal = axis_hit == 3 ? -d : normalize(row(axis_hit).xyz - plane_hit * u_row3.xyz);
    if (dot(normal, d) > 0.0) normal = -normal;
    float x = u_depth_range.y > u_depth_range.x
        ? clamp((t_hit - u_depth_range.x) / (u_depth_range.y - u_depth_range.x), 0.0, 1.0) : 0.0;
    vec3 base = mix(u_color_near, u_color_far, x);
    vec3 linear = base * (u_ambient + (1.0 - u_ambient) * max(dot(normal, u_to_light), 0.0));
    f_color = vec4(pow(clamp(linear, 0.0, 1.0), vec3(1.0 / 2.2)), 1.0);
    f_hit = vec4(t_hit, normal);
    f_voxel = ivec4(voxel, axis_hit);
}
