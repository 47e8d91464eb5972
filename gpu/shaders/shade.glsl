#version 430
// Pick and shade (paper §5.3.2-5.3.3, gpu/cpu.py _shade) on the listed (updating) tiles: per output pixel the surface layers in
// the candidate order (the z-test across sorted layers), composited front to back by their texels' sub-pixel
// coverage (alpha, surf[.].w of the second vec4) until one is opaque (what they leave is the environment where
// the root ray escapes, else undefined: the composite is renormalised); each at the sub-pixel
// source r + J^-1 (x - q) (offset clamped to +-1 px, bilinear over the 2x2 texels of the same
// layer that are covered and within ZTOL_D relative depth, weights renormalised); lit: the LDI
// colour plus albedo/pi * sum_l E_l (w_l V'_l - V_l), V'_l through the shadow layer's NNF.
// Output w: 0 undefined, else 1 + coverage (premultiplied rgb): no candidate is the environment
// (w = 1: defined, coverage 0, black) where the root ray escapes, else undefined.
// Double precision like the CPU executor. Defines: N_SURFACE, N_LIGHTS (>= 1 for the arrays),
// N_LIGHTS_USED, LIT, SUBPIXEL, ZTOL_D, INV_PI_D.
#include "common.glsl"
#include "tiles.glsl"
layout(local_size_x = LOCAL) in;

layout(std430, binding = 0) readonly buffer Cand { vec4 cand[]; };   // (F, N)
layout(std430, binding = 1) readonly buffer Jac { vec4 jac[]; };     // (F, N)
layout(std430, binding = 2) readonly buffer Nnf { int nnf[]; };      // (F, N)
layout(std430, binding = 3) readonly buffer Surf { vec4 surf[]; };   // (L, N, 2): (rgb, depth), (albedo, alpha: sub-pixel coverage, 0 empty)
layout(std430, binding = 4) readonly buffer Light { vec4 light[]; }; // (L, N, n_l): (E_l rgb, V_l)
layout(std430, binding = 9) readonly buffer Params {
    double light_w[N_LIGHTS];   // w_l(s)
    int shadow_index[];         // (L, n_l) flow layer of (sorted layer, light), -1 none
};
layout(std430, binding = 6) writeonly buffer OutRgba { vec4 out_rgba[]; };  // (N,): rgb, defined
layout(std430, binding = 7) writeonly buffer OutPick { ivec2 out_pick[]; }; // (N,): surface layer, source
layout(std430, binding = 8) readonly buffer Escapes { int escapes[]; };     // (N,): root ray escapes

double texel_weight(int ty, int tx, double wt, int k, double z0, double tol) {
    if (wt <= 0.0LF || ty < 0 || ty >= u_h || tx < 0 || tx >= u_w) return 0.0LF;
    int t = k * u_w * u_h + ty * u_w + tx;
    if (surf[2 * t + 1].w == 0.0) return 0.0LF;
    if (abs(double(surf[2 * t].w) - z0) > tol) return 0.0LF;
    return wt;
}

// 2x2 fetch at the refined source of r (flow layer f, texels of sorted layer k): top-left texel
// (flat, within layer) and the renormalised weights (00, 01, 10, 11)
int subpixel(int f, int r, dvec2 c, int k, out dvec4 wts) {
    int n = u_w * u_h;
    int ry = r / u_w;
    int rx = r - ry * u_w;
    double ex = 0.0LF, ey = 0.0LF;
#if SUBPIXEL
    dvec4 j = dvec4(jac[f * n + r]);
    precise double det = j.x * j.w - j.y * j.z;
    if (abs(det) > 1e-6LF) {
        vec4 q = cand[f * n + r];
        precise double px = c.x - double(q.x);
        precise double py = c.y - double(q.y);
        precise double ex_ = (j.w * px - j.y * py) / det;
        precise double ey_ = (-j.z * px + j.x * py) / det;
        ex = min(1.0LF, max(-1.0LF, ex_));
        ey = min(1.0LF, max(-1.0LF, ey_));
    }
#endif
    precise double ux = double(rx) + ex;
    precise double uy = double(ry) + ey;
    int x0 = int(floor(ux));
    int y0 = int(floor(uy));
    precise double fx = ux - double(x0);
    precise double fy = uy - double(y0);
    double z0 = double(surf[2 * (k * n + r)].w);
    precise double tol = ZTOL_D * abs(z0);
    precise double a00 = (1.0LF - fy) * (1.0LF - fx);
    precise double a01 = (1.0LF - fy) * fx;
    precise double a10 = fy * (1.0LF - fx);
    precise double a11 = fy * fx;
    double w00 = texel_weight(y0, x0, a00, k, z0, tol);
    double w01 = texel_weight(y0, x0 + 1, a01, k, z0, tol);
    double w10 = texel_weight(y0 + 1, x0, a10, k, z0, tol);
    double w11 = texel_weight(y0 + 1, x0 + 1, a11, k, z0, tol);
    precise double total = w00 + w01 + w10 + w11;
    if (total <= 0.0LF) {
        wts = dvec4(1.0LF, 0.0LF, 0.0LF, 0.0LF);
        return r;
    }
    wts = dvec4(w00 / total, w01 / total, w10 / total, w11 / total);
    return y0 * u_w + x0;
}

