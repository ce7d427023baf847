// One sample of what the surface looks like, for voxelize --attributes on GL: the rules of
// attributes_cpu.accumulate (the oracle), in float32. Included by attributes.frag.glsl (the
// rasterizer path) and by scan.comp.glsl with ATTRS == 1 (the compute path), after the triangle
// buffers (binding 0: x, y, z per vertex; binding 1: 3 indices per triangle; vertex(v)).
// Buffers (uint words; floats as their bits):
//   3 carry: per triangle 10: the barycentrics (in the source face) of its 3 corners, then the
//     source face index (prepare.grid_triangles clips and carries them); unread with
//     IDENTITY_CARRY (nothing clipped: triangle t is face t, its corners the face's own);
//   4 faces: per source face FACE_WORDS: material, then from FACE_UV 3 corner UVs (u, v) when
//     WANT_COLOR, from FACE_NORMAL the normal when WANT_NORMAL, from FACE_COLOR 3 corner RGBA
//     colours when VERTEX_COLOR (else each is 1) (attributes_gl._face_table);
//   5 tables: per material 5 (factor RGBA, texture index or -1) from 0, per texture 6 (first
//     texel, width, height, wrap_s, wrap_t, nearest) from u_tex_base, the sRGB byte -> linear
//     table (256 floats) from u_lut_base, the texels (RGBA8, r in the low byte) from u_texel_base;
//   6 words and 8 rank: the slicemap's words (D/32, H, W) and the records before each word;
//   7 accum: per record u_stride words: colour sums (4, fixed point COLOR_ONE), normal sums (3,
//     two's complement, fixed point COLOR_ONE), the sample count, then TALLY material counts.
// Injected: WANT_COLOR, TALLY (materials tallied; 0: none), CONSERVATIVE (add_contact), WANT_NORMAL
// (0: the normal sums stay zero), DEFER (1: take_sample lists the sample in binding 9 for
// attributes_samples.comp.glsl, which has DEFER 2, to add; 0: take_sample adds it at once).
#ifndef CONSERVATIVE
#define CONSERVATIVE 0
#endif
#ifndef WANT_NORMAL
#define WANT_NORMAL 1
#endif
#ifndef DEFER
#define DEFER 0
#endif
#ifndef IDENTITY_CARRY
#define IDENTITY_CARRY 0
#endif
#ifndef VERTEX_COLOR
#define VERTEX_COLOR 1
#endif
#ifndef FACE_WORDS  // the full layout
#define FACE_UV 1
#define FACE_NORMAL 7
#define FACE_COLOR 10
#define FACE_WORDS 22
#endif
layout(std430, binding = 3) readonly buffer Carry { uint carry_data[]; };
layout(std430, binding = 4) readonly buffer FaceAttrs { uint face_attr[]; };
layout(std430, binding = 5) readonly buffer Tables { uint table[]; };
layout(std430, binding = 6) readonly buffer Words { uint words_data[]; };
layout(std430, binding = 8) readonly buffer Rank { uint rank_data[]; };
layout(std430, binding = 7) buffer Accum { uint accum[]; };
uniform ivec2 u_columns;   // grid width, height
uniform int u_tex_base;
uniform int u_lut_base;
uniform int u_texel_base;
uniform int u_stride;

const float COLOR_ONE = 65536.0;
const int CLAMP_TO_EDGE = 33071;
const int MIRRORED_REPEAT = 33648;

float tablef(int i) { return uintBitsToFloat(table[i]); }

// Barycentric i (corner i / 3, source corner i % 3) of triangle t's corners in its source face.
float carried_bary(uint t, uint i) {
#if IDENTITY_CARRY
    return i % 4u == 0u ? 1.0 : 0.0;
#else
    return uintBitsToFloat(carry_data[10u * t + i]);
#endif
}

// The source face of triangle t.
uint carried_face(uint t) {
#if IDENTITY_CARRY
    return t;
#else
    return carry_data[10u * t + 9u];
#endif
}

int wrap_index(int i, int n, int mode) {
    if (mode == CLAMP_TO_EDGE) return clamp(i, 0, n - 1);
    if (mode == MIRRORED_REPEAT) {
        int m = i % (2 * n);
        if (m < 0) m += 2 * n;
        return m >= n ? 2 * n - 1 - m : m;
    }
    int m = i % n;
    return m < 0 ? m + n : m;
}

vec4 texel(int first, int w, int x, int y) {
    uint p = table[u_texel_base + first + y * w + x];
    return vec4(tablef(u_lut_base + int(p & 255u)), tablef(u_lut_base + int((p >> 8) & 255u)),
                tablef(u_lut_base + int((p >> 16) & 255u)), float(p >> 24) / 255.0);
}

