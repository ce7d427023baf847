#version 330 core
// Per pixel: the view ray, its thickness through the solid voxels, and (where the G-buffer has
// the exact front surface) the refracted path through the voxels to the background.
//
// Injected: REFRACT (0/1), THICKNESS (0/1), BACKGROUND_IMAGE (0/1), MAX_EXITS (>= 1),
//           KERNEL_RADIUS (voxels, float: the normals' kernel), DENSITY_RADIUS (voxels, float:
//           the kernel of the density that refines exits), REFINE_STEPS (bisection steps, 0 = none),
//           SKIP_CELLS (clear cells allowed before the march must find the solid),
//           N_LAYERS (1..8 depth-peeled layers of the exact surface; layer 0 is the entry),
//           MATCH_EXITS (0/1: take exit points and normals from the layers where they match),
//           FITTED (0/1: each column has its own depth range, from u_range),
//           FLAGGED (0/1: march only the pixels set in u_flags; the others return at once).
//
// Grid coordinates: voxel (i, j, k) is the box [i, i+1] x [j, j+1] x [k, k+1]; bit k % 32 of
// word k / 32 of column (i, j); the words sit 4 to a texel, texel layer = k / 128.
// Ray parameters t are world distances: o_grid + d_grid * t with d_grid = M d_world, |d_world| = 1.
//
// FITTED: grid coordinates are those of the base grid (u, v, w_b); voxel (i, j, k) is the box
// [i, i+1] x [j, j+1] x [near + k h, near + (k+1) h], h = (far - near) / D, of column (i, j)'s
// range. The traversal steps through those boxes; a column's depths outside [near, far] are
// one clear cell each (k = -1 below near, k = D above far), an empty column one clear cell.

uniform mat3 u_normal_to_world;      // transpose(mat3(world_to_grid)): grid gradient -> world

uniform vec2 u_size;                 // image W, H
uniform vec2 u_jitter;               // pixels: every ray passes this far off its pixel's centre
uniform sampler2D u_flags;           // FLAGGED: r > 0.5 where the pixel is marched
uniform vec3 u_eye;
uniform vec3 u_right;                // camera frame, unit
uniform vec3 u_up;
uniform vec3 u_forward;
uniform vec2 u_half_extent;          // tan(fov/2) * aspect, tan(fov/2)

uniform float u_ior;
uniform vec3 u_sigma;                // absorption per world unit, per channel
uniform float u_fresnel;             // 1: Schlick reflection at the entry, 0: none

// The backdrop: a plane facing the camera, (s, t) = offsets along right/up over u_backdrop_half.
uniform vec3 u_backdrop_center;
uniform float u_backdrop_half;       // half the plane's height that the view sees
uniform float u_aspect;
uniform float u_checks;              // checker squares along the height
uniform vec3 u_check_light;
uniform vec3 u_check_dark;
uniform vec3 u_sky;                  // rays that never reach the plane
uniform sampler2D u_background;      // used when BACKGROUND_IMAGE

uniform float u_voxel;               // largest voxel edge, world units
uniform float u_match_plane;         // voxels: largest distance of the march exit from a layer's plane
uniform float u_match_radius;        // voxels: largest distance of the march exit from the layer's point

// Depth-peeled layers of the exact surface: (unit normal, distance from the eye; 0 = none).
uniform sampler2D u_layer0;
uniform sampler2D u_layer1;
uniform sampler2D u_layer2;
uniform sampler2D u_layer3;
uniform sampler2D u_layer4;
uniform sampler2D u_layer5;
uniform sampler2D u_layer6;
uniform sampler2D u_layer7;

layout(location = 0) out vec4 out_colour;   // rgb, a = 1 on object pixels
layout(location = 1) out vec4 out_exit;     // first exit point (world xyz), w = path length inside (-1: none)
layout(location = 2) out vec4 out_extra;    // thickness, exits taken, thin fallback (0/1), exits matched

#include "refract.voxels.glsl"

