#version 330 core
// Per pixel: s, where the pixel-centre ray r (x = eye + s r) meets the visible triangle's plane,
// the diffuse term n.l and the object id. s comes from the plane, not from the depth buffer, so
// the volume pass can compare it with the volumes' planes computed the same way: a volume face
// lying in the same plane as a receiver gives the same s on both sides.
flat in vec4 v_plane;
flat in float v_id;
uniform vec2 u_size;
uniform vec3 u_ray_x;
uniform vec3 u_ray_y;
uniform vec3 u_ray_z;
uniform vec4 u_light;   // w = 0: unit vector towards the light; w = 1: light position minus the eye
out vec4 out_surface;   // (s, n.l, id, 1)

// Identical in cull.volume.frag.glsl: both passes must round the same way.
float ray_param(vec4 plane, vec3 r) {
    float nr = dot(plane.xyz, r);
    if (all(equal(plane.xyz, vec3(0.0))) || nr == 0.0) return 3.0e38;
    return -plane.w / nr;
}

void main() {
    vec2 ndc = gl_FragCoord.xy / u_size * 2.0 - 1.0;
    vec3 r = ndc.x * u_ray_x + ndc.y * u_ray_y + u_ray_z;
    float s = ray_param(v_plane, r);
    vec3 n = v_plane.xyz;
    if (dot(n, r) > 0.0) n = -n;   // two-sided: the side the camera sees
    vec3 to_light = u_light.w == 0.0 ? u_light.xyz : u_light.xyz - s * r;
    float lit = length(to_light) > 0.0 ? max(dot(n, normalize(to_light)), 0.0) : 0.0;
    out_surface = vec4(s, lit, v_id, 1.0);
}
