#version 430
// Aggregation (paper §5.4): output o accumulates a * rgb and a over the pixels defined at this
// sample, and mean(a) * coverage, in the shader into two RGBA32F images (no global
// blending): acc_rgb (rgb, coverage) and acc_w (per-channel weights). One dispatch per nonzero
// A[i, o]; renormalised on readback.
layout(local_size_x = 8, local_size_y = 8) in;

layout(std430, binding = 6) readonly buffer Rgba { vec4 rgba[]; };  // (N,): premultiplied rgb, 0 undefined / 1 + coverage
layout(rgba32f, binding = 0) uniform image2D acc_rgb;
layout(rgba32f, binding = 1) uniform image2D acc_w;

uniform int u_w;
uniform int u_h;
uniform vec3 u_a;  // A[i, o] (the same in the three channels for scalar weights)

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    if (p.x >= u_w || p.y >= u_h) return;
    vec4 s = rgba[p.y * u_w + p.x];
    if (s.w == 0.0) return;
    float cov = (s.w - 1.0) * ((u_a.x + u_a.y + u_a.z) / 3.0);
    imageStore(acc_rgb, p, imageLoad(acc_rgb, p) + vec4(u_a * s.rgb, cov));
    imageStore(acc_w, p, imageLoad(acc_w, p) + vec4(u_a, 0.0));
}
