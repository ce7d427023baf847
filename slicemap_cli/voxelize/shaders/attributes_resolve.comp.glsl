#version 430
// voxelize --attributes on GL, last step: one invocation per record turns the sums of
// attributes.common.glsl into the record (attributes_cpu.finish's rules): 8-bit sRGB colour and
// linear alpha of the mean (packed RGBA8, r in the low byte), the renormalised mean normal, the
// majority material (ties to the lower index; NO_MATERIAL when none) and the sample count.
// out: per record 6 words: colour, normal x, y, z (float bits), material, count.
// Injected: TALLY.
layout(local_size_x = 64) in;
layout(std430, binding = 7) readonly buffer Accum { uint accum[]; };
layout(std430, binding = 3) writeonly buffer Records { uint records[]; };
uniform uint u_records;
uniform int u_stride;

const float COLOR_ONE = 65536.0;

uint srgb8(float x) {
    x = clamp(x, 0.0, 1.0);
    x = x <= 0.0031308 ? x * 12.92 : 1.055 * pow(x, 1.0 / 2.4) - 0.055;
    return uint(floor(x * 255.0 + 0.5));
}

void main() {
    uint r = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * 64u;
    if (r >= u_records) return;
    uint at = r * uint(u_stride);
    uint n = accum[at + 7u];
    uint color = 0u, material = 0xFFFFFFFFu;
    vec3 normal = vec3(0.0);
    if (n > 0u) {
        float scale = 1.0 / (float(n) * COLOR_ONE);
        for (uint ch = 0u; ch < 4u; ++ch) {
            float mean = float(accum[at + ch]) * scale;
            color |= (ch < 3u ? srgb8(mean) : uint(floor(clamp(mean, 0.0, 1.0) * 255.0 + 0.5))) << (8u * ch);
        }
        vec3 sum = vec3(float(int(accum[at + 4u])), float(int(accum[at + 5u])), float(int(accum[at + 6u])));
        float len = length(sum);
        if (len > 0.0) normal = sum / len;
#if TALLY
        uint best = 0u;
        for (uint m = 0u; m < uint(TALLY); ++m) {
            uint count = accum[at + 8u + m];
            if (count > best) { best = count; material = m; }
        }
#endif
    }
    records[6u * r] = color;
    records[6u * r + 1u] = floatBitsToUint(normal.x);
    records[6u * r + 2u] = floatBitsToUint(normal.y);
    records[6u * r + 3u] = floatBitsToUint(normal.z);
    records[6u * r + 4u] = material;
    records[6u * r + 5u] = n;
}
