"""What the forward-warping competitors share (paper §6.2, Table 1 "point", "grid", "quad-tree").

Every sample ``s_i`` of the plan is warped straight from the root (no tree, no NNF): the
forward flow ``q = f(0, s_i)(r)`` of every surface flow layer (``surface:k``; shadow and other
layers are ignored) is evaluated per LDI texel r like the GPU request (float32,
``root + sum_k c_k(s_i) weights[..., k, :]`` summed in pilot order), then each competitor
draws the layers into one z-buffer per sample (nearest warped camera depth wins; ties to the
first drawn) and the image is aggregated through the plan's A like the minimal-warp executors
(:mod:`gpu.executor`: undefined pixels left out, alpha = coverage, float64 accumulators).

The competitors warp the *shaded* LDI colour (``ldi.color``): moving shadows are not re-shaded.

Rasterisation (:func:`_raster_leaves`): a *leaf* is a cell of ``size`` x ``size`` root texels
whose four corner texels (texel centres, not pixel corners) are warped; it is drawn as up to
two triangles with a z-buffer at output pixel centres ``(i + 0.5, j + 0.5)`` (inclusive edges
with a tiny tolerance :data:`EDGE_EPS`, either winding). Per triangle the warped depth is
interpolated barycentrically in screen space, and the colour either barycentrically from the
corner texels (grid) or by a bilinear fetch of the layer at the barycentrically interpolated
root position (quad-tree). Output rows are split into bands, one per thread, each band drawing
every leaf clipped to its rows, so z-buffer writes never race and the result is deterministic.

Depth-edge rule of a 1-texel cell (:func:`_cell_triangles`): a triangle is kept only if its
three corner texels are valid, no warped edge is longer than :data:`MAX_EDGE` pixels per root
pixel of that edge (1 for a side, sqrt(2) for the diagonal), and either its corners' warped
depths differ by at most :data:`DEPTH_EDGE` times the nearest of them (relative: one surface)
or no edge grew by more than :data:`EDGE_STRETCH` pixels (a depth edge that the sample does not
pull apart, e.g. a grazing floor, is kept; one that opens a disocclusion is torn). A cell with
one invalid corner keeps the triangle of the other three.

Fill splat (:func:`draw_leaves`, an addition to the published methods, on by default): after a
layer's triangles, each of its valid texels is point-splatted only where the z-buffer holds
nothing, or only a surface more than :data:`DEPTH_EDGE` (relative) behind it. A mesh through
texel centres stops half a pixel short of a silhouette and drops isolated texels, one-texel
features and texels cut off by the rule; the fill splat gives them back without z-fighting the
triangles of their own surface.
"""

from __future__ import annotations

import math
import time

import numba
import numpy as np
from numba import prange

from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import Plan
from gpu import executor as ex
from gpu.cpu import _accumulate, _request_flow
from gpu.jit import njit
from usd_plugin.errors import MinwarpError

#: relative warped-depth spread of a triangle's corners above which it spans a depth edge
DEPTH_EDGE = 0.05
#: a triangle across a depth edge is torn when one of its edges grew by more than this (pixels)
EDGE_STRETCH = 0.5
#: longest warped triangle edge, pixels per root pixel of that edge, before it counts as torn
MAX_EDGE = 4.0
#: inside test of the rasteriser: barycentric weights down to -EDGE_EPS count as inside
EDGE_EPS = 1e-9

#: leaf triangle bits: corners (00, 10, 11), (00, 11, 01), (10, 11, 01), (00, 10, 01) of a cell
TRI_A, TRI_B, TRI_C, TRI_D = 1, 2, 4, 8
#: colour modes of the rasteriser
COLOR_BARYCENTRIC, COLOR_BILINEAR = 0, 1


# --- surface layers ------------------------------------------------------------------------------


