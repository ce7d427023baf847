// What the compute voxelizers share (voxelize_conservative.comp.glsl, voxelize_scan.comp.glsl;
// gl.shader_source includes it): their inputs, and which triangle an invocation takes.
// One invocation per triangle; a triangle whose pixel rectangle holds more than LARGE_PIXELS
// columns is queued in large[] instead, and the LARGE == 1 variant walks each queued one with
// a whole work group of 64. u_words layer l holds word u_first_word + l of column
// u_origin + (x, y); what reaches outside counts in overflow (the caller then falls back).
layout(local_size_x = 64) in;
#include "triangles.common.glsl"
layout(std430, binding = 2) buffer Queue { uint overflow; uint large_count; uint large[]; };
layout(r32ui, binding = 0) uniform coherent uimage2DArray u_words;
uniform ivec2 u_origin;
uniform ivec2 u_size;
uniform int u_layers;
uniform int u_first_word;
uniform vec2 u_grid;   // grid width and height in columns
uniform int u_depth;
uniform uint u_count;  // triangles

const float LARGE_PIXELS = 64.0;

// The triangle this invocation (LARGE: this work group) takes; false when there is none.
bool this_triangle(out uint t, out vec3 a, out vec3 b, out vec3 c) {
    uint group = gl_WorkGroupID.x + gl_WorkGroupID.y * gl_NumWorkGroups.x;
#if LARGE
    if (group >= large_count) return false;
    t = large[group];
#else
    t = group * 64u + gl_LocalInvocationID.x;
    if (t >= u_count) return false;
#endif
    a = vertex(face_data[3u * t]);
    b = vertex(face_data[3u * t + 1u]);
    c = vertex(face_data[3u * t + 2u]);
    return true;
}
