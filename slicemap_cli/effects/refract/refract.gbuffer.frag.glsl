#version 330 core
// Depth peeling of the exact surfaces. Layer 0 is the nearest surface at each pixel centre (the
// entry); layer n the nearest beyond layer n - 1. Perspective-correct interpolation gives the
// point of the triangle on the pixel-centre ray, so position = eye + direction * distance.
in vec3 v_position;
in vec3 v_normal;
uniform vec3 u_eye;
uniform int u_peel;              // 0: nearest surface; 1: nearest beyond u_previous
uniform float u_epsilon;         // world distance below which two surfaces are one
uniform sampler2D u_previous;    // the layer before: (normal, distance)
layout(location = 0) out vec4 out_layer;   // xyz unit normal, w distance from the eye (0: none)

void main() {
    float dist = length(v_position - u_eye);
    if (u_peel != 0) {
        float previous = texelFetch(u_previous, ivec2(gl_FragCoord.xy), 0).w;
        if (previous <= 0.0 || dist <= previous + u_epsilon) discard;
    }
    vec3 n = v_normal;
    float len = length(n);
    out_layer = vec4(len > 0.0 ? n / len : vec3(0.0), dist);
}
