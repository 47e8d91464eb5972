"""The CPU executor: replays a minimal-warp plan with numba parallel loops (paper §5.3, §5.4).

Per step i >= 1 (sample ``s_i`` from its parent on the traversal stack):

1. **Request** (§5.3.1): the forward flow ``f(0, s_i)`` of every flow layer, float32 like the
   GPU (``root + sum_k c_k(s_i) weights[..., k, :]``, summed in pilot order), then per source
   pixel the 2x2 Jacobian from differences of neighbouring pixels and the magnification m, the
   half-width of the bounding box of the warped pixel ``J [-1/2, 1/2]^2``, clamped to
   [:data:`~gpu.executor.M_MIN`, :data:`~gpu.executor.M_MAX`]. Differences are central; where
   forward and backward differences disagree by more than
   :data:`~gpu.executor.JACOBIAN_JUMP` px (a discontinuity within the layer) the smaller
   one-sided difference is used, and one-sided where a neighbour is missing, so an occlusion
   edge does not inflate m (which would let a foreground grow by m pixels).
2. **Search** (§5.3.2) per flow layer and pixel x from the parent's NNF of the same layer, only
   in tiles whose cluster updates at step i (others copy the parent's NNF; cluster -1 tiles
   therefore keep the root NNF):

   - ``occlusion`` (Alg. 2, the default): the best accepted candidate among the parent's NNF
     entries of ``x + [-p, p]^2`` (occlusion boundaries move at most p pixels), then the
     +-1 refinement around it in the source (against error accumulation). If no entry of the
     p-neighbourhood is accepted (a disocclusion in this layer), the refinement runs around
     every entry of it (an extension of the paper that costs only at those pixels and can only
     return accepted candidates: it recovers a surface the layer's own foreground had wiped
     when that foreground moves back, even without layer sorting).
   - ``direct`` (Alg. 1): the best accepted candidate among the sources ``r0 + [-p, p]^2``,
     r0 the parent's NNF at x.
   - ``splat``: not a minimal warp but the point-splatting competitor in the same executor
     (paper §6.2): every source of the layer is z-splatted to the pixel containing its q, on all
     tiles, the parent unused; the rest of the step is unchanged, so the benchmark compares the
     warp pass alone.

   Acceptance and order are those of :mod:`gpu.executor` (``||x - q||_inf < m(r)``, nearest
   depth wins, then the closest landing); the NNF stays integer.
3. **Pick and shade**: per x the surface layers in the candidate order (the z-test across
   layers), composited front to back by their texels' sub-pixel coverage until one is opaque
   (:func:`_composite`, :mod:`gpu.executor`; the first is the pick), each colour at a sub-pixel source position: with ``q = f(r)`` and the
   Jacobian J at r, the continuous source is ``r + J^-1 (x - q)`` (the local inverse of the
   flow; the offset is clamped to +-1 px and dropped where J is singular) and the fetch is
   bilinear over the 2x2 texels around it, restricted to texels of the same layer that are
   covered and within :data:`~gpu.executor.SUBPIXEL_DEPTH_TOLERANCE` of r's depth (weights
   renormalised). Lit: ``radiance = C + albedo/pi * sum_l E_l (w_l(s_i) V'_l - V_l)`` with C,
   albedo, E_l and V_l fetched at the surface source (this is ``albedo/pi * sum_l E_l w_l V'_l``
   because the LDI colour is ``albedo/pi * sum_l E_l V_l``, and it returns the LDI colour
   bit for bit where nothing changes); ``V'_l`` is fetched the same way through the NNF of the
   shadow layer (sorted layer, l) when it exists and is defined at x, else ``V'_l = V_l``.
   Shading ``albedo`` (or no lights): the LDI colour.
4. **Aggregate** (§5.4) through A, undefined pixels left out, float64 accumulators.

The traversal keeps NNF sets only for samples on the plan's stack with children still to come
(:func:`gpu.executor.traversal`), so memory grows with the stack depth, not with n_s.

:class:`CpuExecutor` runs these steps as one tile-parallel pass per stage over the *active*
tiles only (:mod:`gpu.warp`): a tile whose cluster does not update at step i shares its
parent's result (NNF and shaded image: it shows the image it showed at the parent, paper §5.2)
and costs nothing; the request covers only the (flow layer, tile) pairs that the search and the
shading of the active tiles read, valid pixels only; the search is scattered (linear in p).
The per-pixel kernels below (``_request_flow``, ``_jacobian``, ``_search``, ``_shade``,
``_accumulate``) define the semantics, are shared with the competitors and are the reference
the tile pass is tested against (tests/gpu/test_warp.py).
"""

from __future__ import annotations

import os as _os

#: numba's OpenMP threads wait *passively* (sleep) between parallel regions unless the user chose
#: otherwise. OpenMP's default spins at the barrier: a thread that finished its half of a region
#: busy-waits on the core its sibling needs, and on a machine shared with other processes (2 cores
#: here, a farm node) a step then cost up to twice its single-thread time (garden 512^2, 2 threads:
#: 134 -> 75 ms per sample; mark_requests 6.7 -> 0.2 ms). Set before numba loads libgomp (at the
#: first parallel kernel; every kernel module imports this one first).
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Callable

import numba
import numpy as np
from numba import prange, types
from numba.extending import overload

from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import Plan
from gpu import executor as ex
from gpu.jit import njit
from usd_plugin.errors import MinwarpError

SEARCH_MODES = ex.SEARCH_MODES

#: occupied pixel-layers (:func:`occupied_work`) up to which a replay runs on one thread (threads
#: unset): each kernel of a step is a parallel region, and on 2 shared cores waking the second
#: thread costs more than a small step saves (see :func:`occupied_work` for the measurements)
SMALL_WORK = 1 << 13