int tap(int base, int j) { return base + (j / 2) * u_w + (j % 2); }

// radiance of sorted layer k's source r at pixel i (centre c)
dvec3 shade_layer(int i, int k, int r, dvec2 c) {
    int n = u_w * u_h;
    dvec4 wt;
    int base = subpixel(k, r, c, k, wt);
    int lbase = k * n;
    precise dvec3 col = dvec3(0.0LF);
    for (int j = 0; j < 4; ++j) {
        if (wt[j] != 0.0LF) col += wt[j] * dvec3(surf[2 * (lbase + tap(base, j))].xyz);
    }
#if LIT
    precise dvec3 alb = dvec3(0.0LF);
    for (int j = 0; j < 4; ++j) {
        if (wt[j] != 0.0LF) alb += wt[j] * dvec3(surf[2 * (lbase + tap(base, j)) + 1].xyz);
    }
    for (int li = 0; li < N_LIGHTS_USED; ++li) {
        precise dvec3 e = dvec3(0.0LF);
        precise double v = 0.0LF;
        for (int j = 0; j < 4; ++j) {
            if (wt[j] == 0.0LF) continue;
            dvec4 t = dvec4(light[(lbase + tap(base, j)) * N_LIGHTS_USED + li]);
            e += wt[j] * t.xyz;
            v += wt[j] * t.w;
        }
        precise double vp = v;
        int sf = shadow_index[k * N_LIGHTS_USED + li];
        if (sf >= 0) {
            int r2 = nnf[sf * n + i];
            if (r2 >= 0) {
                dvec4 sw;
                int sb = subpixel(sf, r2, c, k, sw);
                vp = 0.0LF;
                for (int j = 0; j < 4; ++j) {
                    if (sw[j] != 0.0LF) vp += sw[j] * double(light[(lbase + tap(sb, j)) * N_LIGHTS_USED + li].w);
                }
            }
        }
        precise double dv = light_w[li] * vp - v;
        if (dv != 0.0LF) {
            col += alb * INV_PI_D * e * dv;
        }
    }
#endif
    return col;
}

void main() {
    int n = u_w * u_h;
    int x, y;
    if (!tile_pixel(x, y)) return;
    int i = y * u_w + x;
    dvec2 c = dvec2(double(x) + 0.5LF, double(y) + 0.5LF);
    // the candidates in the candidate order (key, then layer), composited front to back with
    // alpha = the source texel's sub-pixel coverage until one is opaque (gpu/cpu.py _composite)
    int first_k = -1;
    int first = -1;
    double prev_key = -INF_D;
    int prev_k = -1;
    precise dvec3 col = dvec3(0.0LF);
    precise double trans = 1.0LF;
    for (int pass = 0; pass < N_SURFACE; ++pass) {
        double best_key = INF_D;
        int best_k = -1;
        int best = -1;
        for (int k = 0; k < N_SURFACE; ++k) {
            int r = nnf[k * n + i];
            if (r < 0) continue;
            vec4 q = cand[k * n + r];
            precise double qz = double(q.z);
            precise double dx = c.x - double(q.x);
            precise double dy = c.y - double(q.y);
            precise double key = qz + KAPPA_D * abs(qz) * sqrt(dx * dx + dy * dy);
            if ((key > prev_key || (key == prev_key && k > prev_k)) && key < best_key) {
                best_key = key;
                best_k = k;
                best = r;
            }
        }
        if (best < 0) break;
        if (first_k < 0) {
            first_k = best_k;
            first = best;
        }
        double alpha = double(surf[2 * (best_k * n + best) + 1].w);
        col += (trans * alpha) * shade_layer(i, best_k, best, c);
        trans *= 1.0LF - alpha;
        if (trans <= 0.0LF) break;
        prev_key = best_key;
        prev_k = best_k;
    }
    if (trans > 0.0LF && first_k >= 0 && escapes[i] == 0) {  // the rest is undefined: renormalise
        col *= 1.0LF / (1.0LF - trans);
        trans = 0.0LF;
    }
    out_pick[i] = ivec2(first_k, first);
    if (first < 0) {
        out_rgba[i] = vec4(0.0, 0.0, 0.0, escapes[i] != 0 ? 1.0 : 0.0);
        return;
    }
    out_rgba[i] = vec4(vec3(col), float(1.0LF + (1.0LF - trans)));
}
