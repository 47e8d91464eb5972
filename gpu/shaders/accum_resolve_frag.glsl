#version 430
// Accumulation-buffer competitor: adds one pass, weighted by the plan's aggregation row, into an
// output's accumulators (additive blending): rgb += A * alpha * c, weight += A * alpha.
uniform sampler2D pass_rgba;
uniform vec3 weight;  // A of this (sample, output), per channel (or one value thrice)

layout(location = 0) out vec4 f_rgb;
layout(location = 1) out vec4 f_weight;

void main() {
    vec4 c = texelFetch(pass_rgba, ivec2(gl_FragCoord.xy), 0);
    vec3 aw = weight * c.a;
    f_rgb = vec4(aw * c.rgb, 0.0);
    f_weight = vec4(aw, 0.0);
}
