#version 430
// Occlusion-aware search (paper §5.3.2, Alg. 2; MODE 0) or direct search (Alg. 1; MODE 1) of one
// minimal warp, on the listed (active) tiles of every flow layer; integer NNF per flow layer,
// the order and acceptance of gpu/executor.py (key in double, ties to the smaller source index).
#include "common.glsl"
#include "tiles.glsl"
layout(local_size_x = LOCAL) in;

layout(std430, binding = 0) readonly buffer ParentNnf { int parent_nnf[]; };  // (F, N)
layout(std430, binding = 2) writeonly buffer OutNnf { int out_nnf[]; };
layout(std430, binding = 3) writeonly buffer OutDepth { float out_depth[]; };
layout(std430, binding = 4) readonly buffer Cand { vec4 cand[]; };            // (F, N)

uniform int u_radius;

// Candidates are first screened in float32 with a margin far above float32's rounding (a few
// ulp): only those that may be accepted and may beat the best are evaluated in double, so the
// outcome is the double-precision order of gpu/executor.py, at float cost for most candidates.
const float SCREEN = 1e-5;

void consider(int base, int r, dvec2 c, inout int best, inout double best_key, inout float best_kf) {
    vec4 q = cand[base + r];
    float dxf = abs(float(c.x) - q.x);
    float dyf = abs(float(c.y) - q.y);
    if (max(dxf, dyf) * (1.0 - SCREEN) >= q.w) return;  // surely not accepted
    float az = abs(q.z);
    float kf = q.z + float(KAPPA_D) * az * sqrt(dxf * dxf + dyf * dyf);
    float scale = az + float(KAPPA_D) * az * (dxf + dyf) + 1e-30;
    if (kf - SCREEN * scale > best_kf) return;  // surely worse than the best
    double key;
    if (evaluate_candidate(q, c, key) && (key < best_key || (key == best_key && r < best))) {
        best_key = key;
        best = r;
        best_kf = kf + SCREEN * scale;
    }
}

// the +-1 refinement of Alg. 2 around source u
void refine(int base, int u, dvec2 c, inout int best, inout double best_key, inout float best_kf) {
    int uy = u / u_w;
    int ux = u - uy * u_w;
    for (int oy = -1; oy <= 1; ++oy) {
        int ry = uy + oy;
        if (ry < 0 || ry >= u_h) continue;
        for (int ox = -1; ox <= 1; ++ox) {
            int rx = ux + ox;
            if (rx < 0 || rx >= u_w) continue;
            consider(base, ry * u_w + rx, c, best, best_key, best_kf);
        }
    }
}

void main() {
    int x, y;
    if (!tile_pixel(x, y)) return;
    int base = int(gl_WorkGroupID.z) * u_w * u_h;
    dvec2 c = dvec2(double(x) + 0.5LF, double(y) + 0.5LF);
    int best = -1;
    double best_key = INF_D;
    float best_kf = INF_F;
    int y0 = max(0, y - u_radius), y1 = min(u_h, y + u_radius + 1);
    int x0 = max(0, x - u_radius), x1 = min(u_w, x + u_radius + 1);
#if MODE == 0
    for (int yy = y0; yy < y1; ++yy) {
        for (int xx = x0; xx < x1; ++xx) {
            int r = parent_nnf[base + yy * u_w + xx];
            if (r >= 0) consider(base, r, c, best, best_key, best_kf);
        }
    }
    if (best >= 0) {
        refine(base, best, c, best, best_key, best_kf);
    } else {  // nothing accepted (a disocclusion): refine around every entry
        for (int yy = y0; yy < y1; ++yy) {
            for (int xx = x0; xx < x1; ++xx) {
                int r = parent_nnf[base + yy * u_w + xx];
                if (r >= 0) refine(base, r, c, best, best_key, best_kf);
            }
        }
    }
#else
    int r0 = parent_nnf[base + y * u_w + x];
    if (r0 >= 0) {
        int uy = r0 / u_w;
        int ux = r0 - uy * u_w;
        for (int ry = max(0, uy - u_radius); ry < min(u_h, uy + u_radius + 1); ++ry) {
            for (int rx = max(0, ux - u_radius); rx < min(u_w, ux + u_radius + 1); ++rx) {
                consider(base, ry * u_w + rx, c, best, best_key, best_kf);
            }
        }
    }
#endif
    int i = base + y * u_w + x;
    out_nnf[i] = best;
    out_depth[i] = best >= 0 ? cand[base + best].z : INF_F;
}