// -- smoothed density -------------------------------------------------------------------------
// rho(p) = sum_c occ(c) K(|p - c|) / sum_c K, K(r) = (1 - r^2/R^2)^2 for r < R, over voxel
// centres c; its gradient (numerator only: the denominator is nearly constant) gives normals.

#if FITTED
// The same kernel over a fitted grid's boxes, as a quadrature in base grid units: each column's
// voxels in groups about one base slice tall (group centre, weight h x voxels, set fraction from
// the group's bits), and the depths outside [near, far] (all of an empty column) as clear
// samples one base slice apart. For full ranges [0, D] this is the regular sum.
vec4 density_and_gradient(vec3 p, float radius) {
    float r2max = radius * radius;
    int cells = int(ceil(radius));
    ivec2 base = ivec2(floor(p.xy - 0.5));
    float sum = 0.0, weight = 0.0;
    vec3 gradient = vec3(0.0);
    int depth = u_dims.z;
    for (int dx = 1 - cells; dx <= cells; ++dx)
    for (int dy = 1 - cells; dy <= cells; ++dy) {
        ivec2 c = base + ivec2(dx, dy);
        vec2 rxy = p.xy - (vec2(c) + 0.5);
        float qxy = 1.0 - dot(rxy, rxy) / r2max;
        if (qxy <= 0.0) continue;
        float reach = sqrt(qxy) * radius;     // |p.z - centre| < reach
        vec2 range = column_range(c);
        bool full = range.y > range.x;
        float near = full ? range.x : 0.0, far = full ? range.y : 0.0;
        if (full) {
            float h = (far - near) / float(depth);
            int m = max(1, int(1.0 / h));     // voxels per group
            int g0 = max(0, int(floor(((p.z - reach - near) / h) / float(m))) - 1);
            int g1 = min((depth - 1) / m, int(floor(((p.z + reach - near) / h) / float(m))) + 1);
            for (int g = g0; g <= g1; ++g) {
                int k0 = g * m, k1 = min(depth, k0 + m) - 1;
                vec3 r = p - vec3(vec2(c) + 0.5, near + 0.5 * float(k0 + k1 + 1) * h);
                float q = 1.0 - dot(r, r) / r2max;
                if (q <= 0.0) continue;
                float size = h * float(k1 - k0 + 1);
                weight += q * q * size;
                int n = count_set(c, k0, k1);
                if (n > 0) {
                    float part = h * float(n);
                    sum += q * q * part;
                    gradient += (-4.0 / r2max) * q * r * part;
                }
            }
        }
        // clear samples below near (centres near - 0.5 - n) and above far (far + 0.5 + n)
        for (int side = 0; side < 2; ++side) {
            float edge = side == 0 ? near : far;
            float away = side == 0 ? edge - p.z : p.z - edge;   // p's distance beyond the edge, signed
            int n0 = max(0, int(floor(away - reach - 0.5)));
            int n1 = int(ceil(away + reach - 0.5));
            for (int n = n0; n <= n1; ++n) {
                float cz = side == 0 ? edge - 0.5 - float(n) : edge + 0.5 + float(n);
                vec3 r = p - vec3(vec2(c) + 0.5, cz);
                float q = 1.0 - dot(r, r) / r2max;
                if (q > 0.0) weight += q * q;
            }
        }
    }
    return vec4(gradient, weight > 0.0 ? sum / weight : 0.0);
}
#else
vec4 density_and_gradient(vec3 p, float radius) {
    float r2max = radius * radius;
    int cells = int(ceil(radius));
    ivec3 base = ivec3(floor(p - 0.5));
    float sum = 0.0, weight = 0.0;
    vec3 gradient = vec3(0.0);
    // k innermost: consecutive slices of one column share a texel, so ``occupied`` hits its cache.
    for (int dx = 1 - cells; dx <= cells; ++dx)
    for (int dy = 1 - cells; dy <= cells; ++dy) {
        vec2 rxy = p.xy - (vec2(base.xy + ivec2(dx, dy)) + 0.5);
        float qxy = 1.0 - dot(rxy, rxy) / r2max;
        if (qxy <= 0.0) continue;
        for (int dz = 1 - cells; dz <= cells; ++dz) {
            ivec3 c = base + ivec3(dx, dy, dz);
            vec3 r = p - (vec3(c) + 0.5);
            float q = 1.0 - dot(r, r) / r2max;
            if (q <= 0.0) continue;
            weight += q * q;
            if (occupied(c)) {
                sum += q * q;
                gradient += (-4.0 / r2max) * q * r;
            }
        }
    }
    return vec4(gradient, weight > 0.0 ? sum / weight : 0.0);
}
#endif

