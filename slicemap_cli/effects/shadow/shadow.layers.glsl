// Transmittance through the opacity layers of a light grid at an arbitrary point p: shadow's
// counting rule (effects/shadow/__init__.py) without the receiver-plane correction, for points
// that are not on a voxelized surface (inside a scattering medium: effects/scatter). The
// blockers of layer l are the set slices k < floor(w - u_layers_bias) of p's column and
// T = prod_l (1 - alpha_l)^n_l; 1 outside the columns or behind a spot's eye. The CPU rule is
// effects/shadow/lookup.py's transmittance_at with no normals.
// Injected: LAYERS_N (opacity layers, >= 0), LAYERS_WORDS (words per column), LAYERS_TEXELS
// (array layers of 4 words per opacity layer), LAYERS_FITTED (0/1). Needs solid_count_bits
// (shadow.solid.glsl, included before this file).
uniform usampler2DArray u_layers_bits;  // layer LAYERS_TEXELS * l + q / 4, component q % 4 = word q
uniform sampler2D u_layers_range;       // LAYERS_FITTED: (near, far) per column in base slices; NaN: empty
uniform mat4 u_layers_to_grid;          // world -> homogeneous light grid
uniform ivec3 u_layers_grid;            // W, H, D
uniform float u_layers_ratio;           // near / far of a spot's eye-linear slices; 1: orthographic
uniform float u_layers_bias;            // slices
#if LAYERS_N > 0
uniform float u_layers_alpha[LAYERS_N];
#endif

float layers_transmittance(vec3 p) {
#if LAYERS_N > 0
    vec4 g = u_layers_to_grid * vec4(p, 1.0);
    if (g.w <= 0.0) return 1.0;
    vec3 uvw = g.xyz / g.w;
    if (uvw.x < 0.0 || uvw.y < 0.0 || uvw.x >= float(u_layers_grid.x) || uvw.y >= float(u_layers_grid.y)) return 1.0;
    float depth = float(u_layers_grid.z);
    float w = uvw.z;
    if (u_layers_ratio != 1.0) {   // projective depth -> eye-linear slices, as the voxelizer maps them
        float t = w / depth;
        float below = 1.0 - t * (1.0 - u_layers_ratio);
        w = below > 0.0 ? depth * u_layers_ratio * t / below : depth + 1.0;
    }
    ivec2 column = ivec2(floor(uvw.xy));
#if LAYERS_FITTED
    vec2 range = texelFetch(u_layers_range, column, 0).xy;
    if (isnan(range.x)) return 1.0;
    w = (w - range.x) * depth / (range.y - range.x);
#endif
    int limit = int(clamp(floor(w - u_layers_bias), 0.0, depth));
    int full = limit >> 5;
    int rest = limit & 31;
    float transmittance = 1.0;
    for (int l = 0; l < LAYERS_N; ++l) {
        uint n = 0u;
        for (int q = 0; q < LAYERS_WORDS && q <= full; ++q) {
            if (q == full && rest == 0) break;
            uint word = texelFetch(u_layers_bits, ivec3(column, LAYERS_TEXELS * l + (q >> 2)), 0)[q & 3];
            if (q == full) word &= (1u << uint(rest)) - 1u;
            n += solid_count_bits(word);
        }
        if (n > 0u) transmittance *= u_layers_alpha[l] >= 1.0 ? 0.0 : pow(1.0 - u_layers_alpha[l], float(n));
    }
    return transmittance;
#else
    return 1.0;
#endif
}
