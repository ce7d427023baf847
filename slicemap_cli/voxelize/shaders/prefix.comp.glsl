#version 430
// Solid mode's last step after voxelize_scan.comp.glsl: bit k of a column becomes the XOR of
// its toggles 0..k (raster_cpu._prefix_xor's scan), one invocation per column, layers in order.
// Below layer 0 there are no toggles, so the scan starts from 0.
layout(local_size_x = 8, local_size_y = 8) in;
layout(r32ui, binding = 0) uniform coherent uimage2DArray u_words;
uniform ivec2 u_size;
uniform int u_layers;

void main() {
    ivec2 texel = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(texel, u_size))) return;
    uint carry = 0u;
    for (int layer = 0; layer < u_layers; ++layer) {
        uint x = imageLoad(u_words, ivec3(texel, layer)).x;
        x ^= x << 1u;
        x ^= x << 2u;
        x ^= x << 4u;
        x ^= x << 8u;
        x ^= x << 16u;
        x ^= carry;
        imageStore(u_words, ivec3(texel, layer), uvec4(x));
        carry = (x >> 31u) != 0u ? 0xFFFFFFFFu : 0u;
    }
}
