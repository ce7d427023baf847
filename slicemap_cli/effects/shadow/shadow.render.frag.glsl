#version 330 core
#extension GL_ARB_gpu_shader5 : enable
// Transmittance shadows from light-space slicemaps (the rule is effects/shadow.py's docstring).
// The visible point p goes through the light grid's matrix to (u, v, w) (perspective grids:
// divided, and the projective depth mapped to eye-linear slices as the voxelizer does). Its
// column is (floor(u), floor(v)); w' is w, or with the receiver-plane correction the depth where
// p's own plane crosses the column's centre line if that is nearer the light (by at most
// u_plane_shift slices). The blockers are the set slices k < floor(w' - u_bias); each opacity
// layer l has its own bits, and T = prod_l (1 - alpha_l)^n_l.
// On a fitted grid (FITTED 1) column (i, j) has its own slices: base depth w_b maps to
// D (w_b - near) / (far - near) with (near, far) from u_range (NaN: an empty column, no blockers);
// p's depth and its plane's depth are both taken into the column's slices before the rule.
// Injected: N_LAYERS (opacity layers, >= 0), WORDS (uint32 words per column), TEXELS (array
// layers of 4 words per opacity layer: ceil(WORDS / 4)), FITTED (0/1).
// SOLID (defined or not): also the coloured shadow of a closed absorbing object (shadow.solid.glsl).
in vec3 v_local;
flat in vec3 v_normal;
flat in vec3 v_color;

uniform usampler2DArray u_bits;   // layer TEXELS * l + q / 4, component q % 4 = word q of layer l
uniform sampler2D u_range;        // FITTED: (near, far) of each column in base slices; NaN: empty
uniform mat4 u_local_to_grid;     // light grid's world_to_grid, composed with the recentring
uniform ivec3 u_grid;             // W, H, D of the light grid
uniform float u_bias;             // slices
uniform mat4 u_grid_to_local;     // inverse of u_local_to_grid
uniform float u_plane_shift;      // most slices the receiver-plane correction may skip; 0: off
uniform vec3 u_to_light;          // directional light: unit vector towards it
uniform int u_spot;               // 1: a spot light at u_light_position, lighting its frustum only
uniform mat4 u_local_to_spot;     // spot: local -> its own frustum, (u, v) in [0, 1]^2 inside (homogeneous)
uniform vec3 u_light_position;    // local coordinates
uniform float u_eye_ratio;        // near / far for eye-linear slices, else 1
uniform vec3 u_eye;               // camera position (local coordinates)
uniform vec3 u_forward;           // camera viewing direction, unit
uniform float u_ambient;
#if N_LAYERS > 0
uniform float u_alpha[N_LAYERS];
#endif
#ifdef SOLID
// A closed object that absorbs (slicemap scatter): T_solid = exp(-sigma * d_light) per channel.
uniform vec3 u_solid_sigma;           // extinction per world unit, R G B
#include "shadow.solid.glsl"
#endif

layout(location = 0) out vec4 f_color;      // shaded, gamma-encoded
layout(location = 1) out vec4 f_maps;       // T, n, view depth, 1
layout(location = 2) out vec4 f_position;   // local position, 1
layout(location = 3) out vec4 f_normal;     // face normal towards the camera, 1

uint popcount32(uint x) {
#ifdef GL_ARB_gpu_shader5
    return uint(bitCount(x));
#else
    // GLSL 3.30 has no bitCount: the usual SWAR reduction.
    x = x - ((x >> 1u) & 0x55555555u);
    x = (x & 0x33333333u) + ((x >> 2u) & 0x33333333u);
    x = (x + (x >> 4u)) & 0x0F0F0F0Fu;
    return (x * 0x01010101u) >> 24u;
#endif
}

// Third grid coordinate -> slice coordinate (eye-linear slices of a spot's grid; as voxelize).
float slice_coordinate(float s) {
    if (u_eye_ratio == 1.0) return s;
    float t = s / float(u_grid.z);
    float denominator = 1.0 - t * (1.0 - u_eye_ratio);
    return denominator > 0.0 ? float(u_grid.z) * u_eye_ratio * t / denominator : float(u_grid.z) + 1.0;
}