vec4 sample_texture(int ti, vec2 uv) {
    int at = u_tex_base + 6 * ti;
    int first = int(table[at]), w = int(table[at + 1]), h = int(table[at + 2]);
    int wrap_s = int(table[at + 3]), wrap_t = int(table[at + 4]);
    if (table[at + 5] != 0u) {
        return texel(first, w, wrap_index(int(floor(uv.x * float(w))), w, wrap_s),
                     wrap_index(int(floor(uv.y * float(h))), h, wrap_t));
    }
    float fx = uv.x * float(w) - 0.5, fy = uv.y * float(h) - 0.5;
    float x0 = floor(fx), y0 = floor(fy);
    float ax = fx - x0, ay = fy - y0;
    int xa = wrap_index(int(x0), w, wrap_s), xb = wrap_index(int(x0) + 1, w, wrap_s);
    int ya = wrap_index(int(y0), h, wrap_t), yb = wrap_index(int(y0) + 1, h, wrap_t);
    vec4 top = (1.0 - ax) * texel(first, w, xa, ya) + ax * texel(first, w, xb, ya);
    vec4 bottom = (1.0 - ax) * texel(first, w, xa, yb) + ax * texel(first, w, xb, yb);
    return (1.0 - ay) * top + ay * bottom;
}

// Record of voxel (column, k), or -1 when it is not set.
int record_of(ivec2 column, int k) {
    int at = ((k >> 5) * u_columns.y + column.y) * u_columns.x + column.x;
    uint word = words_data[at];
    uint bit = uint(k & 31);
    if (((word >> bit) & 1u) == 0u) return -1;
    return int(rank_data[at] + uint(bitCount(word & ((1u << bit) - 1u))));
}

// Linear RGBA of triangle t (source face at face_attr[base], material mat) at barycentrics
// (l0, l1, l2) of its clipped corners: factor x vertex colour x texture.
vec4 surface_color(uint t, uint base, int mat, float l0, float l1, float l2) {
    vec2 uv = vec2(0.0);
    vec4 vc = vec4(0.0);
    for (uint m = 0u; m < 3u; ++m) {
        float bm = l0 * carried_bary(t, m) + l1 * carried_bary(t, 3u + m) + l2 * carried_bary(t, 6u + m);
        uv += bm * vec2(uintBitsToFloat(face_attr[base + uint(FACE_UV) + 2u * m]),
                        uintBitsToFloat(face_attr[base + uint(FACE_UV) + 1u + 2u * m]));
#if VERTEX_COLOR
        for (uint ch = 0u; ch < 4u; ++ch) vc[ch] += bm * uintBitsToFloat(face_attr[base + uint(FACE_COLOR) + 4u * m + ch]);
#else
        vc += vec4(bm);  // each colour is 1, and bm * 1.0 is bm: the same sums
#endif
    }
    vec4 color = vec4(tablef(5 * mat), tablef(5 * mat + 1), tablef(5 * mat + 2), tablef(5 * mat + 3)) * vc;
    int ti = int(table[5 * mat + 4]);
    if (ti >= 0) color *= sample_texture(ti, uv);
    return clamp(color, 0.0, 1.0);
}

// One sample of colour ``color`` of triangle t (source face at face_attr[base], material mat)
// into the set voxels among slices k_lo..k_hi of ``column``.
void add_to(uint base, int mat, vec4 color, ivec2 column, int k_lo, int k_hi, int depth) {
#if WANT_NORMAL
    vec3 normal = vec3(uintBitsToFloat(face_attr[base + uint(FACE_NORMAL)]),
                       uintBitsToFloat(face_attr[base + uint(FACE_NORMAL) + 1u]),
                       uintBitsToFloat(face_attr[base + uint(FACE_NORMAL) + 2u]));
#endif
    for (int k = max(k_lo, 0); k <= min(k_hi, depth - 1); ++k) {
        int r = record_of(column, k);
        if (r < 0) continue;
        uint at = uint(r) * uint(u_stride);
#if WANT_COLOR
        for (uint ch = 0u; ch < 4u; ++ch) atomicAdd(accum[at + ch], uint(color[ch] * COLOR_ONE + 0.5));
#endif
#if WANT_NORMAL
        for (uint ch = 0u; ch < 3u; ++ch) atomicAdd(accum[at + 4u + ch], uint(int(round(normal[ch] * COLOR_ONE))));
#endif
        atomicAdd(accum[at + 7u], 1u);
#if TALLY
        if (mat < TALLY) atomicAdd(accum[at + 8u + uint(mat)], 1u);
#endif
    }
}

