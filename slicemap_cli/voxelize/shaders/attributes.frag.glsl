#version 430
// voxelize --attributes on the rasterizer path: the words pass's triangles again (raster.vert.glsl,
// same tiles), so the same fragments; each becomes one sample (attributes.common.glsl) in the set
// voxels its depth reaches: surface, the slice min(floor(w), D - 1); solid, the two slices whose
// centres straddle the crossing (attributes_cpu's rules). Writes nothing to its target.
// Injected: SOLID, FITTED, WANT_COLOR, TALLY.
noperspective in float v_depth;
uniform int u_depth;
uniform float u_eye_ratio;
uniform ivec2 u_origin;   // the tile's first column
#if FITTED
uniform sampler2D u_range;   // RG32F (near, far), texel (i, j) = column (i, j)
#endif
#include "triangles.common.glsl"
layout(location = 0) out uint nothing;

#include "attributes.common.glsl"
#include "depth.common.glsl"

void main() {
    ivec2 column = u_origin + ivec2(gl_FragCoord.xy);
    float w = v_depth;
#if FITTED
    vec2 range = texelFetch(u_range, column, 0).xy;
#else
    vec2 range = vec2(0.0);
#endif
    nothing = 0u;
    if (!slice_depth(w, range)) discard;
#if SOLID
    int ks = clamp(int(floor(w - 0.5)) + 1, 0, u_depth);
    add_sample(uint(gl_PrimitiveID), column, ks - 1, ks, u_depth);
#else
    if (w < 0.0 || w > float(u_depth)) discard;
    int k = min(int(floor(w)), u_depth - 1);
    add_sample(uint(gl_PrimitiveID), column, k, k, u_depth);
#endif
}
