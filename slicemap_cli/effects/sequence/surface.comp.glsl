#version 430
// The refract camera pass's vertices of an animated frame (effects/sequence/effects.py,
// ResidentSurface), built on the GPU from the resident rig: STAGE 0 gives each vertex its
// smooth normal the way the static render's trimesh does (refract/render.py vertex_normals):
// the unit normals of its faces (degenerate ones left out) weighted by the face's angle at the
// vertex (a face with an angle under 1e-8 weighs 0; a vertex whose faces all weigh 0 weighs
// them 1 each), the sum made unit; STAGE 1 writes per face corner its posed position and its
// vertex's normal, 6 floats (refract/render.py's "3f 3f" layout), in float32 arithmetic.
layout(local_size_x = 64) in;
layout(std430, binding = 0) readonly buffer Posed { float posed[]; };      // x, y, z per vertex (world)
layout(std430, binding = 1) readonly buffer Faces { uint faces[]; };       // 3 per face, the frame's winding
layout(std430, binding = 2) readonly buffer Start { uint start[]; };       // V + 1: each vertex's first incidence
layout(std430, binding = 3) readonly buffer Incident { uint incident[]; }; // the faces at each vertex
layout(std430, binding = 4) buffer Normals { float normals[]; };           // x, y, z per vertex
layout(std430, binding = 5) writeonly buffer Corners { float corners[]; };
uniform uint u_count;  // vertices (STAGE 0) or faces (STAGE 1)

vec3 at(uint v) {
    return vec3(posed[3u * v], posed[3u * v + 1u], posed[3u * v + 2u]);
}

// acos to about 1e-7 on every driver (Abramowitz & Stegun 4.4.46, |error| <= 2e-8 in exact
// arithmetic): GLSL lets acos itself be off by thousands of ULP (llvmpipe's: ~1e-4).
float arccos(float x) {
    float y = abs(clamp(x, -1.0, 1.0));
    float p = -0.0012624911;
    p = p * y + 0.0066700901; p = p * y - 0.0170881256; p = p * y + 0.0308918810;
    p = p * y - 0.0501743046; p = p * y + 0.0889789874; p = p * y - 0.2145988016;
    p = p * y + 1.5707963050;
    float r = sqrt(1.0 - y) * p;
    return x < 0.0 ? 3.14159265358979 - r : r;
}

vec3 unit(vec3 d) {
    float len = length(d);
    return len > 1e-13 ? d / len : vec3(0.0);
}

void main() {
    uint i = gl_GlobalInvocationID.x + gl_GlobalInvocationID.y * gl_NumWorkGroups.x * 64u;
    if (i >= u_count) return;
#if STAGE == 0
    vec3 weighted = vec3(0.0), plain = vec3(0.0);
    float weight = 0.0;
    for (uint k = start[i]; k < start[i + 1u]; ++k) {
        uint f = incident[k];
        uint a = faces[3u * f], b = faces[3u * f + 1u], c = faces[3u * f + 2u];
        vec3 p0 = at(a), p1 = at(b), p2 = at(c);
        vec3 n = cross(p1 - p0, p2 - p0);
        float len = length(n);
        if (!(len > 1e-13)) continue;  // degenerate: no normal
        n /= len;
        vec3 u = unit(p1 - p0), v = unit(p2 - p0), w = unit(p2 - p1);
        float a0 = arccos(dot(u, v));
        float a1 = arccos(dot(-u, w));
        float a2 = 3.14159265358979 - a0 - a1;
        float angle = i == a ? a0 : (i == b ? a1 : a2);
        if (a0 < 1e-8 || a1 < 1e-8 || a2 < 1e-8) angle = 0.0;
        weighted += angle * n;
        plain += n;
        weight += angle;
    }
    vec3 sum = weight > 0.0 ? weighted : plain;
    float len = length(sum);
    vec3 n = len > 1e-13 ? sum / len : vec3(0.0);
    normals[3u * i] = n.x; normals[3u * i + 1u] = n.y; normals[3u * i + 2u] = n.z;
#else
    for (uint k = 0u; k < 3u; ++k) {
        uint v = faces[3u * i + k], o = (3u * i + k) * 6u;
        corners[o] = posed[3u * v]; corners[o + 1u] = posed[3u * v + 1u]; corners[o + 2u] = posed[3u * v + 2u];
        corners[o + 3u] = normals[3u * v]; corners[o + 4u] = normals[3u * v + 1u];
        corners[o + 5u] = normals[3u * v + 2u];
    }
#endif
}