def occupied_work(scene: ex.Prepared) -> int:
    """The pixel-layers a replay of ``scene`` works on: the valid pixels of every flow layer.
    A step's cost follows them (empty (layer, tile) pairs are neither requested nor searched),
    not frame pixels x LDI layers x flow layers, which grows with the square of the layers: a
    4-layer Vehicle at 128^2 (8 flow layers, 29,320 valid pixel-layers) counted 524,288 and
    replayed on two threads, slower than on one on a loaded machine."""
    return int(np.count_nonzero(scene.valid))


_INF = np.inf


# --- pilot offsets: float32 or half ----------------------------------------------------------------

#: (65536,) float32 value of every float16 bit pattern (exact: float16 -> float32 loses nothing)
HALF_TO_FLOAT32 = np.arange(1 << 16, dtype=np.uint32).astype(np.uint16).view(np.float16).astype(np.float32)


def offsets_for_kernels(weights: np.ndarray) -> np.ndarray:
    """The pilot offsets ``(..., K, 3)`` (FlowModel.weights: float16 or float32) as the kernels
    read them: float32 as they are, float16 as their uint16 bit patterns (numba has no float16
    on the CPU), decoded exactly by :func:`_offset`. A view, no copy."""
    if weights.dtype == np.float16:
        return weights.view(np.uint16)
    if weights.dtype != np.float32:
        raise TypeError(f"pilot offsets are {weights.dtype}, expected float16 or float32")
    return weights


def _offset(x):
    """One pilot offset as float32: a float32 as it is, a float16 bit pattern (uint16) through
    :data:`HALF_TO_FLOAT32` (the same value NumPy's float16 -> float32 gives, so a half model
    requests the same flow as its float32 copy: the GL runtime uploads that copy)."""


@overload(_offset, inline="always")
def _offset_impl(x):
    if isinstance(x, types.Integer):
        lut = HALF_TO_FLOAT32
        return lambda x: lut[x]
    return lambda x: x


# --- kernels -------------------------------------------------------------------------------------


# Kernels work on flat pixel indices: per-pixel arrays are (layers, H * W, ...) views and an NNF
# entry r = row * W + column indexes them directly (no integer division per candidate).