// Where the refracted ray leaves the solid: the first clear voxel after at least one set voxel.
// Returns the world distance t, or -1 when no set voxel comes within SKIP_CELLS cells (a part
// thinner than the voxels: the caller treats it as a thin sheet).
float march_exit(vec3 o_world, vec3 d_world) {
    vec3 o = to_grid(o_world), d = grid_direction(d_world);
    vec2 span = box_span(o, d);
    float t = max(span.x, 0.0);
    if (t >= span.y) return -1.0;
    Dda s = dda_start(o, d, t);
    bool inside = false;
    int skipped = 0;
    int limit = max_steps();
    float t_exit = -1.0;
    for (int n = 0; n < limit; ++n) {
        if (occupied(s.cell)) {
            inside = true;
        } else if (inside) {
            t_exit = s.t;
            break;
        } else if (++skipped > SKIP_CELLS) {
#if FITTED
            // cells are thinner than the base grid's: allow SKIP_CELLS base voxel lengths
            if (length(d) * (s.t - t) > float(SKIP_CELLS)) return -1.0;
#else
            return -1.0;
#endif
        }
        float t_out = min(min(s.t_next.x, s.t_next.y), s.t_next.z);
        if (t_out >= span.y) {
            if (inside) t_exit = span.y;
            break;
        }
        dda_step(s);
    }
    if (t_exit < 0.0) return -1.0;
#if REFINE_STEPS > 0
    // Sub-voxel exit: the rho = 1/2 crossing within one voxel length either side of the
    // voxel face, when the density brackets it there.
    float cell = 1.0 / length(mat3(u_world_to_grid) * d_world);
    float a = max(t_exit - cell, 0.0), b = t_exit + cell;
    if (density_and_gradient(o + d * a, DENSITY_RADIUS).w >= 0.5 && density_and_gradient(o + d * b, DENSITY_RADIUS).w < 0.5) {
        for (int n = 0; n < REFINE_STEPS; ++n) {
            float m = 0.5 * (a + b);
            if (density_and_gradient(o + d * m, DENSITY_RADIUS).w >= 0.5) a = m; else b = m;
        }
        t_exit = 0.5 * (a + b);
    }
#endif
    return t_exit;
}

vec3 outward_normal(vec3 p_world, vec3 fallback) {
    vec3 g = density_and_gradient(to_grid(p_world), KERNEL_RADIUS).xyz;
    vec3 n = -(u_normal_to_world * g);
    float len = length(n);
    return len > 1e-12 ? n / len : fallback;
}

// -- exact surface layers ---------------------------------------------------------------------

// GLSL 3.30 indexes sampler arrays with constant expressions only, hence the chain.
vec4 layer_texel(int l, ivec2 px) {
    if (l == 0) return texelFetch(u_layer0, px, 0);
#if N_LAYERS > 1
    if (l == 1) return texelFetch(u_layer1, px, 0);
#endif
#if N_LAYERS > 2
    if (l == 2) return texelFetch(u_layer2, px, 0);
#endif
#if N_LAYERS > 3
    if (l == 3) return texelFetch(u_layer3, px, 0);
#endif
#if N_LAYERS > 4
    if (l == 4) return texelFetch(u_layer4, px, 0);
#endif
#if N_LAYERS > 5
    if (l == 5) return texelFetch(u_layer5, px, 0);
#endif
#if N_LAYERS > 6
    if (l == 6) return texelFetch(u_layer6, px, 0);
#endif
#if N_LAYERS > 7
    if (l == 7) return texelFetch(u_layer7, px, 0);
#endif
    return vec4(0.0);
}

