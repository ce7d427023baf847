#version 330 core
// Triangles arrive in grid coordinates (u, v, w), transformed on the CPU in float64.
// (u, v) -> clip space of the current tile; w rides along as a varying. gl_Position.z is 0 so no
// fragment is ever clipped by near/far: every crossing of the column must land.
in vec3 in_grid;
uniform vec4 u_tile;   // (u0, v0, tile width, tile height) in pixels
noperspective out float v_depth;

void main() {
    vec2 ndc = 2.0 * (in_grid.xy - u_tile.xy) / u_tile.zw - 1.0;
    gl_Position = vec4(ndc, 0.0, 1.0);
    v_depth = in_grid.z;
}
