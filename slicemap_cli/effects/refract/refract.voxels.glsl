// The solid voxels of the refraction march, shared with scatter's march: the words, the grid,
// the traversal (Amanatides & Woo) and the inside length along a ray. Included by
// refract.march.frag.glsl and effects/scatter/scatter.march.frag.glsl; the grid conventions are
// refract.march.frag.glsl's header. Injected: FITTED (0/1).
uniform usampler2DArray u_bits;
uniform ivec3 u_dims;                // W, H, D
uniform sampler2D u_range;           // FITTED: (near, far) per column in base slices; empty (0, -1)
uniform mat4 u_world_to_grid;        // affine

// -- voxels -----------------------------------------------------------------------------------

ivec3 cached_texel = ivec3(-1);
uvec4 cached_value = uvec4(0u);

bool occupied(ivec3 c) {
    if (any(lessThan(c, ivec3(0))) || any(greaterThanEqual(c, u_dims))) return false;
    ivec3 texel = ivec3(c.xy, c.z >> 7);
    if (texel != cached_texel) {
        cached_texel = texel;
        cached_value = texelFetch(u_bits, texel, 0);
    }
    uint word = cached_value[(c.z >> 5) & 3];
    return ((word >> uint(c.z & 31)) & 1u) != 0u;
}

vec3 to_grid(vec3 p) { return (u_world_to_grid * vec4(p, 1.0)).xyz; }

const float BIG = 1e30;

#if FITTED
// (near, far) of column c; (0, -1) for an empty column and outside the grid.
vec2 column_range(ivec2 c) {
    if (any(lessThan(c, ivec2(0))) || any(greaterThanEqual(c, u_dims.xy))) return vec2(0.0, -1.0);
    return texelFetch(u_range, c, 0).xy;
}

uint column_word(ivec2 c, int q) {
    ivec3 texel = ivec3(c, q >> 2);
    if (texel != cached_texel) {
        cached_texel = texel;
        cached_value = texelFetch(u_bits, texel, 0);
    }
    return cached_value[q & 3];
}

int popcount32(uint v) {
    v = v - ((v >> 1) & 0x55555555u);
    v = (v & 0x33333333u) + ((v >> 2) & 0x33333333u);
    return int((((v + (v >> 4)) & 0x0F0F0F0Fu) * 0x01010101u) >> 24);
}

// Set voxels among slices k0..k1 (0 <= k0 <= k1 < D) of column c (inside the grid).
int count_set(ivec2 c, int k0, int k1) {
    int n = 0;
    for (int q = k0 >> 5; q <= (k1 >> 5); ++q) {
        uint word = column_word(c, q);
        if (q == (k0 >> 5)) word &= 0xFFFFFFFFu << uint(k0 & 31);
        if (q == (k1 >> 5)) word &= 0xFFFFFFFFu >> uint(31 - (k1 & 31));
        n += popcount32(word);
    }
    return n;
}
#endif

vec3 grid_direction(vec3 d) {
    vec3 g = mat3(u_world_to_grid) * d;
    // No zero components: the slab and DDA divisions stay finite.
    return mix(g, vec3(1e-20), lessThan(abs(g), vec3(1e-20)));
}

// t range of the ray inside the grid box [0, dims]; empty when x >= y.
vec2 box_span(vec3 o, vec3 d) {
    vec3 inv = 1.0 / d;
    vec3 t0 = (vec3(0.0) - o) * inv;
    vec3 t1 = (vec3(u_dims) - o) * inv;
    vec3 lo = min(t0, t1), hi = max(t0, t1);
    return vec2(max(max(lo.x, lo.y), lo.z), min(min(hi.x, hi.y), hi.z));
}

// Amanatides & Woo traversal state.
struct Dda {
    ivec3 cell;
    ivec3 stp;
    vec3 t_next;
    vec3 t_delta;
    float t;
    vec3 o;          // FITTED: the ray (grid), for the next depth plane
    vec3 d;
    vec2 range;      // FITTED: the current column's (near, far); empty: (0, -1)
};

