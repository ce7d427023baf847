#version 330 core
// Shadow-volume faces: homogeneous positions relative to the eye (w = 0: a point at infinity,
// for the unclamped volumes), drawn with a far plane at infinity.
in vec4 in_pos;
in vec4 in_plane;   // the face's plane, eye-relative; all zero for faces at infinity
uniform mat4 u_view_proj;
flat out vec4 v_plane;

void main() {
    gl_Position = u_view_proj * in_pos;
    v_plane = in_plane;
}
