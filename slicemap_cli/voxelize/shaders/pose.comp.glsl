#version 430
// An animated frame posed on the GPU (voxelize/sequence.py): one invocation per vertex adds its
// morph target deltas, weighted by the frame's morph weights, then sums its up to 8 matrix-table
// entries (joint matrices of a skin, or its node's world matrix), each already multiplied by the
// grid's world -> grid matrix, and writes the grid coordinates the voxelizers read (x, y, z per
// vertex, as prepare.grid_triangles gives them). The rig's buffers are uploaded once; per frame
// only u_matrices (3 rows of vec4 per entry) and u_weights change. u_influences: the matrix-table
// entries a vertex uses at most (8; 1 for rigid meshes). The frame's grid-space box is reduced
// here too (atomics on order-preserving uint images of
// the floats in Bounds: min x, y, z, max x, y, z; an atomic only where a vertex may widen the
// box), so the voxelizers get a tight footprint and word span without posing on the CPU.
// PROJECTIVE (a perspective grid): 4 rows per entry, the 4th giving q, and x, y, z divided by q.
#if PROJECTIVE
#define ROWS 4
#else
#define ROWS 3
#endif
layout(local_size_x = 64) in;
layout(std430, binding = 0) writeonly buffer Posed { float posed[]; };        // x, y, z per vertex
layout(std430, binding = 1) readonly buffer Floats { float rest_influence[]; }; // x, y, z, 8 weights
layout(std430, binding = 2) readonly buffer Ints { int joints_morph[]; };      // 8 joints, first delta, first weight, count
layout(std430, binding = 3) readonly buffer Deltas { float deltas[]; };        // x, y, z per row
#if UNIFORM_MATRICES
// The matrix table in a uniform block where it fits (FrameVoxelizer): on llvmpipe its loads cost
// half what a storage buffer's do (the whole pass 0.09 -> 0.05 s for 437k skinned vertices).
layout(std140, binding = 0) uniform Matrices { vec4 matrices[MATRIX_ROWS]; };  // 3 rows per entry
#else
layout(std430, binding = 4) readonly buffer Matrices { vec4 matrices[]; };     // 3 rows per entry
#endif
layout(std430, binding = 5) readonly buffer Weights { float weights[]; };
layout(std430, binding = 6) coherent buffer Bounds { uint bounds[]; };  // 6 (+ min q: PROJECTIVE)
layout(std430, binding = 7) buffer Picked { uint picked_count; uint picked[]; };
uniform uint u_count;
uniform uint u_influences;
// u_pick == 1 (sequence bounds, voxelize/sequence.py posed_bounds): instead of the box, list the
// vertices with a coordinate <= u_low or >= u_high (those that may hold the exact box's faces);
// u_pick == 2: pose only (the caller knows the box).
uniform int u_pick;
uniform vec3 u_low;
uniform vec3 u_high;
uniform uint u_capacity;

uint ordered(float x) {  // a uint that sorts as the float does
    uint b = floatBitsToUint(x);
    return (b & 0x80000000u) != 0u ? ~b : b | 0x80000000u;
}

float posed_q = 1.0;  // the last posed vertex's q (PROJECTIVE)

vec3 posed_at(uint v) {
    uint f = v * 11u, i = v * 11u;
    vec4 p = vec4(rest_influence[f], rest_influence[f + 1u], rest_influence[f + 2u], 1.0);
    int first = joints_morph[i + 8u], wfirst = joints_morph[i + 9u], count = joints_morph[i + 10u];
    for (int k = 0; k < count; ++k) {
        float w = weights[wfirst + k];
        if (w != 0.0) {
            int row = (first + k) * 3;
            p.xyz += w * vec3(deltas[row], deltas[row + 1], deltas[row + 2]);
        }
    }
    vec3 out_p = vec3(0.0);
    float q = 0.0;
    for (uint j = 0u; j < u_influences; ++j) {
        float w = rest_influence[f + 3u + j];
        if (w == 0.0) continue;
        int m = joints_morph[i + j] * ROWS;
        out_p += w * vec3(dot(matrices[m], p), dot(matrices[m + 1], p), dot(matrices[m + 2], p));
#if PROJECTIVE
        q += w * dot(matrices[m + 3], p);
#endif
    }
#if PROJECTIVE
    posed_q = q;
    out_p /= q;
#endif
    posed[v * 3u] = out_p.x;
    posed[v * 3u + 1u] = out_p.y;
    posed[v * 3u + 2u] = out_p.z;
    return out_p;
}

void main() {
    uint v = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * 64u;
    if (v >= u_count) return;
    vec3 p = posed_at(v);
    if (u_pick == 1) {
        if (any(lessThanEqual(p, u_low)) || any(greaterThanEqual(p, u_high))) {
            uint k = atomicAdd(picked_count, 1u);
            if (k < u_capacity) picked[k] = v;
        }
        return;
    }
    if (u_pick == 2) return;  // the frame's box is known (FrameVoxelizer: the sequence's bounds)
    // an atomic only where this vertex may widen the box (after the first few, hardly ever)
    for (int c = 0; c < 3; ++c) {
        uint key = ordered(p[c]);
        if (key < bounds[c]) atomicMin(bounds[c], key);
        if (key > bounds[3 + c]) atomicMax(bounds[3 + c], key);
    }
#if PROJECTIVE
    // the least q, so the caller knows whether any vertex is too near the eye (it must be clipped)
    uint key_q = ordered(posed_q);
    if (key_q < bounds[6]) atomicMin(bounds[6], key_q);
#endif
}