#if FITTED
// t where the ray leaves the current cell through a depth plane (BIG: never).
void fitted_next_z(inout Dda s) {
    int k = s.cell.z;
    float h = (s.range.y - s.range.x) / float(u_dims.z);
    float lo = -BIG, hi = BIG;
    if (s.range.y > s.range.x) {
        if (k < 0) hi = s.range.x;
        else if (k >= u_dims.z) lo = s.range.y;
        else {
            lo = s.range.x + float(k) * h;
            hi = k == u_dims.z - 1 ? s.range.y : s.range.x + float(k + 1) * h;
        }
    }
    float plane = s.stp.z > 0 ? hi : lo;
    s.t_next.z = abs(plane) >= BIG ? BIG : (plane - s.o.z) / s.d.z;
}

// Enter column s.cell.xy at base depth wb: its cell there, and the next depth plane.
void fitted_column(inout Dda s, float wb) {
    s.range = column_range(s.cell.xy);
    if (s.range.y > s.range.x) {
        float x = (wb - s.range.x) * (float(u_dims.z) / (s.range.y - s.range.x));
        s.cell.z = x < 0.0 ? -1 : (x >= float(u_dims.z) ? u_dims.z : min(int(floor(x)), u_dims.z - 1));
    } else {
        s.cell.z = -1;
    }
    fitted_next_z(s);
}
#endif

Dda dda_start(vec3 o, vec3 d, float t) {
    Dda s;
    vec3 p = o + d * t;
    s.cell = clamp(ivec3(floor(p)), ivec3(0), u_dims - 1);
    s.stp = ivec3(sign(d));
    vec3 inv = 1.0 / d;
    s.t_next = (vec3(s.cell) + max(vec3(s.stp), vec3(0.0)) - o) * inv;
    s.t_delta = abs(inv);
    s.t = t;
    s.o = o;
    s.d = d;
    s.range = vec2(0.0, float(u_dims.z));
#if FITTED
    fitted_column(s, p.z);
#endif
    return s;
}

// Moves to the next cell; returns the t where the ray enters it.
float dda_step(inout Dda s) {
    if (s.t_next.x <= s.t_next.y && s.t_next.x <= s.t_next.z) {
        s.t = s.t_next.x; s.t_next.x += s.t_delta.x; s.cell.x += s.stp.x;
#if FITTED
        fitted_column(s, s.o.z + s.d.z * s.t);
#endif
    } else if (s.t_next.y <= s.t_next.z) {
        s.t = s.t_next.y; s.t_next.y += s.t_delta.y; s.cell.y += s.stp.y;
#if FITTED
        fitted_column(s, s.o.z + s.d.z * s.t);
#endif
    } else {
        s.t = s.t_next.z; s.t_next.z += s.t_delta.z; s.cell.z += s.stp.z;
#if FITTED
        fitted_next_z(s);
#endif
    }
    return s.t;
}

#if FITTED
// Every column the ray crosses may hold D + 2 cells.
int max_steps() { return (u_dims.x + u_dims.y + 2) * (u_dims.z + 2) + 4; }
#else
int max_steps() { return u_dims.x + u_dims.y + u_dims.z + 4; }
#endif

// Inside length of the whole view ray: sum of its segments in set voxels.
float thickness_along(vec3 o_world, vec3 d_world) {
    vec3 o = to_grid(o_world), d = grid_direction(d_world);
    vec2 span = box_span(o, d);
    float t = max(span.x, 0.0);
    if (t >= span.y) return 0.0;
    Dda s = dda_start(o, d, t);
    float total = 0.0;
    int limit = max_steps();
    for (int n = 0; n < limit; ++n) {
        float t_in = s.t;
        bool occ = occupied(s.cell);
        float t_out = min(min(min(s.t_next.x, s.t_next.y), s.t_next.z), span.y);
        if (occ) total += max(t_out - t_in, 0.0);
        if (t_out >= span.y) break;
        dda_step(s);
    }
    return total;
}
