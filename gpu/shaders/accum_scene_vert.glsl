#version 430
// Accumulation-buffer competitor (gpu/competitors/accum.py): one pass of one plan sample.
// World-space float32 corners (flat per-triangle arrays) through the off-axis thin-lens matrix.
uniform mat4 clip_from_world;

in vec3 in_position;
in vec3 in_normal;
in vec3 in_color;
in vec2 in_uv;

out vec3 v_position;
flat out vec3 v_normal;
out vec3 v_color;
out vec2 v_uv;

void main() {
    v_position = in_position;
    v_normal = in_normal;
    v_color = in_color;
    v_uv = in_uv;
    gl_Position = clip_from_world * vec4(in_position, 1.0);
}