class SurfaceLayers:
    """The flow model's ``surface:k`` layers as flat arrays (N = H * W texels, n surface layers).

    ``flow_layer`` / ``ldi_layer`` (n,) int; ``root`` (n, N, 3) float32 (screen x, y pixels,
    camera depth); ``weights`` (n, N, K * 3) float32 pilot offsets; ``valid`` (n, N) bool (flow
    valid, LDI covered, finite root); ``color`` (n, N, 3) float32 shaded LDI colour.
    """

    def __init__(self, ldi: Ldi, flow: FlowModel):
        n_layers, h, w = ldi.depth.shape
        if flow.root.shape[1:3] != (h, w):
            raise MinwarpError(f"flow model is {flow.root.shape[2]}x{flow.root.shape[1]} pixels, the LDI {w}x{h}")
        if len(flow.layer_sources) != flow.n_layers:
            raise MinwarpError(f"flow model has {flow.n_layers} layers but {len(flow.layer_sources)} layer sources")
        pairs = []
        for f, src in enumerate(flow.layer_sources):
            parts = str(src).split(":")
            if parts[0] == "surface":  # shadow / environment layers: not warped by the competitors
                _, k, _ = ex.parse_layer_sources([src], n_layers)[0]
                pairs.append((f, k))
        self.height, self.width = h, w
        n, npx = len(pairs), h * w
        self.flow_layer = np.asarray([p[0] for p in pairs], np.int64)
        self.ldi_layer = np.asarray([p[1] for p in pairs], np.int64)
        fl, kl = self.flow_layer, self.ldi_layer
        self.root = np.ascontiguousarray(flow.root[fl].reshape(n, npx, 3), np.float32)
        self.weights = np.ascontiguousarray(flow.weights[fl].reshape(n, npx, -1), np.float32)
        cov = np.asarray(ldi.coverage)[kl].reshape(n, npx)
        self.valid = np.ascontiguousarray(
            np.asarray(flow.valid)[fl].reshape(n, npx) & cov & np.all(np.isfinite(self.root), axis=-1))
        self.color = np.ascontiguousarray(np.asarray(ldi.color)[kl].reshape(n, npx, 3), np.float32)
        self.root_z = np.ascontiguousarray(self.root[..., 2])

    @property
    def n(self) -> int:
        return int(self.flow_layer.shape[0])


# --- kernels -------------------------------------------------------------------------------------


@njit
def _band(b, n_bands, h):
    return (b * h) // n_bands, ((b + 1) * h) // n_bands


@njit(parallel=True)
def _splat_points(q, color, mask, h, w, n_bands, fill, zbuf, rgb):
    """Point splatting: every texel with ``mask`` goes to the output pixel containing its warped
    position q (N, 3) (the nearest pixel centre); nearest depth wins (strict, first drawn).
    ``fill`` >= 0: write only where the z-buffer is more than ``fill * |z|`` behind (fill splat)."""
    n = q.shape[0]
    for b in prange(n_bands):
        y0, y1 = _band(b, n_bands, h)
        for i in range(n):
            if not mask[i]:
                continue
            fy = math.floor(np.float64(q[i, 1]))
            if fy < y0 or fy >= y1:
                continue
            fx = math.floor(np.float64(q[i, 0]))
            if fx < 0 or fx >= w:
                continue
            z = np.float64(q[i, 2])
            o = int(fy) * w + int(fx)
            if fill >= 0.0:
                if not (zbuf[o] - z > fill * abs(z)):
                    continue
            elif not (z < zbuf[o]):
                continue
            zbuf[o] = z
            rgb[o, 0] = color[i, 0]
            rgb[o, 1] = color[i, 1]
            rgb[o, 2] = color[i, 2]


@njit
def _cell_triangles(q, valid, i00, i10, i01, i11, depth_edge, max_edge):
    """Triangle bits (TRI_*) kept for the 1-texel cell with corner texels i00..i11 (see module)."""
    v00, v10, v01, v11 = valid[i00], valid[i10], valid[i01], valid[i11]
    n_valid = int(v00) + int(v10) + int(v01) + int(v11)
    if n_valid < 3:
        return 0
    if n_valid == 4:
        bits = 0
        if _tri_ok(q, i00, i10, i11, 1.0, 1.0, 1.4142135623730951, depth_edge, max_edge):
            bits |= 1
        if _tri_ok(q, i00, i11, i01, 1.4142135623730951, 1.0, 1.0, depth_edge, max_edge):
            bits |= 2
        return bits
    if not v00:
        return 4 if _tri_ok(q, i10, i11, i01, 1.0, 1.0, 1.4142135623730951, depth_edge, max_edge) else 0
    if not v10:
        return 2 if _tri_ok(q, i00, i11, i01, 1.4142135623730951, 1.0, 1.0, depth_edge, max_edge) else 0
    if not v11:
        return 8 if _tri_ok(q, i00, i10, i01, 1.0, 1.4142135623730951, 1.0, depth_edge, max_edge) else 0
    return 1 if _tri_ok(q, i00, i10, i11, 1.0, 1.0, 1.4142135623730951, depth_edge, max_edge) else 0


