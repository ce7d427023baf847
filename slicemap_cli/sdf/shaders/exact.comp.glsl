#version 430
// Exact unsigned distance within a band, one invocation per triangle (exact_cpu's rules in
// float32): every voxel centre of the triangle's box (u_boxes, grown by the band), within each
// column only the slices whose centres are within u_radius of the triangle's plane, gets the
// closest-point distance (Ericson 5.1.5). Distances are non-negative, so their float bits order
// as unsigned integers: imageAtomicMin keeps the least. IDS == 1 is the second pass: where the
// stored distance equals this triangle's, it writes the triangle index (any one of equals).
// Positions are relative to u_origin (the world point of grid (0, 0, 0)), so float32 keeps
// the precision of the grid's extent, not of the world coordinates.
// Injected: IDS.
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Triangles { float tri[]; };   // 9 per triangle
layout(std430, binding = 1) readonly buffer Boxes { int boxes[]; };       // 6 per triangle
layout(r32ui, binding = 0) uniform uimage3D u_dist;
#if IDS
layout(r32i, binding = 1) uniform iimage3D u_ids;
#endif
uniform int u_count;
uniform int u_first;
uniform mat3 u_axes;       // columns: world step of one voxel along u, v, w
uniform float u_radius;

float point_triangle_sq(vec3 p, vec3 a, vec3 b, vec3 c) {
    vec3 ab = b - a, ac = c - a, ap = p - a;
    float d1 = dot(ab, ap), d2 = dot(ac, ap);
    vec3 q;
    if (d1 <= 0.0 && d2 <= 0.0) { q = a; }
    else {
        vec3 bp = p - b;
        float d3 = dot(ab, bp), d4 = dot(ac, bp);
        float vc = d1 * d4 - d3 * d2;
        if (d3 >= 0.0 && d4 <= d3) { q = b; }
        else if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) { q = a + (d1 / (d1 - d3)) * ab; }
        else {
            vec3 cp = p - c;
            float d5 = dot(ab, cp), d6 = dot(ac, cp);
            float vb = d5 * d2 - d1 * d6, va = d3 * d6 - d5 * d4;
            if (d6 >= 0.0 && d5 <= d6) { q = c; }
            else if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) { q = a + (d2 / (d2 - d6)) * ac; }
            else if (va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0) {
                q = b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b);
            } else {
                float denom = va + vb + vc;
                if (denom == 0.0) { q = a; }
                else { q = a + ab * (vb / denom) + ac * (vc / denom); }
            }
        }
    }
    vec3 d = p - q;
    return dot(d, d);
}

void main() {
    int f = int(gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * 64u) + u_first;
    if (f >= u_count) return;
    vec3 a = vec3(tri[9 * f], tri[9 * f + 1], tri[9 * f + 2]);
    vec3 b = vec3(tri[9 * f + 3], tri[9 * f + 4], tri[9 * f + 5]);
    vec3 c = vec3(tri[9 * f + 6], tri[9 * f + 7], tri[9 * f + 8]);
    int i0 = boxes[6 * f], i1 = boxes[6 * f + 1], j0 = boxes[6 * f + 2], j1 = boxes[6 * f + 3];
    int k0 = boxes[6 * f + 4], k1 = boxes[6 * f + 5];
    vec3 n = cross(b - a, c - a);
    float len = length(n);
    bool planar = len > 0.0;
    if (planar) n /= len;
    float slope = dot(n, u_axes[2]);
    float r2 = u_radius * u_radius;
    for (int j = j0; j <= j1; ++j) {
        for (int i = i0; i <= i1; ++i) {
            vec3 o = u_axes[0] * (float(i) + 0.5) + u_axes[1] * (float(j) + 0.5);
            int ka = k0, kb = k1;
            if (planar && abs(slope) > 1e-12) {
                float s0 = dot(n, o - a);
                float t0 = (-u_radius - s0) / slope, t1 = (u_radius - s0) / slope;
                if (t0 > t1) { float t = t0; t0 = t1; t1 = t; }
                ka = max(ka, int(floor(t0 - 0.5)) - 1);
                kb = min(kb, int(ceil(t1 - 0.5)) + 1);
            }
            for (int k = ka; k <= kb; ++k) {
                vec3 p = o + u_axes[2] * (float(k) + 0.5);
                float d2 = point_triangle_sq(p, a, b, c);
                if (d2 <= r2) {
                    uint bits = floatBitsToUint(sqrt(d2));
#if IDS
                    if (imageLoad(u_dist, ivec3(i, j, k)).x == bits) imageStore(u_ids, ivec3(i, j, k), ivec4(f));
#else
                    imageAtomicMin(u_dist, ivec3(i, j, k), bits);
#endif
                }
            }
        }
    }
}