// The ray through window point frag, moved by u_jitter (the layers were drawn with it too).
vec3 pixel_direction(vec2 frag) {
    vec2 ndc = 2.0 * (frag + u_jitter) / u_size - 1.0;
    return normalize(u_forward + ndc.x * u_half_extent.x * u_right + ndc.y * u_half_extent.y * u_up);
}

// The layer point seen through pixel px that lies closest to q (within u_match_radius voxels,
// and q within u_match_plane voxels of its tangent plane): its position s and outward normal
// n (facing along d). Returns false when no layer qualifies.
bool match_pixel(ivec2 px, vec3 q, vec3 d, out vec3 s, out vec3 n) {
    s = vec3(0.0);
    n = vec3(0.0);
    if (any(lessThan(px, ivec2(0))) || any(greaterThanEqual(px, ivec2(u_size)))) return false;
    vec3 ray = pixel_direction(vec2(px) + 0.5);
    float best = u_match_radius * u_voxel;
    bool found = false;
    for (int l = 0; l < N_LAYERS; ++l) {
        vec4 layer = layer_texel(l, px);
        if (layer.w <= 0.0) break;
        vec3 point = u_eye + ray * layer.w;
        vec3 normal = dot(layer.xyz, d) < 0.0 ? -layer.xyz : layer.xyz;
        float apart = length(q - point);
        if (apart > best || abs(dot(q - point, normal)) > u_match_plane * u_voxel) continue;
        best = apart;
        s = point;
        n = normal;
        found = true;
    }
    return found;
}

// The exact surface where the ray p + t d left the voxels near q: the matched layer points of
// the four pixel centres around q's image position, weighted bilinearly, give a point and an
// outward normal. Moves q to the ray's crossing of that tangent plane and returns the normal
// (w = 1), or w = 0 when nothing matches or the crossing lies too far from q.
vec4 match_exit(vec3 p, vec3 d, inout vec3 q) {
    vec3 v = q - u_eye;
    float z = dot(v, u_forward);
    if (z <= 0.0) return vec4(0.0);
    vec2 ndc = vec2(dot(v, u_right), dot(v, u_up)) / (z * u_half_extent);
    vec2 frag = (ndc * 0.5 + 0.5) * u_size - 0.5 - u_jitter;   // in pixel-centre units
    ivec2 px0 = ivec2(floor(frag));
    vec2 f = frag - vec2(px0);
    vec3 point = vec3(0.0), normal = vec3(0.0);
    float weight = 0.0;
    for (int k = 0; k < 4; ++k) {
        ivec2 o = ivec2(k & 1, k >> 1);
        float wk = (o.x == 1 ? f.x : 1.0 - f.x) * (o.y == 1 ? f.y : 1.0 - f.y);
        vec3 s, n;
        if (wk > 0.0 && match_pixel(px0 + o, q, d, s, n)) {
            point += wk * s;
            normal += wk * n;
            weight += wk;
        }
    }
    if (weight <= 0.0 || length(normal) < 1e-6) return vec4(0.0);
    point /= weight;
    normal = normalize(normal);
    float facing = dot(d, normal);
    if (facing < 0.02) return vec4(0.0);                  // grazing: no reliable crossing
    vec3 crossing = p + d * (dot(point - p, normal) / facing);
    if (length(crossing - q) > u_match_radius * u_voxel) return vec4(0.0);
    q = crossing;
    return vec4(normal, 1.0);
}

// -- background -------------------------------------------------------------------------------

