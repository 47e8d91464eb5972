#version 430
// Request pass (paper §5.3.1): forward flow f(0, s) = root + sum_k c_k(s) weights_k of one flow
// layer, float32 summed in pilot order like the CPU executor; one dispatch per (layer, pilot chunk):
// the first chunk starts from the root, later ones continue from the stored float32 partial sum.
// The offsets are stored pilot-major, (pilot, channel, pixel), so neighbouring invocations read
// neighbouring words.
#include "dispatch.glsl"
layout(local_size_x = LOCAL) in;

layout(std430, binding = 0) readonly buffer Root { float root[]; };      // (F, N, 3)
layout(std430, binding = 1) readonly buffer Weights { float weights[]; }; // (n_chunk, 3, N) of layer u_layer
layout(std430, binding = 2) readonly buffer Valid { int valid[]; };       // (F, N)
layout(std430, binding = 3) buffer Cand { vec4 cand[]; };                 // (F, N): (qx, qy, qz, m)
layout(std430, binding = 4) readonly buffer Coeff { float coeff[]; };     // (K,) float32 c(s)

uniform int u_n;        // pixels
uniform int u_layer;    // flow layer
uniform int u_k0;       // first pilot of the chunk
uniform int u_nk;       // pilots in the chunk
uniform int u_first;    // 1: start from the root
uniform int u_root_only;  // 1: the root sample (copy the root)

void main() {
    int i = flat_invocation();
    if (i >= u_n) return;
    int g = u_layer * u_n + i;
    vec3 r = vec3(root[3 * g], root[3 * g + 1], root[3 * g + 2]);
    if (u_root_only != 0 || valid[g] == 0) {
        if (u_first != 0) cand[g] = vec4(r, 0.0);
        return;
    }
    vec3 a = (u_first != 0) ? r : cand[g].xyz;
    for (int j = 0; j < 3; ++j) {
        precise float s = a[j];
        for (int k = 0; k < u_nk; ++k) {
            precise float t = coeff[u_k0 + k] * weights[(k * 3 + j) * u_n + i];
            s = s + t;
        }
        a[j] = s;
    }
    cand[g] = vec4(a, 0.0);
}
