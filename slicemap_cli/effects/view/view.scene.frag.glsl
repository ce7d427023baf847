#version 330 core
// Flat shading by face normal with the march's light (effects/view.py): base colour *
// (ambient + (1 - ambient) max(N.L, 0)), N turned towards the camera.
in vec3 v_local;
flat in vec3 v_normal;
flat in vec3 v_color;

uniform vec3 u_eye;          // local coordinates
uniform vec3 u_to_light;     // unit, world
uniform float u_ambient;

layout(location = 0) out vec4 f_color;   // gamma-encoded; a = 1 on the scene
layout(location = 1) out vec4 f_hit;     // distance from the eye, world normal towards the camera

void main() {
    vec3 to_eye = u_eye - v_local;
    vec3 normal = length(v_normal) > 0.0 ? normalize(v_normal) : normalize(to_eye);
    if (dot(normal, to_eye) < 0.0) normal = -normal;
    vec3 linear = v_color * (u_ambient + (1.0 - u_ambient) * max(dot(normal, u_to_light), 0.0));
    f_color = vec4(pow(clamp(linear, 0.0, 1.0), vec3(1.0 / 2.2)), 1.0);
    f_hit = vec4(length(to_eye), normal);
}
