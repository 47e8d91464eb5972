#version 430
// Magnification pass (paper §5.3.1): per source pixel the 2x2 Jacobian of the flow from
// differences of neighbours (central; one-sided across a jump > JUMP_D px or a missing neighbour)
// and m = the half-width of the bounding box of the warped pixel J [-1/2, 1/2]^2, clamped to
// [M_MIN_D, M_MAX_D]; m = 0 where invalid.
// Double precision like the CPU executor (gpu/cpu.py _jacobian).
#include "common.glsl"
#include "dispatch.glsl"
layout(local_size_x = LOCAL) in;

layout(std430, binding = 2) readonly buffer Valid { int valid[]; };  // (F, N)
layout(std430, binding = 3) buffer Cand { vec4 cand[]; };            // (F, N): writes .w only
layout(std430, binding = 5) writeonly buffer Jac { vec4 jac[]; };    // (F, N): (dfx/dx, dfx/dy, dfy/dx, dfy/dy)

uniform int u_w;
uniform int u_h;

dvec2 difference(int base, int i, int i_f, int i_b, bool has_f, bool has_b, dvec2 unit) {
    dvec2 c = dvec2(cand[base + i].xy);
    if (has_f && has_b) {
        precise dvec2 fw = dvec2(cand[base + i_f].xy) - c;
        precise dvec2 bw = c - dvec2(cand[base + i_b].xy);
        if (max(abs(fw.x - bw.x), abs(fw.y - bw.y)) > JUMP_D) {
            precise double nf = fw.x * fw.x + fw.y * fw.y;
            precise double nb = bw.x * bw.x + bw.y * bw.y;
            return (nf <= nb) ? fw : bw;
        }
        precise dvec2 mid = 0.5LF * (fw + bw);
        return mid;
    }
    if (has_f) { precise dvec2 d = dvec2(cand[base + i_f].xy) - c; return d; }
    if (has_b) { precise dvec2 d = c - dvec2(cand[base + i_b].xy); return d; }
    return unit;
}

void main() {
    int n = u_w * u_h;
    int i = flat_invocation();
    int f = int(gl_WorkGroupID.z);
    if (i >= n) return;
    int base = f * n;
    int y = i / u_w;
    int x = i - y * u_w;
    if (valid[base + i] == 0) {
        jac[base + i] = vec4(1.0, 0.0, 0.0, 1.0);
        cand[base + i].w = 0.0;
        return;
    }
    dvec2 ac = difference(base, i, i + 1, i - 1, x + 1 < u_w && valid[base + i + 1] != 0,
                          x > 0 && valid[base + i - 1] != 0, dvec2(1.0LF, 0.0LF));
    dvec2 bd = difference(base, i, i + u_w, i - u_w, y + 1 < u_h && valid[base + i + u_w] != 0,
                          y > 0 && valid[base + i - u_w] != 0, dvec2(0.0LF, 1.0LF));
    double a = ac.x, c = ac.y, b = bd.x, d = bd.y;
    jac[base + i] = vec4(float(a), float(b), float(c), float(d));
    // half-width of the bounding box of the pixel's footprint J [-1/2, 1/2]^2
    precise double m = 0.5LF * max(abs(a) + abs(b), abs(c) + abs(d));
    if (!(m >= M_MIN_D)) m = M_MIN_D;
    if (m > M_MAX_D) m = M_MAX_D;
    cand[base + i].w = float(m);
}
