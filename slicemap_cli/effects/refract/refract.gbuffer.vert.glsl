#version 330 core
// The exact surfaces: world position and smooth normal of the triangles, seen from the camera.
in vec3 in_position;   // world
in vec3 in_normal;     // world, per vertex (angle-weighted)
uniform mat4 u_view_projection;
out vec3 v_position;
out vec3 v_normal;

void main() {
    v_position = in_position;
    v_normal = in_normal;
    gl_Position = u_view_projection * vec4(in_position, 1.0);
}