@njit(inline="always")
def _edge_len(q, a, b):
    dx = np.float64(q[a, 0]) - np.float64(q[b, 0])
    dy = np.float64(q[a, 1]) - np.float64(q[b, 1])
    return math.sqrt(dx * dx + dy * dy)


@njit
def _tri_ok(q, a, b, c, l_ab, l_bc, l_ca, depth_edge, max_edge):
    """Depth-edge rule of one triangle (texels a, b, c; root edge lengths l_ab, l_bc, l_ca px)."""
    e_ab, e_bc, e_ca = _edge_len(q, a, b), _edge_len(q, b, c), _edge_len(q, c, a)
    if not (e_ab <= max_edge * l_ab and e_bc <= max_edge * l_bc and e_ca <= max_edge * l_ca):
        return False
    za, zb, zc = np.float64(q[a, 2]), np.float64(q[b, 2]), np.float64(q[c, 2])
    if max(za, zb, zc) - min(za, zb, zc) <= depth_edge * min(abs(za), abs(zb), abs(zc)):
        return True
    return max(e_ab - l_ab, e_bc - l_bc, e_ca - l_ca) <= EDGE_STRETCH


@njit
def _bilinear(color, valid, root_z, u, v, z_ref, depth_edge, h, w, fallback):
    """Bilinear fetch of color (N, 3) at root texel coordinates (u, v) (texel index units),
    over valid texels within ``depth_edge`` (relative) of z_ref; ``fallback`` texel if none."""
    u = min(max(u, 0.0), w - 1.0)
    v = min(max(v, 0.0), h - 1.0)
    x0 = int(math.floor(u))
    y0 = int(math.floor(v))
    fx = u - x0
    fy = v - y0
    tol = depth_edge * abs(z_ref)
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    total = 0.0
    for oy in range(2):
        ty = y0 + oy
        wy = fy if oy == 1 else 1.0 - fy
        if wy == 0.0 or ty >= h:
            continue
        for ox in range(2):
            tx = x0 + ox
            wt = wy * (fx if ox == 1 else 1.0 - fx)
            if wt == 0.0 or tx >= w:
                continue
            t = ty * w + tx
            if not valid[t] or abs(np.float64(root_z[t]) - z_ref) > tol:
                continue
            c0 += wt * color[t, 0]
            c1 += wt * color[t, 1]
            c2 += wt * color[t, 2]
            total += wt
    if total <= 0.0:
        return np.float64(color[fallback, 0]), np.float64(color[fallback, 1]), np.float64(color[fallback, 2])
    return c0 / total, c1 / total, c2 / total


