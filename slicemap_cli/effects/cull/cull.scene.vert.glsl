#version 330 core
// The camera's view of the scene. Positions arrive relative to the eye (float64 on the CPU, then
// float32) so that large world coordinates keep their precision.
in vec3 in_pos;
in vec4 in_plane;   // the triangle's plane, eye-relative: dot(n, x) + d = 0
in float in_id;     // scene object id
uniform mat4 u_view_proj;
flat out vec4 v_plane;
flat out float v_id;

void main() {
    gl_Position = u_view_proj * vec4(in_pos, 1.0);
    v_plane = in_plane;
    v_id = in_id;
}