@njit(parallel=True)
def _request_flow(root, weights, coeff, valid, out):
    """out (F, N, 3) float32 = root + sum_k coeff[k] * weights[..., k, :] (float32, k in order);
    the root where the pixel is not valid (sparse back layers cost little). ``weights`` (F, N,
    3 K): :func:`offsets_for_kernels` of the model's offsets (float32, or half bits)."""
    n_f, n, n_k3 = weights.shape
    n_k = n_k3 // 3
    rows = 64
    n_blocks = -(-n // rows)
    for job in prange(n_f * n_blocks):
        f = job // n_blocks
        i0 = (job % n_blocks) * rows
        i1 = min(n, i0 + rows)
        for i in range(i0, i1):
            if not valid[f, i]:
                out[f, i, 0] = root[f, i, 0]
                out[f, i, 1] = root[f, i, 1]
                out[f, i, 2] = root[f, i, 2]
                continue
            for j in range(3):
                a = root[f, i, j]
                for k in range(n_k):
                    a += coeff[k] * _offset(weights[f, i, 3 * k + j])
                out[f, i, j] = a


@njit
def _difference(flow, f, i, i_f, i_b, has_f, has_b, jump, ux, uy):
    """d f_xy along one axis at flat pixel i: central, or one-sided across a jump or where a
    neighbour (forward i_f, backward i_b) is missing; (ux, uy) for an isolated pixel."""
    cx = np.float64(flow[f, i, 0])
    cy = np.float64(flow[f, i, 1])
    if has_f and has_b:
        fx = np.float64(flow[f, i_f, 0]) - cx
        fy = np.float64(flow[f, i_f, 1]) - cy
        bx = cx - np.float64(flow[f, i_b, 0])
        by = cy - np.float64(flow[f, i_b, 1])
        if max(abs(fx - bx), abs(fy - by)) > jump:
            if fx * fx + fy * fy <= bx * bx + by * by:
                return fx, fy
            return bx, by
        return 0.5 * (fx + bx), 0.5 * (fy + by)
    if has_f:
        return np.float64(flow[f, i_f, 0]) - cx, np.float64(flow[f, i_f, 1]) - cy
    if has_b:
        return cx - np.float64(flow[f, i_b, 0]), cy - np.float64(flow[f, i_b, 1])
    return ux, uy


@njit(parallel=True)
def _jacobian(flow, valid, jac, cand, h, w, jump, m_min, m_max):
    """jac (F, N, 4) float32 = (df_x/dx, df_x/dy, df_y/dx, df_y/dy); cand (F, N, 4) float32 =
    (q_x, q_y, q_z, m): the flow and magnification (the footprint's bounding half-width, see
    :mod:`gpu.executor`) packed for the search, m = 0 where invalid
    (no output pixel accepts it: the validity test is the acceptance test)."""
    n_f = valid.shape[0]
    for fy in prange(n_f * h):
        f = fy // h
        y = fy % h
        for x in range(w):
            i = y * w + x
            if not valid[f, i]:
                jac[f, i, 0] = 1.0
                jac[f, i, 1] = 0.0
                jac[f, i, 2] = 0.0
                jac[f, i, 3] = 1.0
                cand[f, i, 0] = flow[f, i, 0]
                cand[f, i, 1] = flow[f, i, 1]
                cand[f, i, 2] = flow[f, i, 2]
                cand[f, i, 3] = 0.0
                continue
            a, c = _difference(flow, f, i, i + 1, i - 1, x + 1 < w and valid[f, i + 1],
                               x > 0 and valid[f, i - 1], jump, 1.0, 0.0)
            b, d = _difference(flow, f, i, i + w, i - w, y + 1 < h and valid[f, i + w],
                               y > 0 and valid[f, i - w], jump, 0.0, 1.0)
            jac[f, i, 0] = a
            jac[f, i, 1] = b
            jac[f, i, 2] = c
            jac[f, i, 3] = d
            m = 0.5 * max(abs(a) + abs(b), abs(c) + abs(d))  # the footprint's bounding half-width
            if not (m >= m_min):  # also NaN
                m = m_min
            if m > m_max:
                m = m_max
            cand[f, i, 0] = flow[f, i, 0]
            cand[f, i, 1] = flow[f, i, 1]
            cand[f, i, 2] = flow[f, i, 2]
            cand[f, i, 3] = m


@njit
def _evaluate(cand, f, r, cx, cy, kappa):
    """(accepted, key) of source r of layer f for the output pixel centre (cx, cy)."""
    dx = abs(cx - np.float64(cand[f, r, 0]))
    dy = abs(cy - np.float64(cand[f, r, 1]))
    if not (max(dx, dy) < np.float64(cand[f, r, 3])):
        return False, _INF
    qz = np.float64(cand[f, r, 2])
    return True, qz + kappa * abs(qz) * math.sqrt(dx * dx + dy * dy)


@njit
def _refine(cand, f, u, h, w, cx, cy, kappa, best, best_key):
    """The +-1 refinement of Alg. 2 around source u: the best of (best, best_key) and u's 3x3."""
    uy = u // w
    ux = u - uy * w
    for oy in range(-1, 2):
        ry = uy + oy
        if ry < 0 or ry >= h:
            continue
        for ox in range(-1, 2):
            rx = ux + ox
            if rx < 0 or rx >= w:
                continue
            r = ry * w + rx
            ok, key = _evaluate(cand, f, r, cx, cy, kappa)
            if ok and (key < best_key or (key == best_key and r < best)):
                best_key = key
                best = r
    return best, best_key


@njit(parallel=True)
def _search(cand, parent, parent_depth, out, out_depth, active, h, w, tile, radius, mode, kappa):
    """One minimal warp of every flow layer: out / out_depth (F, N) from parent (see module)."""
    n_f = cand.shape[0]
    n_ty, n_tx = active.shape
    n_tiles = n_ty * n_tx
    for job in prange(n_f * n_tiles):
        f = job // n_tiles
        t = job % n_tiles
        ty = t // n_tx
        tx = t % n_tx
        y0 = ty * tile
        x0 = tx * tile
        y1 = min(h, y0 + tile)
        x1 = min(w, x0 + tile)
        if not active[ty, tx]:
            for y in range(y0, y1):
                for x in range(x0, x1):
                    out[f, y * w + x] = parent[f, y * w + x]
                    out_depth[f, y * w + x] = parent_depth[f, y * w + x]
            continue
        for y in range(y0, y1):
            cy = y + 0.5
            for x in range(x0, x1):
                cx = x + 0.5
                best_key = _INF
                best = -1
                if mode == 0:
                    for yy in range(max(0, y - radius), min(h, y + radius + 1)):
                        for xx in range(max(0, x - radius), min(w, x + radius + 1)):
                            r = parent[f, yy * w + xx]
                            if r < 0:
                                continue
                            ok, key = _evaluate(cand, f, r, cx, cy, kappa)
                            if ok and (key < best_key or (key == best_key and r < best)):
                                best_key = key
                                best = r
                    if best >= 0:
                        best, best_key = _refine(cand, f, best, h, w, cx, cy, kappa, best, best_key)
                    else:  # nothing accepted (a disocclusion): refine around every entry
                        for yy in range(max(0, y - radius), min(h, y + radius + 1)):
                            for xx in range(max(0, x - radius), min(w, x + radius + 1)):
                                r = parent[f, yy * w + xx]
                                if r >= 0:
                                    best, best_key = _refine(cand, f, r, h, w, cx, cy, kappa,
                                                             best, best_key)
                else:
                    r0 = parent[f, y * w + x]
                    if r0 >= 0:
                        uy = r0 // w
                        ux = r0 - uy * w
                        for ry in range(max(0, uy - radius), min(h, uy + radius + 1)):
                            for rx in range(max(0, ux - radius), min(w, ux + radius + 1)):
                                r = ry * w + rx
                                ok, key = _evaluate(cand, f, r, cx, cy, kappa)
                                if ok and (key < best_key or (key == best_key and r < best)):
                                    best_key = key
                                    best = r
                i = y * w + x
                out[f, i] = best
                if best >= 0:
                    out_depth[f, i] = cand[f, best, 2]
                else:
                    out_depth[f, i] = np.float32(np.inf)


@njit(parallel=True)
def _splat(cand, out, out_depth, h, w):
    """Point splatting (search mode ``splat``, paper §6.2 "point"): per flow layer every valid
    source goes to the output pixel containing its q, nearest depth wins, ties to the smaller
    source index (sources visited in index order, replaced only by a strictly nearer one): the
    GL runtime's splat.glsl, bit for bit. out (F, N) int32 NNF (-1: nothing landed), out_depth
    (F, N) float32 (inf there)."""
    n_f = cand.shape[0]
    n = h * w
    for f in prange(n_f):
        for i in range(n):
            out[f, i] = -1
            out_depth[f, i] = np.inf
        for r in range(n):
            m = cand[f, r, 3]
            qz = cand[f, r, 2]
            if m == 0.0 or not (qz >= 0.0) or not (qz < np.inf):
                continue
            fx = math.floor(cand[f, r, 0])
            fy = math.floor(cand[f, r, 1])
            if fx < 0.0 or fy < 0.0 or fx >= w or fy >= h:
                continue
            t = int(fy) * w + int(fx)
            if qz < out_depth[f, t]:
                out_depth[f, t] = qz
                out[f, t] = r


@njit(inline="always")
def _texel_weight(ty, tx, wt, depth, coverage, k, z0, tol, h, w):
    if wt <= 0.0 or ty < 0 or ty >= h or tx < 0 or tx >= w or not coverage[k, ty * w + tx]:
        return 0.0
    if abs(np.float64(depth[k, ty * w + tx]) - z0) > tol:
        return 0.0
    return wt


@njit(inline="always")
def _subpixel(flow, jac, f, r, h, w, cx, cy, depth, coverage, k, ztol, subpixel):
    """2x2 bilinear fetch at the refined source of r (flow layer f, texels of LDI layer k):
    (flat index of the top-left texel, w00, w01, w10, w11), renormalised; see the module."""
    ry = r // w
    rx = r - ry * w
    ex_ = 0.0
    ey = 0.0
    if subpixel:
        a = np.float64(jac[f, r, 0])
        b = np.float64(jac[f, r, 1])
        c = np.float64(jac[f, r, 2])
        d = np.float64(jac[f, r, 3])
        det = a * d - b * c
        if abs(det) > 1e-6:
            px = cx - np.float64(flow[f, r, 0])
            py = cy - np.float64(flow[f, r, 1])
            ex_ = min(1.0, max(-1.0, (d * px - b * py) / det))
            ey = min(1.0, max(-1.0, (-c * px + a * py) / det))
    ux = rx + ex_
    uy = ry + ey
    x0 = int(math.floor(ux))
    y0 = int(math.floor(uy))
    fx = ux - x0
    fy = uy - y0
    z0 = np.float64(depth[k, r])
    tol = ztol * abs(z0)
    w00 = _texel_weight(y0, x0, (1.0 - fy) * (1.0 - fx), depth, coverage, k, z0, tol, h, w)
    w01 = _texel_weight(y0, x0 + 1, (1.0 - fy) * fx, depth, coverage, k, z0, tol, h, w)
    w10 = _texel_weight(y0 + 1, x0, fy * (1.0 - fx), depth, coverage, k, z0, tol, h, w)
    w11 = _texel_weight(y0 + 1, x0 + 1, fy * fx, depth, coverage, k, z0, tol, h, w)
    total = w00 + w01 + w10 + w11
    if total <= 0.0:  # r itself (always one of the four texels) had zero weight: take it alone
        return r, 1.0, 0.0, 0.0, 0.0
    return y0 * w + x0, w00 / total, w01 / total, w10 / total, w11 / total


@njit(inline="always")
def _fetch3(arr, k, base, w, w00, w01, w10, w11):
    """Bilinear fetch of arr[k, texel, 0:3] over the 2x2 at flat index base (zero weights skipped)."""
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    if w00 != 0.0:
        c0 += w00 * arr[k, base, 0]
        c1 += w00 * arr[k, base, 1]
        c2 += w00 * arr[k, base, 2]
    if w01 != 0.0:
        c0 += w01 * arr[k, base + 1, 0]
        c1 += w01 * arr[k, base + 1, 1]
        c2 += w01 * arr[k, base + 1, 2]
    if w10 != 0.0:
        c0 += w10 * arr[k, base + w, 0]
        c1 += w10 * arr[k, base + w, 1]
        c2 += w10 * arr[k, base + w, 2]
    if w11 != 0.0:
        c0 += w11 * arr[k, base + w + 1, 0]
        c1 += w11 * arr[k, base + w + 1, 1]
        c2 += w11 * arr[k, base + w + 1, 2]
    return c0, c1, c2


@njit
def _fetch_light(irr, vis, k, li, base, w, w00, w01, w10, w11):
    """Bilinear fetch of light li's irradiance (3) and visibility at the 2x2 at base."""
    e0 = 0.0
    e1 = 0.0
    e2 = 0.0
    v = 0.0
    for j in range(4):
        wt = w00 if j == 0 else (w01 if j == 1 else (w10 if j == 2 else w11))
        if wt == 0.0:
            continue
        t = base + (j // 2) * w + (j % 2)
        e0 += wt * irr[k, t, li, 0]
        e1 += wt * irr[k, t, li, 1]
        e2 += wt * irr[k, t, li, 2]
        v += wt * vis[k, t, li]
    return e0, e1, e2, v


@njit
def _fetch_vis(vis, k, li, base, w, w00, w01, w10, w11):
    v = 0.0
    if w00 != 0.0:
        v += w00 * vis[k, base, li]
    if w01 != 0.0:
        v += w01 * vis[k, base + 1, li]
    if w10 != 0.0:
        v += w10 * vis[k, base + w, li]
    if w11 != 0.0:
        v += w11 * vis[k, base + w + 1, li]
    return v


@njit(inline="always")
def _shade_layer(flow, jac, nnf, ii, i_h, w, k, r, cx, cy, shadow_index, color, albedo, irr, vis, depth, coverage,
                 light_w, lit, subpixel, ztol):
    """Radiance (3 floats) of sorted layer k's source r at the pixel centre (cx, cy); ``nnf[f, ii]``
    is the pixel's NNF entry of flow layer f (a frame or a tile slot), ``i_h`` the image height."""
    h = i_h
    n_l = light_w.shape[0]
    base, w0, w1, w2, w3 = _subpixel(flow, jac, k, r, h, w, cx, cy, depth, coverage, k, ztol, subpixel)
    c0, c1, c2 = _fetch3(color, k, base, w, w0, w1, w2, w3)
    if lit:
        inv_pi = 1.0 / math.pi
        a0, a1, a2 = _fetch3(albedo, k, base, w, w0, w1, w2, w3)
        for li in range(n_l):
            e0, e1, e2, v = _fetch_light(irr, vis, k, li, base, w, w0, w1, w2, w3)
            vp = v
            sf = shadow_index[k, li]
            if sf >= 0:
                r2 = nnf[sf, ii]
                if r2 >= 0:
                    sb, s0, s1, s2, s3 = _subpixel(flow, jac, sf, r2, h, w, cx, cy, depth, coverage,
                                                   k, ztol, subpixel)
                    vp = _fetch_vis(vis, k, li, sb, w, s0, s1, s2, s3)
            dv = light_w[li] * vp - v
            if dv != 0.0:
                c0 += a0 * inv_pi * e0 * dv
                c1 += a1 * inv_pi * e1 * dv
                c2 += a2 * inv_pi * e2 * dv
    return c0, c1, c2


@njit(inline="always")
def _composite(flow, jac, nnf, ii, h, w, n_surface, cx, cy, shadow_index, color, albedo, irr, vis, depth, coverage,
               alpha, light_w, lit, subpixel, kappa, ztol, escape):
    """Pick and shade one pixel (module docstring, step 3): the candidates of the surface layers in
    the candidate order (key, then layer), composited front to back with alpha = the source texel's
    sub-pixel coverage until one is opaque. Returns (first layer, its source (-1, -1: none),
    premultiplied r, g, b, coverage 1 - prod(1 - alpha)). What the candidates leave uncovered is
    the environment where the pixel's root ray ``escape``s; otherwise it is a surface the LDI
    does not hold here (undefined), and the composite is renormalised over the covered part
    (coverage 1), as an undefined sample is left out of the aggregation. With every alpha 1
    this is the front candidate's radiance alone, bit for bit."""
    first_k = -1
    first_r = -1
    prev_key = -_INF
    prev_k = -1
    c0 = 0.0
    c1 = 0.0
    c2 = 0.0
    trans = 1.0
    for _ in range(n_surface):
        best_key = _INF
        best_k = -1
        best = -1
        for k in range(n_surface):
            r = nnf[k, ii]
            if r < 0:
                continue
            qz = np.float64(flow[k, r, 2])
            dx = cx - np.float64(flow[k, r, 0])
            dy = cy - np.float64(flow[k, r, 1])
            key = qz + kappa * abs(qz) * math.sqrt(dx * dx + dy * dy)
            if (key > prev_key or (key == prev_key and k > prev_k)) and key < best_key:
                best_key = key
                best_k = k
                best = r
        if best < 0:
            break
        if first_k < 0:
            first_k = best_k
            first_r = best
        s0, s1, s2 = _shade_layer(flow, jac, nnf, ii, h, w, best_k, best, cx, cy, shadow_index, color, albedo,
                                  irr, vis, depth, coverage, light_w, lit, subpixel, ztol)
        a = trans * np.float64(alpha[best_k, best])
        c0 += a * s0
        c1 += a * s1
        c2 += a * s2
        trans *= 1.0 - np.float64(alpha[best_k, best])
        if trans <= 0.0:
            break
        prev_key = best_key
        prev_k = best_k
    if trans > 0.0 and first_k >= 0 and not escape:
        inv = 1.0 / (1.0 - trans)
        c0 *= inv
        c1 *= inv
        c2 *= inv
        trans = 0.0
    return first_k, first_r, c0, c1, c2, 1.0 - trans


@njit(parallel=True)
def _shade(flow, jac, nnf, h, w, n_surface, shadow_index, color, albedo, irr, vis, depth, coverage, alpha,
           light_w, lit, subpixel, kappa, ztol, escapes, out_rgb, out_defined, out_covered, out_layer, out_src):
    """Per pixel the surface layers in the candidate order, composited by coverage
    (:func:`_composite`): premultiplied radiance and coverage (float32); no candidate: the
    environment (defined, coverage 0, black) where the root ray escapes, else undefined. Texels
    of zero weight are never read (their index may lie outside the image)."""
    for y in prange(h):
        cy = y + 0.5
        for x in range(w):
            cx = x + 0.5
            i = y * w + x
            best_k, best, c0, c1, c2, cov = _composite(flow, jac, nnf, i, h, w, n_surface, cx, cy, shadow_index,
                                                       color, albedo, irr, vis, depth, coverage, alpha, light_w,
                                                       lit, subpixel, kappa, ztol, escapes[i])
            out_layer[i] = best_k
            out_src[i] = best
            out_defined[i] = escapes[i] if best < 0 else True
            out_covered[i] = cov
            out_rgb[i, 0] = c0
            out_rgb[i, 1] = c1
            out_rgb[i, 2] = c2


@njit(parallel=True)
def _accumulate(rgb, defined, covered, h, w, outputs, weights, acc_rgb, acc_w, acc_cov):
    """acc_rgb[o] += a * rgb, acc_w[o] += a and acc_cov[o] += mean(a) * coverage over defined
    pixels (``covered`` (N,) float32 coverage), for every (o, a) of the row."""
    n = outputs.shape[0]
    n_c = weights.shape[1]
    for y in prange(h):
        for j in range(n):
            o = outputs[j]
            a_mean = 0.0
            for c in range(n_c):
                a_mean += weights[j, c]
            a_mean /= n_c
            for i in range(y * w, y * w + w):
                if not defined[i]:
                    continue
                for c in range(3):
                    acc_rgb[o, i, c] += weights[j, c if n_c == 3 else 0] * np.float64(rgb[i, c])
                for c in range(n_c):
                    acc_w[o, i, c] += weights[j, c]
                if covered[i] != 0.0:
                    acc_cov[o, i] += a_mean * np.float64(covered[i])


# --- executor ------------------------------------------------------------------------------------


@dataclass
class SampleState:
    """What one step produced, for tests and tools (arrays are the executor's buffers: copy them
    to keep them past the callback).

    ``nnf`` / ``depth`` (F, H, W) per flow layer (sorted layers, flat source index, -1
    undefined); ``flow`` (F, H, W, 3) and ``magnification`` (F, H, W; 0 where invalid) of the request
    (with ``on_sample`` the executors request the whole frame, so these are complete);
    ``pick_layer`` / ``pick_src`` (H, W): the surface flow layer (= sorted layer) and source
    the pixel shows; ``rgb`` (H, W, 3) float32, ``defined`` (H, W) and ``covered`` (H, W: a
    surface, not the environment); ``active`` the searched tiles; ``scene`` the
    :class:`~gpu.executor.Prepared` layers.
    """

    index: int
    parent: int
    sample: np.ndarray
    nnf: np.ndarray
    depth: np.ndarray
    flow: np.ndarray
    magnification: np.ndarray
    pick_layer: np.ndarray
    pick_src: np.ndarray
    rgb: np.ndarray
    defined: np.ndarray
    active: np.ndarray
    scene: ex.Prepared
    covered: np.ndarray | None = None

    def nnf_yx(self) -> np.ndarray:
        """(F, H, W, 2) int32 (row, column) of every NNF entry, -1 where undefined."""
        w = self.scene.width
        out = np.stack(np.divmod(self.nnf, w), axis=-1).astype(np.int32)
        out[self.nnf < 0] = -1
        return out

    def pick_ldi_layer(self) -> np.ndarray:
        """(H, W) the LDI's own layer number the pixel shows (-1 undefined)."""
        out = np.full(self.pick_layer.shape, -1, np.int64)
        ok = self.pick_layer >= 0
        sy, sx = np.divmod(self.pick_src[ok], self.scene.width)
        out[ok] = self.scene.layer_of[self.pick_layer[ok], sy, sx]
        return out


class CpuExecutor:
    """Replays plans on the CPU (numba). Options:

    ``search``: 'occlusion' (Alg. 2) or 'direct' (Alg. 1); ``sort_layers``: per-pixel layer
    sorting (§5.3.3); ``subpixel``: sub-pixel colour fetch; ``skip_tiles``: use the plan's tile
    clusters (False searches every tile at every step); ``on_sample(state)``: called after each
    step with a :class:`SampleState` (full-frame: the whole flow is then requested at every
    step, for tests and tools); ``on_step(done)``: called after each step with the number of
    steps done, at no cost to the replay (progress); ``threads``: numba threads (None: numba's default, one
    thread for frames up to :data:`SMALL_WORK` pixel-layers);
    ``premultiplied``: premultiply RGB by alpha in the result (default straight RGB);
    ``tolerance``: the stop rule's target on a plan with nested levels (None: the plan's, 0: every
    level; :class:`gpu.executor.StopRule`); ``on_accumulators(acc)``: called once at the end with
    the un-normalised sums (:class:`gpu.executor.Accumulators`) the images are normalised from.
    """

    name = "cpu"

    def __init__(self, search: str = "occlusion", sort_layers: bool = True, subpixel: bool = True,
                 skip_tiles: bool = True, on_sample: Callable[[SampleState], None] | None = None,
                 threads: int | None = None, premultiplied: bool = False, tolerance: float | None = None,
                 on_step: Callable[[int], None] | None = None,
                 on_accumulators: Callable[[ex.Accumulators], None] | None = None):
        if search not in SEARCH_MODES:
            raise ValueError(f"search must be one of {SEARCH_MODES}, got {search!r}")
        self.search = search
        self.sort_layers = sort_layers
        self.subpixel = subpixel
        self.skip_tiles = skip_tiles
        self.on_sample = on_sample
        self.on_step = on_step
        self.threads = threads
        self.premultiplied = premultiplied
        self.tolerance = tolerance
        self.on_accumulators = on_accumulators

    def replay(self, ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0,
               stats: dict | None = None) -> dict[str, np.ndarray]:
        """Replay ``plan`` (see the module docstring and :mod:`gpu.warp` for the pass)."""
        threads_before = numba.get_num_threads()
        try:
            return self._replay(ldi, flow, plan, progressive, stats)
        finally:
            numba.set_num_threads(threads_before)

    def _replay(self, ldi, flow, plan, progressive, stats):
        from gpu import warp

        t_start = time.perf_counter()
        ex.check_plan(plan, flow)
        scene = ex.prepare(ldi, flow, sort=self.sort_layers)
        if self.threads is not None:
            numba.set_num_threads(int(self.threads))
        elif occupied_work(scene) <= SMALL_WORK:
            numba.set_num_threads(1)  # a small frame: waking threads costs more than the work
        n_steps = ex.n_progressive_steps(plan.n_samples, progressive)
        h, w = scene.height, scene.width
        n_f, n_px = scene.n_flow_layers, scene.height * scene.width
        clusters, tile = ex.tile_grid(plan, h, w)
        if not self.skip_tiles:
            clusters = np.zeros_like(clusters)
        n_ty, n_tx = clusters.shape
        radii = ex.step_radii(plan, n_steps)  # per step: its level's p (gpu.executor)
        mode = SEARCH_MODES.index(self.search)
        stop = ex.make_stop_rule(plan, self.tolerance, clusters.shape, tile, h, w, ldi.guard_band)
        ends = ex.level_ends(plan, n_steps) if stop is not None else {}
        every_tile = np.arange(n_ty * n_tx, dtype=np.int32)
        coeffs = flow.basis().coefficients(plan.samples[:n_steps]) if flow.n_pilots else np.zeros((n_steps, 0))
        kappa, ztol = float(ex.DISTANCE_WEIGHT), float(ex.SUBPIXEL_DEPTH_TOLERANCE)
        full_request = self.on_sample is not None or self.search == "splat"  # states show the whole flow

        flat = lambda a: a.reshape((a.shape[0], n_px) + a.shape[3:])  # noqa: E731  (views)
        root_f, valid_f = flat(scene.root), flat(scene.valid)
        weights_f = offsets_for_kernels(scene.weights).reshape(n_f, n_px, -1)
        cand = np.zeros((n_f, n_px, 4), np.float32)  # (q, m): the root flow, m = 0 where invalid
        cand[..., :3] = root_f
        jac = np.zeros((n_f, n_px, 4), np.float32)
        jac[..., 0] = jac[..., 3] = 1.0
        ldi_f = [flat(a) for a in (scene.color, scene.albedo, scene.irradiance, scene.visibility,
                                   scene.depth, scene.coverage, scene.alpha)]
        escapes_f = scene.escapes.reshape(n_px)
        n_o = plan.n_outputs
        n_c = 3 if np.ndim(plan.aggregation[2]) == 2 else 1
        acc = (np.zeros((n_o, n_px, 3)), np.zeros((n_o, n_px, n_c)), np.zeros((n_o, n_px)))
        total = np.zeros((n_o, n_c), np.float64)
        pool = warp.TileStates(n_ty * n_tx, tile, n_f, n_o, n_c, capacity=2 * n_ty * n_tx)
        need = np.full((n_f, n_ty * n_tx), -1, np.int32)
        tile_valid = warp.tile_valid_counts(valid_f, n_ty, n_tx, tile, h, w)
        all_pairs = np.stack(np.nonzero(tile_valid > 0), axis=1).astype(np.int32)  # empty pairs: no request
        all_tiles = np.ones(clusters.shape, np.uint8)
        root_depth = np.where(scene.valid, scene.root[..., 2], np.float32(np.inf)).astype(np.float32)
        states: dict[int, np.ndarray] = {}
        timing = {"request": 0.0, "search": 0.0, "shade": 0.0, "aggregate": 0.0}
        tiles_searched = tiles_total = requested = 0
        peak = 0
        splat_buf = None

        steps_done = 0
        for step in ex.traversal(plan, n_steps):
            i = step.index
            steps_done = i + 1
            t0 = time.perf_counter()
            active = all_tiles if i == 0 or self.search == "splat" else (
                ex.active_tiles(plan, clusters, i) if self.skip_tiles else all_tiles)
            if stop is not None and i > 0:
                active = (active.astype(bool) & ~stop.converged).astype(np.uint8)  # converged tiles stop
            radius = int(radii[i])
            reach = (radius if mode == 1 else 1) + 1  # the flow a search and its shading read: see gpu.warp
            outs, vals = ex.aggregation_row(plan, i)
            row = np.zeros((n_o, n_c))
            for o, a in zip(outs, vals):
                row[o] += a
            if outs.size:
                np.add.at(total, outs, vals)
            parent = states[step.parent] if i > 0 else np.zeros(n_ty * n_tx, np.int32)
            slots, act = pool.new_state(parent, active.reshape(-1), row)
            if i == 0 or full_request:
                pairs = all_pairs
            else:
                warp.mark_requests(act, parent, pool.bbox, n_ty, n_tx, tile, h, w, radius, reach, need, i, tile_valid)
                pairs = np.stack(np.nonzero(need == i), axis=1).astype(np.int32)
            if i > 0:
                warp.request_tiles(pairs, root_f, weights_f, coeffs[i].astype(np.float32), valid_f, cand,
                                   n_tx, tile, h, w)
            warp.jacobian_tiles(pairs, valid_f, cand, jac, n_tx, tile, h, w, ex.JACOBIAN_JUMP, ex.M_MIN, ex.M_MAX)
            requested += pairs.shape[0]
            t1 = time.perf_counter()
            if i == 0:
                warp.root_slots(slots, pool.nnf, pool.depth, pool.nvalid, pool.bbox, valid_f, flat(root_depth),
                                n_tx, tile, h, w)
            elif self.search == "splat":
                if splat_buf is None:
                    splat_buf = (np.empty((n_f, n_px), np.int32), np.empty((n_f, n_px), np.float32))
                _splat(cand, splat_buf[0], splat_buf[1], h, w)
                warp.frame_to_slots(act, slots, *splat_buf, pool.nnf, pool.depth, pool.nvalid, pool.bbox,
                                    n_tx, tile, h, w)
            else:
                warp.search_tiles(act, parent, slots, pool.nnf, pool.depth, pool.nvalid, pool.bbox, cand, n_tx,
                                  tile, h, w, radius, mode, kappa)
            if i > 0:
                tiles_searched += act.size
                tiles_total += active.size
            t2 = time.perf_counter()
            lw = ex.light_weights(ldi, flow.domain, plan.samples[i])[: scene.n_lights]
            warp.shade_tiles(act, slots, pool.nnf, cand, jac, n_tx, tile, h, w, scene.n_layers, scene.shadow_index,
                             *ldi_f, np.ascontiguousarray(lw, np.float64), scene.lit, self.subpixel, kappa, ztol,
                             escapes_f, pool.rgb, pool.flag, pool.pick)
            t3 = time.perf_counter()
            pool.accumulate_now(slots, act, n_tx, h, w, acc)
            if self.on_sample is not None:
                self.on_sample(self._state(step, plan, scene, slots, pool, cand, active))
            if self.on_step is not None:
                self.on_step(steps_done)
            for r in step.release:
                pool.release(states.pop(r), n_tx, h, w, acc)
            if step.keep:
                states[i] = slots
            else:
                pool.release(slots, n_tx, h, w, acc)
            peak = max(peak, len(states))
            all_done = False
            if i in ends:  # a level ended: flush what alive states still owe, estimate, stop tiles
                for alive in states.values():
                    pool.accumulate_now(alive, every_tile, n_tx, h, w, acc)
                all_done = stop.end_level(ends[i], *(a.reshape((n_o, h, w) + a.shape[2:]) for a in acc))
            t4 = time.perf_counter()
            timing["request"] += t1 - t0
            timing["search"] += t2 - t1
            timing["shade"] += t3 - t2
            timing["aggregate"] += t4 - t3
            if all_done:
                break
        t = time.perf_counter()
        for slots in states.values():  # a progressive replay ends with states still on the stack
            pool.release(slots, n_tx, h, w, acc)
        timing["aggregate"] += time.perf_counter() - t

        acc_rgb, acc_w, acc_cov = (a.reshape((n_o, h, w) + a.shape[2:]) for a in acc)
        if stop is not None:
            stop.apply(acc_rgb, acc_w, acc_cov)
        if self.on_accumulators is not None:
            self.on_accumulators(ex.Accumulators(acc_rgb, acc_w, acc_cov, total))
        images = ex.finalize(acc_rgb, acc_w, total, self.premultiplied, acc_cov=acc_cov)
        if stats is not None:
            n_steps = steps_done
            n_warp = max(n_steps - 1, 0)
            stats.update({
                "executor": self.name,
                "steps": n_steps,
                "n_samples": plan.n_samples,
                "flow_layers": n_f,
                "seconds": time.perf_counter() - t_start,
                "request_ms_per_sample": 1e3 * timing["request"] / n_steps,
                "search_ms_per_sample": 1e3 * timing["search"] / max(n_warp, 1),
                "shade_ms_per_sample": 1e3 * timing["shade"] / n_steps,
                "aggregate_ms_per_sample": 1e3 * timing["aggregate"] / n_steps,
                "tiles_searched": tiles_searched,
                "tiles_total": tiles_total,
                "tile_searched_fraction": tiles_searched / tiles_total if tiles_total else 1.0,
                "requested_fraction": requested / (n_steps * n_f * n_ty * n_tx),
                "nnf_sets_peak": peak + 1,
                "tile_slots_peak": pool.peak,
                "state_bytes": pool.nbytes + cand.nbytes + jac.nbytes + need.nbytes,
                "max_stack_depth": plan.max_stack_depth,
                "sorted_layers": scene.sorted,
                "samples_warped": tiles_searched / max(active.size, 1),
                "levels": plan.n_levels,
                **(stop.stats() if stop is not None else {}),
            })
        return {spec.name: images[o] for o, spec in enumerate(plan.outputs)}

    @staticmethod
    def _state(step, plan, scene, slots, pool, cand, active) -> SampleState:
        """The step's :class:`SampleState`, full frame (on_sample only)."""
        from gpu import warp

        h, w, n_f = scene.height, scene.width, scene.n_flow_layers
        nnf, depth = np.empty((n_f, h, w), np.int32), np.empty((n_f, h, w), np.float32)
        rgb = np.empty((h, w, 3), np.float32)
        defined, covered = np.empty((h, w), np.bool_), np.empty((h, w), np.float32)
        pick_layer, pick_src = np.empty((h, w), np.int32), np.empty((h, w), np.int32)
        n = h * w
        warp.slots_to_frame(slots, pool.nnf, pool.depth, pool.rgb, pool.flag, pool.pick, active.shape[1], pool.tile,
                            h, w, nnf.reshape(n_f, n), depth.reshape(n_f, n), rgb.reshape(n, 3), defined.reshape(n),
                            covered.reshape(n), pick_layer.reshape(n), pick_src.reshape(n))
        c = cand.reshape(n_f, h, w, 4)
        return SampleState(step.index, step.parent, plan.samples[step.index], nnf, depth,
                           np.ascontiguousarray(c[..., :3]), np.ascontiguousarray(c[..., 3]), pick_layer, pick_src,
                           rgb, defined, active, scene, covered)


def replay(ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0, stats: dict | None = None,
           **options) -> dict[str, np.ndarray]:
    """Replay ``plan`` on the CPU: ``{output name: (H, W, 4) float32 RGBA}`` (straight RGB, alpha
    = coverage). ``options`` go to :class:`CpuExecutor`."""
    return CpuExecutor(**options).replay(ldi, flow, plan, progressive=progressive, stats=stats)


def path_plan(plan: Plan, index: int) -> Plan:
    """The chain plan of sample ``index``'s root path in ``plan`` (same tiles and update rows;
    aggregation: the last sample alone into every output)."""
    path = [int(index)]
    while plan.parent[path[-1]] >= 0:
        path.append(int(plan.parent[path[-1]]))
    path = np.asarray(path[::-1], np.int64)
    n = len(path)
    rows = np.zeros(n + 1, np.int64)
    rows[-1] = plan.n_outputs
    values = np.ones((plan.n_outputs,) + np.shape(plan.aggregation[2])[1:])
    return dataclasses.replace(
        plan, samples=plan.samples[path], parent=np.arange(-1, n - 1, dtype=np.int32),
        stack_pops=np.zeros(n, np.int32), stack_pushes=(np.arange(n) < n - 1).astype(np.uint8),
        cluster_updates=np.asarray(plan.cluster_updates)[path] if np.ndim(plan.cluster_updates) == 2 else plan.cluster_updates,
        aggregation=(rows, np.arange(plan.n_outputs, dtype=np.int64), values),
        sample_level=None if plan.sample_level is None else np.asarray(plan.sample_level)[path],
    )


def sample_state(ldi: Ldi, flow: FlowModel, plan: Plan, index: int, **options) -> SampleState:
    """The :class:`SampleState` (NNFs, flow, picks, image) of sample ``index`` of ``plan``,
    replaying only its root path; arrays are copies. For tests and executor comparisons."""
    got: list[SampleState] = []

    def keep(st: SampleState) -> None:
        got.append(SampleState(**{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in vars(st).items()}))

    sub = path_plan(plan, index)
    CpuExecutor(on_sample=keep, **options).replay(ldi, flow, sub)
    last = got[-1]
    last.index = int(index)
    last.parent = int(plan.parent[index])
    return last


def warmup() -> None:
    """Compile the kernels (numba compiles on first call): replays :func:`gpu.executor.warmup_case`."""
    CpuExecutor().replay(*ex.warmup_case())


__all__ = ["CpuExecutor", "SampleState", "replay", "sample_state", "path_plan", "warmup", "SEARCH_MODES", "MinwarpError"]