@njit
def _triangle(q, color, valid, root_z, a, b, c, w, h, y0, y1, mode, depth_edge, zbuf, rgb):
    """Rasterise triangle (texels a, b, c) into output rows [y0, y1) with the z-test."""
    ax, ay = np.float64(q[a, 0]), np.float64(q[a, 1])
    bx, by = np.float64(q[b, 0]), np.float64(q[b, 1])
    cx, cy = np.float64(q[c, 0]), np.float64(q[c, 1])
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    if not (abs(area) > 1e-12):
        return
    inv = 1.0 / area
    # bounding box of covered pixel centres, clamped in float first (no int overflow far off-screen)
    i0 = int(math.ceil(min(max(min(ax, bx, cx) - 0.5 - 1e-7, -1.0), w + 1.0)))
    i1 = int(math.floor(min(max(max(ax, bx, cx) - 0.5 + 1e-7, -1.0), w + 1.0)))
    j0 = int(math.ceil(min(max(min(ay, by, cy) - 0.5 - 1e-7, -1.0), h + 1.0)))
    j1 = int(math.floor(min(max(max(ay, by, cy) - 0.5 + 1e-7, -1.0), h + 1.0)))
    i0, i1, j0, j1 = max(i0, 0), min(i1, w - 1), max(j0, y0), min(j1, y1 - 1)
    if i0 > i1 or j0 > j1:
        return
    za, zb, zc = np.float64(q[a, 2]), np.float64(q[b, 2]), np.float64(q[c, 2])
    wd = w
    ua, va = np.float64(a % wd), np.float64(a // wd)
    ub, vb = np.float64(b % wd), np.float64(b // wd)
    uc, vc = np.float64(c % wd), np.float64(c // wd)
    rza, rzb, rzc = np.float64(root_z[a]), np.float64(root_z[b]), np.float64(root_z[c])
    for j in range(j0, j1 + 1):
        py = j + 0.5
        for i in range(i0, i1 + 1):
            px = i + 0.5
            w0 = ((cx - bx) * (py - by) - (cy - by) * (px - bx)) * inv
            w1 = ((ax - cx) * (py - cy) - (ay - cy) * (px - cx)) * inv
            w2 = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) * inv
            if w0 < -EDGE_EPS or w1 < -EDGE_EPS or w2 < -EDGE_EPS:
                continue
            z = w0 * za + w1 * zb + w2 * zc
            o = j * w + i
            if not (z < zbuf[o]):
                continue
            zbuf[o] = z
            if mode == 0:
                for ch in range(3):
                    rgb[o, ch] = w0 * color[a, ch] + w1 * color[b, ch] + w2 * color[c, ch]
            else:
                u = w0 * ua + w1 * ub + w2 * uc
                v = w0 * va + w1 * vb + w2 * vc
                nearest = a if (w0 >= w1 and w0 >= w2) else (b if w1 >= w2 else c)
                r0, r1, r2 = _bilinear(color, valid, root_z, u, v, w0 * rza + w1 * rzb + w2 * rzc,
                                       depth_edge, h, w, nearest)
                rgb[o, 0] = r0
                rgb[o, 1] = r1
                rgb[o, 2] = r2


@njit(parallel=True)
def _raster_leaves(q, color, valid, root_z, leaves, counts, cap, h, w, n_bands, mode, depth_edge, zbuf, rgb):
    """Draw leaves (R * cap, 4) int32 rows (x0, y0, size, triangle bits), counts[r] used in
    group r, into zbuf (N,) float64 / rgb (N, 3) float32; one band of output rows per job."""
    n_groups = counts.shape[0]
    for b in prange(n_bands):
        y0, y1 = _band(b, n_bands, h)
        for g in range(n_groups):
            for li in range(g * cap, g * cap + counts[g]):
                bits = leaves[li, 3]
                if bits == 0:
                    continue
                x, y, s = leaves[li, 0], leaves[li, 1], leaves[li, 2]
                i00 = y * w + x
                i10 = i00 + s
                i01 = i00 + s * w
                i11 = i01 + s
                lo = np.inf
                hi = -np.inf
                for t in (i00, i10, i01, i11):
                    if valid[t]:
                        lo = min(lo, np.float64(q[t, 1]))
                        hi = max(hi, np.float64(q[t, 1]))
                if hi < y0 - 0.5 or lo > y1 + 0.5:
                    continue
                if bits & 1:
                    _triangle(q, color, valid, root_z, i00, i10, i11, w, h, y0, y1, mode, depth_edge, zbuf, rgb)
                if bits & 2:
                    _triangle(q, color, valid, root_z, i00, i11, i01, w, h, y0, y1, mode, depth_edge, zbuf, rgb)
                if bits & 4:
                    _triangle(q, color, valid, root_z, i10, i11, i01, w, h, y0, y1, mode, depth_edge, zbuf, rgb)
                if bits & 8:
                    _triangle(q, color, valid, root_z, i00, i10, i01, w, h, y0, y1, mode, depth_edge, zbuf, rgb)


@njit
def _count_triangles(leaves, counts, cap):
    n_tri = 0
    for g in range(counts.shape[0]):
        for li in range(g * cap, g * cap + counts[g]):
            bits = leaves[li, 3]
            n_tri += (bits & 1) + ((bits >> 1) & 1) + ((bits >> 2) & 1) + ((bits >> 3) & 1)
    return n_tri


# --- the shared replay ---------------------------------------------------------------------------


class ForwardWarper:
    """Base of the forward-warping competitors: the :class:`gpu.executor.Executor` protocol.

    Subclasses set ``name`` and implement :meth:`warp_layer`, which draws surface layer j's
    warped texels ``q`` (N, 3) float32 into ``zbuf`` (N,) float64 and ``rgb`` (N, 3) float32.
    ``threads``: numba threads (None: numba's default); ``premultiplied``: RGB times alpha.
    """

    name = "forward"

    def __init__(self, premultiplied: bool = False, threads: int | None = None):
        self.premultiplied = premultiplied
        self.threads = threads

    def warp_layer(self, layers: SurfaceLayers, j: int, q: np.ndarray, zbuf: np.ndarray, rgb: np.ndarray,
                   counters: dict) -> None:
        raise NotImplementedError

    def extra_stats(self, counters: dict, n_steps: int) -> dict:
        return {}

    @property
    def n_bands(self) -> int:
        return max(1, numba.get_num_threads())

    def replay(self, ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0,
               stats: dict | None = None) -> dict[str, np.ndarray]:
        """``{output name: (H, W, 4) float32 RGBA}`` (straight RGB unless premultiplied, alpha =
        coverage) from the first ``ceil(progressive * n_s)`` samples, each warped from the root."""
        if self.threads is not None:
            numba.set_num_threads(int(self.threads))
        t_start = time.perf_counter()
        ex.check_plan(plan, flow)
        layers = SurfaceLayers(ldi, flow)
        n_steps = ex.n_progressive_steps(plan.n_samples, progressive)
        h, w = layers.height, layers.width
        n_px = h * w
        coeffs = flow.basis().coefficients(plan.samples[:n_steps]) if flow.n_pilots else np.zeros((n_steps, 0))
        q = np.empty((layers.n, n_px, 3), np.float32)
        zbuf = np.empty(n_px, np.float64)
        rgb = np.empty((n_px, 3), np.float32)
        n_o = plan.n_outputs
        n_c = 3 if np.ndim(plan.aggregation[2]) == 2 else 1
        acc_rgb = np.zeros((n_o, n_px, 3), np.float64)
        acc_w = np.zeros((n_o, n_px, n_c), np.float64)
        acc_cov = np.zeros((n_o, n_px), np.float64)  # unused: a forward warp cannot tell a hole from the environment
        total = np.zeros((n_o, n_c), np.float64)
        timing = {"request": 0.0, "warp": 0.0, "aggregate": 0.0}
        counters: dict = {}
        for i in range(n_steps):  # order does not matter: no sample depends on another
            t0 = time.perf_counter()
            if i == 0 or layers.weights.shape[-1] == 0:
                q[...] = layers.root
            else:
                _request_flow(layers.root, layers.weights, coeffs[i].astype(np.float32), layers.valid, q)
            t1 = time.perf_counter()
            zbuf.fill(np.inf)
            rgb.fill(0.0)
            for j in range(layers.n):
                self.warp_layer(layers, j, q[j], zbuf, rgb, counters)
            t2 = time.perf_counter()
            outs, vals = ex.aggregation_row(plan, i)
            if outs.size:
                drawn = zbuf < np.inf
                _accumulate(rgb, drawn, drawn, h, w, outs, vals, acc_rgb, acc_w, acc_cov)
                np.add.at(total, outs, vals)
            t3 = time.perf_counter()
            timing["request"] += t1 - t0
            timing["warp"] += t2 - t1
            timing["aggregate"] += t3 - t2
        images = ex.finalize(acc_rgb.reshape(n_o, h, w, 3), acc_w.reshape(n_o, h, w, n_c), total, self.premultiplied)
        if stats is not None:
            stats.update({
                "executor": self.name,
                "steps": n_steps,
                "n_samples": plan.n_samples,
                "flow_layers": layers.n,
                "seconds": time.perf_counter() - t_start,
                "request_ms_per_sample": 1e3 * timing["request"] / n_steps,
                "warp_ms_per_sample": 1e3 * timing["warp"] / n_steps,
                "aggregate_ms_per_sample": 1e3 * timing["aggregate"] / n_steps,
                "ms_per_sample": 1e3 * sum(timing.values()) / n_steps,
            })
            stats.update(self.extra_stats(counters, n_steps))
        return {spec.name: images[o] for o, spec in enumerate(plan.outputs)}


def draw_leaves(layers: SurfaceLayers, j: int, q, leaves, counts, cap, mode: int, depth_edge: float, fill: bool,
                zbuf, rgb, n_bands: int) -> int:
    """Rasterise layer j's leaves, then (``fill``) its fill splat (see the module docstring).
    Returns the number of triangles drawn."""
    h, w = layers.height, layers.width
    if leaves.shape[0]:
        _raster_leaves(q, layers.color[j], layers.valid[j], layers.root_z[j], leaves, counts, cap, h, w,
                       n_bands, mode, depth_edge, zbuf, rgb)
    if fill:
        _splat_points(q, layers.color[j], layers.valid[j], h, w, n_bands, depth_edge, zbuf, rgb)
    return int(_count_triangles(leaves, counts, cap))


__all__ = ["ForwardWarper", "SurfaceLayers", "DEPTH_EDGE", "EDGE_STRETCH", "MAX_EDGE", "draw_leaves"]
