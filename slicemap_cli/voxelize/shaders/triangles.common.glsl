// The triangles a voxelize pass reads (gl.shader_source includes it): binding 0, x, y, z per
// vertex (grid coordinates, float32); binding 1, 3 vertex indices per triangle.
layout(std430, binding = 0) readonly buffer Vertices { float vertex_data[]; };
layout(std430, binding = 1) readonly buffer Faces { uint face_data[]; };

vec3 vertex(uint v) {
    return vec3(vertex_data[3u * v], vertex_data[3u * v + 1u], vertex_data[3u * v + 2u]);
}
