// The optical path of light through a closed object, from its solid slicemap seen from the light
// (a light-space grid: orthographic along a directional light, or a spot's eye-linear frustum).
// Included by shadow.render.frag.glsl (SOLID: the coloured shadow such an object casts) and by
// effects/scatter/scatter.march.frag.glsl (d_light at every step of the march); the rule is
// effects/shadow/lookup.py's solid_depth_at, which does the same on the CPU.
//
// For a point p with light-grid coordinates (u, v, w) (w in slices, eye-linear for a spot) in
// column (floor(u), floor(v)): the set slices k < floor(w) of that column, plus the part
// w - floor(w) of p's own slice when that voxel is set, times the world length of one slice
// along the light ray through p. 0 outside the columns or behind a spot's eye.
uniform usampler2DArray u_solid_bits;  // the words, 4 to a texel: word q in texel layer q / 4
uniform ivec3 u_solid_grid;            // W, H, D
uniform mat4 u_solid_to_grid;          // the points' coordinates -> homogeneous light grid
uniform float u_solid_ratio;           // near / far of a spot's eye-linear slices; 1: orthographic
uniform float u_solid_slice;           // world length of a slice along the grid's depth axis
uniform int u_solid_spot;              // 1: the rays leave u_solid_light, slices across u_solid_axis
uniform vec3 u_solid_light;
uniform vec3 u_solid_axis;

uint solid_count_bits(uint x) {
    x = x - ((x >> 1u) & 0x55555555u);
    x = (x & 0x33333333u) + ((x >> 2u) & 0x33333333u);
    return (((x + (x >> 4u)) & 0x0F0F0F0Fu) * 0x01010101u) >> 24u;
}

// Light-grid coordinates (u, v, w) of p, w in eye-linear slices clamped to [0, D]; false outside
// the grid's columns (when ``inside_only``) or behind a spot's eye.
bool solid_grid_point(vec3 p, bool inside_only, out vec3 uvw) {
    vec4 g = u_solid_to_grid * vec4(p, 1.0);
    uvw = vec3(0.0);
    if (g.w <= 0.0) return false;
    uvw = g.xyz / g.w;
    if (inside_only && (uvw.x < 0.0 || uvw.y < 0.0 || uvw.x >= float(u_solid_grid.x) || uvw.y >= float(u_solid_grid.y)))
        return false;
    float depth = float(u_solid_grid.z);
    float w = uvw.z;
    if (u_solid_ratio != 1.0) {   // projective depth -> eye-linear slices, as the voxelizer maps them
        float t = w / depth;
        float below = 1.0 - t * (1.0 - u_solid_ratio);
        w = below > 0.0 ? depth * u_solid_ratio * t / below : depth;
    }
    uvw.z = clamp(w, 0.0, depth);
    return true;
}

// Set slices of ``column`` before slice coordinate w, the part w - floor(w) of slice floor(w)
// when it is set; 0 for a column outside the grid.
float solid_column_count(ivec2 column, float w) {
    if (any(lessThan(column, ivec2(0))) || any(greaterThanEqual(column, u_solid_grid.xy))) return 0.0;
    int own = int(floor(w));         // D: beyond the last slice, every slice counts
    int words = u_solid_grid.z >> 5;
    float count = 0.0;
    for (int q = 0; q < words && q <= (own >> 5); ++q) {
        uint word = texelFetch(u_solid_bits, ivec3(column, q >> 2), 0)[q & 3];
        if (q == (own >> 5)) {
            uint bit = uint(own & 31);
            if (((word >> bit) & 1u) != 0u) count += w - float(own);
            word &= (1u << bit) - 1u;
        }
        count += float(solid_count_bits(word));
    }
    return count;
}

// World length of one slice along the light ray through p.
float solid_along(vec3 p) {
    float along = u_solid_slice;
    if (u_solid_spot == 1) {
        vec3 ray = p - u_solid_light;
        along *= length(ray) / max(dot(ray, u_solid_axis), 1e-30);
    }
    return along;
}

float solid_light_depth(vec3 p) {
    vec3 uvw;
    if (!solid_grid_point(p, true, uvw)) return 0.0;
    return solid_column_count(ivec2(floor(uvw.xy)), uvw.z) * solid_along(p);
}

// solid_light_depth interpolated between columns: the counts at p's depth in the 4 columns whose
// centre lines are nearest p, weighted bilinearly by p's position between those centre lines
// (columns outside the grid count 0). It is continuous across column edges, where the count of
// one column jumps (the fine column pattern of d_light).
float solid_light_depth_smooth(vec3 p) {
    vec3 uvw;
    if (!solid_grid_point(p, false, uvw)) return 0.0;
    vec2 s = uvw.xy - 0.5;
    vec2 base = floor(s);
    vec2 f = s - base;
    ivec2 c = ivec2(base);
    float bottom = mix(solid_column_count(c, uvw.z), solid_column_count(c + ivec2(1, 0), uvw.z), f.x);
    float top = mix(solid_column_count(c + ivec2(0, 1), uvw.z), solid_column_count(c + ivec2(1, 1), uvw.z), f.x);
    return mix(bottom, top, f.y) * solid_along(p);
}
