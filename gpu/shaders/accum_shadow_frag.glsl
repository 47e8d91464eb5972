#version 430
// Accumulation-buffer competitor: stores the linear depth (scene units) of the nearest surface.
in float v_depth;
out float f_depth;

void main() {
    f_depth = v_depth;
}
