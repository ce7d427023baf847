#version 430
// voxelize --attributes on the compute path, second step: one invocation per sample that
// scan.comp.glsl with ATTRS and DEFER 1 listed (triangle, column x | y << 16, first slice), added
// by attributes.common.glsl's add_sample as the scan would have added it (solid: that slice and
// the next). Injected: SOLID, DEFER 2 and attributes.common.glsl's defines.
layout(local_size_x = 64) in;
#include "triangles.common.glsl"
uniform int u_depth;
uniform uint u_samples;

#include "attributes.common.glsl"

void main() {
    uint i = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * 64u;
    if (i >= u_samples) return;
    uint xy = sample_data[3u * i + 1u];
    ivec2 column = ivec2(int(xy & 0xFFFFu), int(xy >> 16));
    int k_lo = int(sample_data[3u * i + 2u]);
    add_sample(sample_data[3u * i], column, k_lo, SOLID == 1 ? k_lo + 1 : k_lo, u_depth);
}