void main() {
    float transmittance = 1.0;
    float blockers = 0.0;
    vec4 g = u_local_to_grid * vec4(v_local, 1.0);
    vec3 uvw = g.xyz / g.w;
    uvw.z = slice_coordinate(uvw.z);
    // Outside the columns (or behind a spot's eye) nothing of the grid lies between p and the light.
    bool inside = g.w > 0.0 && uvw.x >= 0.0 && uvw.y >= 0.0 && uvw.x < float(u_grid.x) && uvw.y < float(u_grid.y);
#if N_LAYERS > 0
    if (inside) {
        ivec2 column = ivec2(floor(uvw.xy));
        float w = uvw.z;
        float wc = w;
        if (u_plane_shift > 0.0) {
            // The voxelizer stored p's own surface where it crosses the column's centre line,
            // not at p: find that depth on p's plane (plane equation taken to grid coordinates,
            // before the eye-linear mapping) and skip from there on, at most u_plane_shift.
            vec3 n = normalize(v_normal);
            vec4 plane = transpose(u_grid_to_local) * vec4(n, -dot(n, v_local));
            vec2 centre = vec2(column) + 0.5;
            float s = abs(plane.z) > 1e-30 ? -(plane.x * centre.x + plane.y * centre.y + plane.w) / plane.z : -1e30;
            wc = slice_coordinate(s);
        }
        bool empty_column = false;
        float most_shift = u_plane_shift;
#if FITTED
        vec2 range = texelFetch(u_range, column, 0).xy;
        empty_column = isnan(range.x);
        float scale = empty_column ? 0.0 : float(u_grid.z) / (range.y - range.x);
        w = (w - range.x) * scale;
        wc = (wc - range.x) * scale;
        most_shift *= scale;  // the cap is in base slices: a steep surface's offset is geometric
#endif
        w -= clamp(w - wc, 0.0, most_shift);
        // Clamp in float before the int conversion: p may lie beyond either end of the columns.
        int limit = empty_column ? 0 : int(clamp(floor(w - u_bias), 0.0, float(u_grid.z)));
        int full = limit >> 5;
        int rest = limit & 31;
        for (int l = 0; l < N_LAYERS; ++l) {
            uint n = 0u;
            for (int q = 0; q < WORDS && q <= full; ++q) {
                if (q == full && rest == 0) break;
                uvec4 texel = texelFetch(u_bits, ivec3(column, TEXELS * l + (q >> 2)), 0);
                uint word = texel[q & 3];
                if (q == full) word &= (1u << uint(rest)) - 1u;
                n += popcount32(word);
            }
            blockers += float(n);
            if (n > 0u) {
                // pow(0, x) is undefined in GLSL; an opaque blocker simply stops the light.
                transmittance *= u_alpha[l] >= 1.0 ? 0.0 : pow(1.0 - u_alpha[l], float(n));
            }
        }
    }
#endif
    // Face normal turned towards the camera: open and double-sided surfaces are lit on the side
    // that is seen.
    vec3 normal = normalize(v_normal);
    if (dot(normal, u_eye - v_local) < 0.0) normal = -normal;
    vec3 to_light = u_spot == 1 ? normalize(u_light_position - v_local) : u_to_light;
    // A spot lights its own frustum only, which the light grid (fitted to where shadows can
    // fall) need not fill; no fall-off with distance or angle.
    bool lit = true;
    if (u_spot == 1) {
        vec4 f = u_local_to_spot * vec4(v_local, 1.0);
        lit = f.w > 0.0 && all(greaterThanEqual(f.xy, vec2(0.0))) && all(lessThanEqual(f.xy, vec2(f.w)));
    }
    float lambert = lit ? max(dot(normal, to_light), 0.0) : 0.0;
#ifdef SOLID
    vec3 solid = exp(-u_solid_sigma * solid_light_depth(v_local));
    vec3 linear = v_color * (u_ambient + (1.0 - u_ambient) * transmittance * solid * lambert);
#else
    vec3 linear = v_color * (u_ambient + (1.0 - u_ambient) * transmittance * lambert);
#endif
    f_color = vec4(pow(clamp(linear, 0.0, 1.0), vec3(1.0 / 2.2)), 1.0);
    f_maps = vec4(transmittance, blockers, dot(v_local - u_eye, u_forward), 1.0);
    f_position = vec4(v_local, 1.0);
    f_normal = vec4(normal, 1.0);
}
