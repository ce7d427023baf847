#version 330 core
// z-fail counting with the depth test done here, on the planes: a face behind the visible point
// adds +1 if it faces away from the camera and -1 if it faces it. Summed over a closed volume
// (additive float blending) this is the volume's winding number at the visible point: > 0 means
// in shadow. A face counts as behind when it is beyond the visible point less a small relative
// tolerance: the winding number is taken just in front of the surface (towards the camera), so a
// caster's own lit faces (its near cap, in the same plane) never shadow themselves, and every
// face in a receiver's plane is judged the same way in every pass.
flat in vec4 v_plane;
uniform sampler2D u_surface;   // the scene pass: (s, n.l, id, 1)
uniform vec2 u_size;
uniform vec3 u_ray_x;
uniform vec3 u_ray_y;
uniform vec3 u_ray_z;
uniform float u_tolerance;
out float out_count;

// Identical in cull.scene.frag.glsl: both passes must round the same way.
float ray_param(vec4 plane, vec3 r) {
    float nr = dot(plane.xyz, r);
    if (all(equal(plane.xyz, vec3(0.0))) || nr == 0.0) return 3.0e38;
    return -plane.w / nr;
}

void main() {
    vec2 ndc = gl_FragCoord.xy / u_size * 2.0 - 1.0;
    vec3 r = ndc.x * u_ray_x + ndc.y * u_ray_y + u_ray_z;
    float s_visible = texelFetch(u_surface, ivec2(gl_FragCoord.xy), 0).x;
    float s = ray_param(v_plane, r);
    bool behind = s > s_visible - abs(s_visible) * u_tolerance;
    out_count = behind ? (gl_FrontFacing ? -1.0 : 1.0) : 0.0;
}
