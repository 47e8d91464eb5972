#version 430
// Accumulation-buffer competitor: depth pass of one shadow view (a light sample's frustum).
uniform mat4 view_from_world;
uniform mat4 clip_from_view;

in vec3 in_position;
out float v_depth;

void main() {
    vec4 pv = view_from_world * vec4(in_position, 1.0);
    v_depth = -pv.z;  // linear depth along the view axis, scene units
    gl_Position = clip_from_view * pv;
}
