#version 430
// Point splatting in the runtime (paper §6.2, Table 1 "point"): the warp pass replaced by a
// forward z-splat from the root. Every valid source r of every flow layer goes to the output
// pixel that contains q = f(0, s)(r); per pixel the nearest depth wins, ties to the smaller source
// index: 32-bit atomics in two passes (the depth's bits, which order like the depth for depth >= 0,
// then the index among the sources at that depth). The NNF set so written is shaded and
// aggregated like a minimal warp's (gpu/cpu.py _splat is the same on the CPU).
// u_pass 0: clear, 1: nearest depth, 2: smallest index at it, 3: -1 where nothing landed.
#include "dispatch.glsl"
layout(local_size_x = LOCAL) in;

layout(std430, binding = 2) buffer OutNnf { int out_nnf[]; };       // (F, N)
layout(std430, binding = 3) buffer OutDepth { uint out_depth[]; };  // (F, N): float bits
layout(std430, binding = 4) readonly buffer Cand { vec4 cand[]; };  // (F, N): (qx, qy, qz, m)

uniform int u_w;
uniform int u_h;
uniform int u_pass;

const int NONE = 0x7fffffff;
const uint INF_BITS = 0x7f800000u;

void main() {
    int n = u_w * u_h;
    int i = flat_invocation();
    if (i >= n) return;
    int base = int(gl_WorkGroupID.z) * n;
    if (u_pass == 0) {
        out_nnf[base + i] = NONE;
        out_depth[base + i] = INF_BITS;
        return;
    }
    if (u_pass == 3) {
        if (out_nnf[base + i] == NONE) out_nnf[base + i] = -1;
        return;
    }
    vec4 q = cand[base + i];
    if (q.w == 0.0 || !(q.z >= 0.0) || !(q.z < uintBitsToFloat(INF_BITS))) return;  // invalid source
    float fx = floor(q.x);
    float fy = floor(q.y);
    if (fx < 0.0 || fy < 0.0 || fx >= float(u_w) || fy >= float(u_h)) return;
    int t = base + int(fy) * u_w + int(fx);
    uint bits = floatBitsToUint(q.z);
    if (u_pass == 1) {
        atomicMin(out_depth[t], bits);
    } else if (out_depth[t] == bits) {
        atomicMin(out_nnf[t], i);
    }
}