// The sample of triangle t at pixel centre (x, y) into the set voxels among slices k_lo..k_hi.
void add_sample(uint t, ivec2 column, int k_lo, int k_hi, int depth) {
    uint base = uint(FACE_WORDS) * carried_face(t);
    int mat = int(face_attr[base]);
    vec4 color = vec4(1.0);
#if WANT_COLOR
    vec3 a = vertex(face_data[3u * t]), b = vertex(face_data[3u * t + 1u]), c = vertex(face_data[3u * t + 2u]);
    vec2 centre = vec2(column) + 0.5;
    float bu = b.x - a.x, bv = b.y - a.y, cu = c.x - a.x, cv = c.y - a.y;
    float area = bu * cv - bv * cu;
    float l1 = ((centre.x - a.x) * cv - (centre.y - a.y) * cu) / area;
    float l2 = (bu * (centre.y - a.y) - bv * (centre.x - a.x)) / area;
    color = surface_color(t, base, mat, 1.0 - l1 - l2, l1, l2);
#endif
    add_to(base, mat, color, column, k_lo, k_hi, depth);
}

#if CONSERVATIVE
// Barycentrics of the point of triangle (a, b, c) nearest p (attributes_conservative.closest_point).
vec3 closest_point(vec3 a, vec3 b, vec3 c, vec3 p) {
    vec3 ab = b - a, ac = c - a, ap = p - a;
    float d1 = dot(ab, ap), d2 = dot(ac, ap);
    if (d1 <= 0.0 && d2 <= 0.0) return vec3(1.0, 0.0, 0.0);
    vec3 bp = ap - ab;
    float d3 = dot(ab, bp), d4 = dot(ac, bp);
    if (d3 >= 0.0 && d4 <= d3) return vec3(0.0, 1.0, 0.0);
    float vc = d1 * d4 - d3 * d2;
    if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {
        float s = d1 - d3 > 0.0 ? d1 / (d1 - d3) : 0.0;
        return vec3(1.0 - s, s, 0.0);
    }
    vec3 cp = ap - ac;
    float d5 = dot(ab, cp), d6 = dot(ac, cp);
    if (d6 >= 0.0 && d5 <= d6) return vec3(0.0, 0.0, 1.0);
    float vb = d5 * d2 - d1 * d6;
    if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {
        float s = d2 - d6 > 0.0 ? d2 / (d2 - d6) : 0.0;
        return vec3(1.0 - s, 0.0, s);
    }
    float va = d3 * d6 - d5 * d4;
    if (va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0) {
        float span = (d4 - d3) + (d5 - d6);
        float s = span > 0.0 ? (d4 - d3) / span : 0.0;
        return vec3(0.0, 1.0 - s, s);
    }
    float denom = va + vb + vc;
    if (!(denom > 0.0)) return vec3(1.0, 0.0, 0.0);
    float l1 = vb / denom, l2 = vc / denom;
    return vec3(1.0 - l1 - l2, l1, l2);
}

// Conservative mode: the contact of triangle t with voxel (column, k), sampled at the point of
// the triangle nearest the voxel's centre (column + 0.5, centre_w); centre_w: k + 0.5, or on a
// fitted grid the middle of the column's slab k in base slices.
void add_contact(uint t, ivec2 column, int k, float centre_w, int depth) {
    uint base = uint(FACE_WORDS) * carried_face(t);
    int mat = int(face_attr[base]);
    vec4 color = vec4(1.0);
#if WANT_COLOR
    vec3 a = vertex(face_data[3u * t]), b = vertex(face_data[3u * t + 1u]), c = vertex(face_data[3u * t + 2u]);
    vec3 l = closest_point(a, b, c, vec3(vec2(column) + 0.5, centre_w));
    color = surface_color(t, base, mat, l.x, l.y, l.z);
#endif
    add_to(base, mat, color, column, k, k, depth);
}
#endif

// The sample of triangle t at pixel centre ``column`` into slices k_lo..k_hi (k_hi is k_lo, or
// k_lo + 1 in solid mode): added here, or with DEFER listed as (t, x | y << 16, k_lo) for
// attributes_samples.comp.glsl. There every invocation takes one sample, so a software
// rasterizer runs add_sample with all its SIMD lanes busy instead of one lane in eight (a
// triangle per lane in the scan, covered centres few and far between).
#if DEFER
layout(std430, binding = 9) buffer Samples { uint sample_count; uint sample_data[]; };
uniform uint u_sample_capacity;
#endif
void take_sample(uint t, ivec2 column, int k_lo, int k_hi, int depth) {
#if DEFER == 1
    uint i = atomicAdd(sample_count, 1u);
    if (i < u_sample_capacity) {
        sample_data[3u * i] = t;
        sample_data[3u * i + 1u] = uint(column.x) | (uint(column.y) << 16);
        sample_data[3u * i + 2u] = uint(k_lo);
    }
#else
    add_sample(t, column, k_lo, k_hi, depth);
#endif
}
