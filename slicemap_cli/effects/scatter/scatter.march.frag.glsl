#version 330 core
// Single scattering through a closed object, per pixel (effects/scatter/__init__.py has the
// model). The view ray enters at the exact surface (u_entry) and walks the object's solid
// slicemap voxel by voxel (refract.voxels.glsl); in each inside segment [t0, t1] it adds
//   sigma_s * (L * phase(theta) * exp(-sigma_t d_light(x)) + ambient) * exp(-sigma_t d_cam(t0))
//          * (1 - exp(-sigma_t (t1 - t0))) / sigma_t,
// x the segment's midpoint, d_light(x) from the light-space solid slicemap (shadow.solid.glsl),
// d_cam the inside length walked so far; then what lies behind (u_rest, the rest of the scene
// drawn as `slicemap shadow` draws it) through exp(-sigma_t d_cam).
//
// The light reaching x is also what the rest of the scene lets through on its way: its opacity
// layers from the same light (shadow.layers.glsl, T = prod (1 - alpha)^n at x).
//
// Injected: LAYERS_* (shadow.layers.glsl), FITTED (0/1: the object's slicemap is fitted), SKIP_CELLS (clear cells right after
// the exact entry that count as inside when a set one follows: the voxel-centre boundary lies up
// to about a voxel inside the exact surface).
#include "../refract/refract.voxels.glsl"
#include "../shadow/shadow.solid.glsl"
#include "../shadow/shadow.layers.glsl"

uniform vec2 u_size;                 // image W, H
uniform vec3 u_eye;
uniform vec3 u_right;                // camera frame, unit
uniform vec3 u_up;
uniform vec3 u_forward;
uniform vec2 u_half_extent;          // tan(fov/2) * aspect, tan(fov/2)

uniform vec3 u_sigma_s;              // scattering per world unit, R G B
uniform vec3 u_sigma_t;              // extinction (scattering + absorption)
uniform float u_g;                   // Henyey-Greenstein asymmetry, -1 < g < 1
uniform float u_radiance;            // the light's irradiance (1: lights a white diffuse face to 1)
uniform float u_ambient;             // light from every direction, unattenuated on its way in
uniform vec3 u_light_travel;         // directional: unit direction the light travels
uniform int u_spot;                  // 1: a spot at u_light_position lighting its frustum only
uniform vec3 u_light_position;
uniform mat4 u_spot_frustum;         // world -> homogeneous (u, v, ., q): lit when 0 <= u, v <= q, q > 0

uniform sampler2D u_entry;           // normal towards the eye, distance from it (0: no object)
uniform sampler2D u_rest;            // linear colour of the rest of the scene, a: its view depth

layout(location = 0) out vec4 out_colour;   // linear rgb, a = 1 where the ray enters the object
layout(location = 1) out vec4 out_maps;     // d_light at the exit, d_cam (inside length), segments, 1
layout(location = 2) out vec4 out_exit;     // exit point (world), 1

const float PI = 3.14159265358979;

vec3 pixel_direction(vec2 frag) {
    vec2 ndc = 2.0 * frag / u_size - 1.0;
    return normalize(u_forward + ndc.x * u_half_extent.x * u_right + ndc.y * u_half_extent.y * u_up);
}

float henyey_greenstein(float cos_theta) {
    float g2 = u_g * u_g;
    return (1.0 - g2) / (4.0 * PI * pow(max(1.0 + g2 - 2.0 * u_g * cos_theta, 1e-8), 1.5));
}

// Light arriving at x before the object absorbs any (spot: inside its frustum only; through what
// the rest of the scene lets pass), times the phase for scattering from its direction into -view.
float incident(vec3 x, vec3 view) {
    vec3 travel = u_light_travel;
    if (u_spot == 1) {
        vec4 f = u_spot_frustum * vec4(x, 1.0);
        if (!(f.w > 0.0 && all(greaterThanEqual(f.xy, vec2(0.0))) && all(lessThanEqual(f.xy, vec2(f.w))))) return 0.0;
        travel = normalize(x - u_light_position);
    }
    return PI * u_radiance * layers_transmittance(x) * henyey_greenstein(dot(travel, -view));
}

// (1 - exp(-sigma ds)) / sigma, without the division where sigma is ~0.
vec3 segment_weight(float ds) {
    vec3 tau = u_sigma_t * ds;
    return mix(ds * (1.0 - 0.5 * tau), (1.0 - exp(-tau)) / max(u_sigma_t, vec3(1e-30)), greaterThan(tau, vec3(1e-4)));
}

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
    vec3 view = pixel_direction(gl_FragCoord.xy);
    vec4 rest = texelFetch(u_rest, px, 0);
    float t_rest = rest.a / max(dot(view, u_forward), 1e-6);   // where an opaque surface stops the ray
    vec4 entry = texelFetch(u_entry, px, 0);
    out_maps = vec4(0.0);
    out_exit = vec4(0.0);
    if (entry.w <= 0.0 || entry.w >= t_rest) {
        out_colour = vec4(rest.rgb, 0.0);
        return;
    }
    vec3 p1 = u_eye + view * entry.w;
    vec3 o = to_grid(p1), d = grid_direction(view);
    vec2 span = box_span(o, d);
    float t_end = min(span.y, t_rest - entry.w);
    float t = max(span.x, 0.0);
    vec3 radiance = vec3(0.0);
    float d_cam = 0.0, t_exit = 0.0, segments = 0.0;
    if (t < t_end) {
        Dda s = dda_start(o, d, t);
        bool found = false;
        int skipped = 0;
        int limit = max_steps();
        for (int n = 0; n < limit; ++n) {
            float t_in = s.t;
            float t_out = min(min(min(s.t_next.x, s.t_next.y), s.t_next.z), t_end);
            bool occ = occupied(s.cell);
            bool inside = occ;
            if (occ) found = true;
            else if (!found) inside = ++skipped <= SKIP_CELLS;   // just behind the exact entry
            if (inside && t_out > t_in) {
                float ds = t_out - t_in;
                vec3 x = p1 + view * (0.5 * (t_in + t_out));
                vec3 lit = incident(x, view) * exp(-u_sigma_t * solid_light_depth_smooth(x)) + u_ambient;
                radiance += u_sigma_s * lit * exp(-u_sigma_t * d_cam) * segment_weight(ds);
                d_cam += ds;
                t_exit = t_out;
                segments += 1.0;
            }
            if (t_out >= t_end) break;
            dda_step(s);
        }
        if (!found) {   // no solid behind the entry: a part thinner than the voxels adds nothing
            radiance = vec3(0.0);
            d_cam = 0.0;
            t_exit = 0.0;
            segments = 0.0;
        }
    }
    vec3 q = p1 + view * t_exit;
    out_colour = vec4(radiance + exp(-u_sigma_t * d_cam) * rest.rgb, 1.0);
    out_maps = vec4(solid_light_depth_smooth(q), d_cam, segments, 1.0);
    out_exit = vec4(q, 1.0);
}
