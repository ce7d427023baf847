#version 430
// An animated frame posed on the GPU (voxelize/sequence.py): one invocation per vertex adds its
// morph target deltas, weighted by the frame's morph weights, then sums its up to 8 matrix-table
// entries (joint matrices of a skin, or its node's world matrix), each already multiplied by the
// grid's world -> grid matrix, and writes the grid coordinates the voxelizers read (x, y, z per
// vertex, as prepare.grid_triangles gives them). The rig's buffers are uploaded once; per frame
// only u_matrices (3 rows of vec4 per entry) and u_weights change.
layout(local_size_x = 64) in;
layout(std430, binding = 0) writeonly buffer Posed { float posed[]; };        // x, y, z per vertex
layout(std430, binding = 1) readonly buffer Floats { float rest_influence[]; }; // x, y, z, 8 weights
layout(std430, binding = 2) readonly buffer Ints { int joints_morph[]; };      // 8 joints, first delta, first weight, count
layout(std430, binding = 3) readonly buffer Deltas { float deltas[]; };        // x, y, z per row
layout(std430, binding = 4) readonly buffer Matrices { vec4 matrices[]; };     // 3 rows per entry
layout(std430, binding = 5) readonly buffer Weights { float weights[]; };
uniform uint u_count;

void main() {
    uint v = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * 64u;
    if (v >= u_count) return;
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
    for (uint j = 0u; j < 8u; ++j) {
        float w = rest_influence[f + 3u + j];
        if (w == 0.0) continue;
        int m = joints_morph[i + j] * 3;
        out_p += w * vec3(dot(matrices[m], p), dot(matrices[m + 1], p), dot(matrices[m + 2], p));
    }
    posed[v * 3u] = out_p.x;
    posed[v * 3u + 1u] = out_p.y;
    posed[v * 3u + 2u] = out_p.z;
}
