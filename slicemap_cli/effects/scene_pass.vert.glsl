#version 330 core
// The camera pass of slicemap shadow and of slicemap view's scene render (scene_pass.py):
// triangles with unshared corners, so the face normal and the object's base colour ride along as
// flat attributes. Positions are world minus a centre (the origin on the CPU side), for float32
// precision far from the world origin.
in vec3 in_local;
in vec3 in_normal;
in vec3 in_color;
uniform mat4 u_clip;   // camera projection * view, for local coordinates
out vec3 v_local;
flat out vec3 v_normal;
flat out vec3 v_color;

void main() {
    gl_Position = u_clip * vec4(in_local, 1.0);
    v_local = in_local;
    v_normal = in_normal;
    v_color = in_color;
}
