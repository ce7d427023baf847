#version 330 core
// The exact entry surface of the scattering object: its triangles rasterized from the camera
// (scene_pass.vert.glsl) with a depth test; per pixel the face normal turned towards the camera
// and the distance from the eye along the pixel ray (0: the ray misses the object).
in vec3 v_local;
flat in vec3 v_normal;
flat in vec3 v_color;
uniform vec3 u_eye;     // local coordinates, as v_local

layout(location = 0) out vec4 f_entry;

void main() {
    vec3 normal = normalize(v_normal);
    if (dot(normal, u_eye - v_local) < 0.0) normal = -normal;
    f_entry = vec4(normal, length(v_local - u_eye));
}