vec3 background(vec3 o, vec3 d) {
    float facing = dot(d, u_forward);
    if (facing <= 1e-6) return u_sky;
    float t = dot(u_backdrop_center - o, u_forward) / facing;
    if (t < 0.0) return u_sky;
    vec3 hit = o + d * t - u_backdrop_center;
    vec2 st = vec2(dot(hit, u_right), dot(hit, u_up)) / u_backdrop_half;
#if BACKGROUND_IMAGE
    vec2 uv = vec2(st.x / u_aspect, st.y) * 0.5 + 0.5;
    return texture(u_background, uv).rgb;
#else
    vec2 square = floor(st * (0.5 * u_checks));
    return mod(square.x + square.y, 2.0) < 0.5 ? u_check_light : u_check_dark;
#endif
}

// -- main -------------------------------------------------------------------------------------

void main() {
    ivec2 px = ivec2(gl_FragCoord.xy);
#if FLAGGED
    if (texelFetch(u_flags, px, 0).r < 0.5) {
        out_colour = vec4(0.0);
        out_exit = vec4(0.0, 0.0, 0.0, -1.0);
        out_extra = vec4(0.0);
        return;
    }
#endif
    vec3 d0 = pixel_direction(gl_FragCoord.xy);

    float thickness = 0.0;
#if THICKNESS
    thickness = thickness_along(u_eye, d0);
#endif
    out_exit = vec4(0.0, 0.0, 0.0, -1.0);
    out_extra = vec4(thickness, 0.0, 0.0, 0.0);
#if REFRACT
    vec4 front = texelFetch(u_layer0, px, 0);
    if (front.w > 0.0) {
        vec3 p1 = u_eye + d0 * front.w;
        vec3 n1 = front.xyz;
        if (dot(n1, d0) > 0.0) n1 = -n1;   // smooth normals can face away near silhouettes
        vec3 d = refract(d0, n1, 1.0 / u_ior);
        float cos_i = clamp(-dot(d0, n1), 0.0, 1.0);
        float f0 = (u_ior - 1.0) / (u_ior + 1.0);
        float fresnel = u_fresnel * (f0 * f0 + (1.0 - f0 * f0) * pow(1.0 - cos_i, 5.0));
        vec3 reflected = background(p1, reflect(d0, n1));

        vec3 p = p1;
        float inside = 0.0;
        float thin = 0.0;
        float matched = 0.0;
        int exits = 0;
        vec3 d_out = d;
        vec3 first_exit = p1;
        for (int n = 0; n < MAX_EXITS; ++n) {
            float t = march_exit(p, d);
            exits = n + 1;
            if (t < 0.0) {
                // Thinner than the voxels: leave as through a sheet of parallel faces.
                if (n == 0) { d_out = d0; thin = 1.0; }
                else d_out = d;
                break;
            }
            vec3 q = p + d * t;
            if (n == 0) first_exit = q;    // the voxel march's own exit, before matching
            vec3 n_out;
#if MATCH_EXITS
            vec4 exact = match_exit(p, d, q);
            if (exact.w > 0.0) {
                n_out = exact.xyz;
                matched += 1.0;
            } else
#endif
            {
                n_out = outward_normal(q, d);
                // The estimate must face along the ray at an exit; mirror it across the ray's
                // normal plane if it does not (noise at grazing exits).
                float along = dot(d, n_out);
                if (along < 0.0) n_out = normalize(n_out - 2.0 * along * d);
            }
            inside += length(q - p);
            vec3 leaving = refract(d, -n_out, u_ior);
            p = q;
            if (dot(leaving, leaving) > 0.0) { d_out = leaving; break; }
            d = reflect(d, -n_out);   // total internal reflection: march on inside
            d_out = d;
        }
        vec3 transmitted = background(p, d_out) * exp(-u_sigma * inside);
        out_colour = vec4(mix(transmitted, reflected, fresnel), 1.0);
        out_exit = vec4(first_exit, inside);
        out_extra = vec4(thickness, float(exits), thin, matched / float(exits));
        return;
    }
#endif
    out_colour = vec4(background(u_eye, d0), 0.0);
}
