#version 430
// The camera pass's corners of an animated frame (effects/sequence/effects.py, ResidentCorners),
// built on the GPU from the resident rig: per face, its three posed corners (world minus the
// frame's centre, written by the pose pass), its unit face normal (zero for a degenerate face)
// and its object's base colour, in scene_pass.corner_attributes' layout: 9 floats per corner.
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Posed { float posed[]; };     // x, y, z per vertex
layout(std430, binding = 1) readonly buffer Faces { uint faces[]; };      // 3 per face
layout(std430, binding = 2) readonly buffer Colors { float colors[]; };   // r, g, b per face
layout(std430, binding = 3) writeonly buffer Corners { float corners[]; };
uniform uint u_faces;

vec3 corner(uint v) {
    return vec3(posed[3u * v], posed[3u * v + 1u], posed[3u * v + 2u]);
}

void main() {
    uint f = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * 64u;
    if (f >= u_faces) return;
    vec3 p[3] = vec3[3](corner(faces[3u * f]), corner(faces[3u * f + 1u]), corner(faces[3u * f + 2u]));
    vec3 n = cross(p[1] - p[0], p[2] - p[0]);
    float len = length(n);
    n = len > 0.0 ? n / len : vec3(0.0);
    vec3 c = vec3(colors[3u * f], colors[3u * f + 1u], colors[3u * f + 2u]);
    for (uint k = 0u; k < 3u; ++k) {
        uint o = (3u * f + k) * 9u;
        corners[o] = p[k].x; corners[o + 1u] = p[k].y; corners[o + 2u] = p[k].z;
        corners[o + 3u] = n.x; corners[o + 4u] = n.y; corners[o + 5u] = n.z;
        corners[o + 6u] = c.x; corners[o + 7u] = c.y; corners[o + 8u] = c.z;
    }
}
