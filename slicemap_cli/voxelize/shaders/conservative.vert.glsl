#version 330 core
// Conservative mode: vertices go to the geometry shader untouched (grid coordinates).
in vec3 in_grid;
out vec3 v_grid;

void main() {
    v_grid = in_grid;
    gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
}
