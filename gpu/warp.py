"""The per-sample pass of the CPU executor on the active tiles only (paper §5.2, §5.3, §5.4).

A sample's state is a row of tile *slots*: ``slots (n_tiles,) int32``, each slot one tile's
result (per flow layer the integer NNF and its depth, then the shaded tile: RGB, defined /
covered flags, the picked surface layer and source). A tile that does not update at step i
(its cluster does not, §5.2) shares its parent's slot: nothing is copied, nothing is searched
or shaded there, and it shows the image it showed at the parent. Slots are reference counted
and recycled; aggregation is deferred per slot: a slot collects the sum of the aggregation
rows ``A[i, :]`` of the later samples that show it unchanged (``pend``), and when its last
reference goes, the tile's image is added to the accumulators once with that summed weight (A
is linear, so this is §5.4's sum, grouped); the sample that shades a tile adds it at once, so a
plan without tile skipping accumulates in the samples' order, exactly as before.

Per step, one tile-parallel kernel per stage, each over a compact list:

1. **mark**: from the parent slots around every active tile (a halo of the search radius R)
   the bounding boxes of their sources, grown by the refinement and Jacobian reach, name the
   (flow layer, tile) pairs whose flow the search and the shading will read, if the layer has
   a valid pixel in the tile (an empty pair is never requested: its flow is never read);
2. **request** (§5.3.1): the forward flow of those pairs only, valid pixels only (a layer
   that is empty in a tile costs nothing), then the Jacobian and magnification;
3. **search** (§5.3.2, Alg. 2) per active tile and flow layer, skipped where the layer is empty
   in the tile and its halo. The candidate set is the one of :func:`gpu.cpu._search` (the
   parent's NNF entries of ``x + [-R, R]^2``), but it is *scattered*: every entry r of the
   tile and its halo is evaluated only at the few output pixels whose centre lies within its
   acceptance half-width m of ``q = f(r)`` (and within R of r's pixel), so the work per entry
   is O(m^2) and the work per tile grows with (T + 2R)^2 / T^2 = 1 + 4R/T + ...: linear in p,
   not (2p+1)^2. The +-1 refinement, and the refinement around every entry where nothing is
   accepted (a disocclusion), are the same as :func:`gpu.cpu._search` (the latter also
   scattered; a source of that refinement whose acceptance box holds no pixel without a
   candidate is tested once per tile and skipped). Keys, acceptance and ties (the smaller source) are those of
   :mod:`gpu.executor`, so the NNF equals the gather's bit for bit (and the GL runtime's);
4. **shade** the active tiles (:func:`gpu.cpu._shade`'s per-pixel code) into their new slots;
5. **aggregate** when slots are released (see above).

Arrays: flow / magnification ``cand (F, N, 4) float32`` (q_x, q_y, q_z screen pixels and
camera depth, m pixels; m = 0 where the source is invalid) and ``jac (F, N, 4) float32``
full-frame (N = H * W, flat ``row * W + column``), written only where requested; tile slots
hold ``T * T`` pixels in tile-local order ``(y - y0) * T + (x - x0)``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import prange

from gpu.cpu import _INF, _composite, _difference, _evaluate, _offset
from gpu.jit import njit

#: slot flag bits
DEFINED = 1
COVERED = 2


# --- request ---------------------------------------------------------------------------------


@njit(parallel=True)
def mark_requests(active_list, slots, pool_bbox, n_ty, n_tx, tile, h, w, radius, reach, need, stamp, tile_valid):
    """need[f, t] = stamp for every (flow layer f, tile t) within ``reach`` px of the sources
    (bounding boxes ``pool_bbox (S, F, 4)`` = y0, y1, x0, x1 inclusive) of the parent slots
    within ``radius`` px of an active tile, where the layer has a valid pixel (``tile_valid (F,
    n_tiles)``, :func:`tile_valid_counts`: the request of an empty (layer, tile) pair writes
    nothing, so it is not made)."""
    n_f = need.shape[0]
    for a in prange(active_list.shape[0]):
        t = active_list[a]
        ty = t // n_tx
        tx = t - ty * n_tx
        hy0 = max(0, ty * tile - radius) // tile
        hy1 = min(h - 1, ty * tile + tile - 1 + radius) // tile
        hx0 = max(0, tx * tile - radius) // tile
        hx1 = min(w - 1, tx * tile + tile - 1 + radius) // tile
        for f in range(n_f):
            y0 = h
            y1 = -1
            x0 = w
            x1 = -1
            for uy in range(hy0, hy1 + 1):
                for ux in range(hx0, hx1 + 1):
                    s = slots[uy * n_tx + ux]
                    if pool_bbox[s, f, 0] > pool_bbox[s, f, 1]:
                        continue
                    y0 = min(y0, pool_bbox[s, f, 0])
                    y1 = max(y1, pool_bbox[s, f, 1])
                    x0 = min(x0, pool_bbox[s, f, 2])
                    x1 = max(x1, pool_bbox[s, f, 3])
            if y1 < y0:
                continue
            my0 = max(0, y0 - reach) // tile
            my1 = min(h - 1, y1 + reach) // tile
            mx0 = max(0, x0 - reach) // tile
            mx1 = min(w - 1, x1 + reach) // tile
            for my in range(my0, my1 + 1):
                for mx in range(mx0, mx1 + 1):
                    u = my * n_tx + mx
                    if need[f, u] != stamp and tile_valid[f, u] > 0:
                        need[f, u] = stamp


@njit
def tile_valid_counts(valid, n_ty, n_tx, tile, h, w):
    """(F, n_tiles) int32: the valid pixels of every flow layer in every tile."""
    n_f = valid.shape[0]
    out = np.zeros((n_f, n_ty * n_tx), np.int32)
    for f in range(n_f):
        for y in range(h):
            for x in range(w):
                if valid[f, y * w + x]:
                    out[f, (y // tile) * n_tx + x // tile] += 1
    return out


@njit(parallel=True)
def request_tiles(pairs, root, weights, coeff, valid, cand, n_tx, tile, h, w):
    """cand[f, i, :3] = root + sum_k coeff[k] * weights[..., k, :] (float32, k in order: the
    sum of :func:`gpu.cpu._request_flow`) at the valid pixels of the (f, t) ``pairs (P, 2)``.
    ``weights (F, N, 3 K)``: float32, or float16 bit patterns (:func:`gpu.cpu.offsets_for_kernels`)."""
    n_k = weights.shape[2] // 3
    for job in prange(pairs.shape[0]):
        f = pairs[job, 0]
        t = pairs[job, 1]
        ty = t // n_tx
        tx = t - ty * n_tx
        for y in range(ty * tile, min(h, ty * tile + tile)):
            i = y * w + tx * tile
            i_end = y * w + min(w, tx * tile + tile)
            while i < i_end:
                if not valid[f, i]:
                    i += 1
                    continue
                if i + 1 < i_end and valid[f, i + 1]:  # two pixels side by side: six independent sums
                    a0 = root[f, i, 0]
                    a1 = root[f, i, 1]
                    a2 = root[f, i, 2]
                    b0 = root[f, i + 1, 0]
                    b1 = root[f, i + 1, 1]
                    b2 = root[f, i + 1, 2]
                    for k in range(n_k):  # each sum in pilot order, as _request_flow
                        c = coeff[k]
                        a0 += c * _offset(weights[f, i, 3 * k])
                        a1 += c * _offset(weights[f, i, 3 * k + 1])
                        a2 += c * _offset(weights[f, i, 3 * k + 2])
                        b0 += c * _offset(weights[f, i + 1, 3 * k])
                        b1 += c * _offset(weights[f, i + 1, 3 * k + 1])
                        b2 += c * _offset(weights[f, i + 1, 3 * k + 2])
                    cand[f, i, 0] = a0
                    cand[f, i, 1] = a1
                    cand[f, i, 2] = a2
                    cand[f, i + 1, 0] = b0
                    cand[f, i + 1, 1] = b1
                    cand[f, i + 1, 2] = b2
                    i += 2
                    continue
                a0 = root[f, i, 0]
                a1 = root[f, i, 1]
                a2 = root[f, i, 2]
                for k in range(n_k):
                    c = coeff[k]
                    a0 += c * _offset(weights[f, i, 3 * k])
                    a1 += c * _offset(weights[f, i, 3 * k + 1])
                    a2 += c * _offset(weights[f, i, 3 * k + 2])
                cand[f, i, 0] = a0
                cand[f, i, 1] = a1
                cand[f, i, 2] = a2
                i += 1


@njit(parallel=True)
def jacobian_tiles(pairs, valid, cand, jac, n_tx, tile, h, w, jump, m_min, m_max):
    """Jacobian and magnification (:func:`gpu.cpu._jacobian`, per pixel the same code) at the
    valid pixels of the ``pairs``; cand[..., 3] = m."""
    for job in prange(pairs.shape[0]):
        f = pairs[job, 0]
        t = pairs[job, 1]
        ty = t // n_tx
        tx = t - ty * n_tx
        for y in range(ty * tile, min(h, ty * tile + tile)):
            for x in range(tx * tile, min(w, tx * tile + tile)):
                i = y * w + x
                if not valid[f, i]:
                    continue
                a, c = _difference(cand, f, i, i + 1, i - 1, x + 1 < w and valid[f, i + 1],
                                   x > 0 and valid[f, i - 1], jump, 1.0, 0.0)
                b, d = _difference(cand, f, i, i + w, i - w, y + 1 < h and valid[f, i + w],
                                   y > 0 and valid[f, i - w], jump, 0.0, 1.0)
                jac[f, i, 0] = a
                jac[f, i, 1] = b
                jac[f, i, 2] = c
                jac[f, i, 3] = d
                m = 0.5 * max(abs(a) + abs(b), abs(c) + abs(d))
                if not (m >= m_min):
                    m = m_min
                if m > m_max:
                    m = m_max
                cand[f, i, 3] = m


# --- search ----------------------------------------------------------------------------------


@njit(inline="always")
def _refine3(cand, f, u, h, w, cx, cy, kappa, best, best_key):
    """:func:`gpu.cpu._refine` (the +-1 refinement around source u), inlined; u itself is skipped
    when it is the current best (it cannot beat itself)."""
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
            if r == best:
                continue
            ok, key = _evaluate(cand, f, r, cx, cy, kappa)
            if ok and (key < best_key or (key == best_key and r < best)):
                best_key = key
                best = r
    return best, best_key


@njit(inline="always")
def _refine_all(cand, f, u, h, w, cx, cy, kappa, best, best_key):
    """:func:`gpu.cpu._refine` inlined (every one of the 3 x 3 sources evaluated)."""
    uy = u // w
    ux = u - uy * w
    for ry in range(max(0, uy - 1), min(h, uy + 2)):
        for rx in range(max(0, ux - 1), min(w, ux + 2)):
            r = ry * w + rx
            ok, key = _evaluate(cand, f, r, cx, cy, kappa)
            if ok and (key < best_key or (key == best_key and r < best)):
                best_key = key
                best = r
    return best, best_key


@njit(inline="always")
def _better(ok, key, r, best_key, best):
    return ok and (key < best_key or (key == best_key and r < best))


@njit
def _gather_halo(pool_nnf, slots, f, n_tx, tile, h, w, hy0, hx0, ph, pw, out):
    """out (ph * pw,) int32: the parent NNF of layer f on the window starting at (hy0, hx0)."""
    for sy in range(hy0 // tile, (hy0 + ph - 1) // tile + 1):
        ya = max(hy0, sy * tile)
        yb = min(hy0 + ph, sy * tile + tile)
        for sx in range(hx0 // tile, (hx0 + pw - 1) // tile + 1):
            xa = max(hx0, sx * tile)
            xb = min(hx0 + pw, sx * tile + tile)
            s = slots[sy * n_tx + sx]
            for yy in range(ya, yb):
                src = (yy - sy * tile) * tile - sx * tile
                dst = (yy - hy0) * pw - hx0
                for xx in range(xa, xb):
                    out[dst + xx] = pool_nnf[s, f, src + xx]


@njit(inline="always")
def _scatter(cand, f, r, py, px, hy0, hx0, y0, y1, x0, x1, radius, kappa, key_buf, best_buf, tile, only_empty,
             first_best):
    """Evaluate source r (an entry at window pixel (hy0 + py, hx0 + px)) at every output pixel of
    the tile [y0, y1) x [x0, x1) within its acceptance half-width and within ``radius`` of the
    entry; keep the best in key_buf / best_buf (tile-local). ``only_empty``: only at pixels
    where ``first_best`` is -1."""
    qx = np.float64(cand[f, r, 0])
    qy = np.float64(cand[f, r, 1])
    m = np.float64(cand[f, r, 3])
    if not (m > 0.0) or not (abs(qx) < 1e30) or not (abs(qy) < 1e30):
        return
    ey = hy0 + py
    ex = hx0 + px
    # accepted: |x + 0.5 - q_x| < m, i.e. q_x - m - 0.5 < x < q_x + m - 0.5 (exact in float64 for
    # float32 q and m); _evaluate decides, the range only has to contain every accepted pixel
    ya = max(max(y0, ey - radius), int(math.floor(qy - m - 0.5)) + 1)
    yb = min(min(y1 - 1, ey + radius), int(math.ceil(qy + m - 0.5)) - 1)
    xa = max(max(x0, ex - radius), int(math.floor(qx - m - 0.5)) + 1)
    xb = min(min(x1 - 1, ex + radius), int(math.ceil(qx + m - 0.5)) - 1)
    for y in range(ya, yb + 1):
        cy = y + 0.5
        for x in range(xa, xb + 1):
            j = (y - y0) * tile + (x - x0)
            if only_empty and first_best[j] >= 0:
                continue
            ok, key = _evaluate(cand, f, r, x + 0.5, cy, kappa)
            if _better(ok, key, r, key_buf[j], best_buf[j]):
                key_buf[j] = key
                best_buf[j] = r


@njit(parallel=True)
def search_tiles(active_list, slots, new_slots, pool_nnf, pool_depth, pool_nvalid, pool_bbox, cand, n_tx, tile,
                 h, w, radius, mode, kappa):
    """One minimal warp (occlusion-aware: mode 0, direct: mode 1) of every flow layer on the
    active tiles, from the parent ``slots`` into ``new_slots`` (see the module docstring).
    Writes the slot's NNF, depth, valid count and source bounding box."""
    n_f = cand.shape[0]
    tt = tile * tile
    for a in prange(active_list.shape[0]):
        t = active_list[a]
        ty = t // n_tx
        tx = t - ty * n_tx
        y0 = ty * tile
        x0 = tx * tile
        y1 = min(h, y0 + tile)
        x1 = min(w, x0 + tile)
        s_new = new_slots[t]
        hy0 = max(0, y0 - radius)
        hx0 = max(0, x0 - radius)
        ph = min(h, y1 + radius) - hy0
        pw = min(w, x1 + radius) - hx0
        halo = np.empty(ph * pw, np.int32)
        key1 = np.empty(tt, np.float64)
        best1 = np.empty(tt, np.int32)
        key2 = np.empty(tt, np.float64)
        best2 = np.empty(tt, np.int32)
        uy0 = hy0 // tile
        uy1 = (hy0 + ph - 1) // tile
        ux0 = hx0 // tile
        ux1 = (hx0 + pw - 1) // tile
        for f in range(n_f):
            any_valid = False
            for uy in range(uy0, uy1 + 1):
                for ux in range(ux0, ux1 + 1):
                    if pool_nvalid[slots[uy * n_tx + ux], f] > 0:
                        any_valid = True
            if not any_valid:  # the layer is empty in the tile and its halo: nothing to search
                for j in range(tt):
                    pool_nnf[s_new, f, j] = -1
                    pool_depth[s_new, f, j] = np.float32(np.inf)
                pool_nvalid[s_new, f] = 0
                pool_bbox[s_new, f, 0] = h
                pool_bbox[s_new, f, 1] = -1
                pool_bbox[s_new, f, 2] = w
                pool_bbox[s_new, f, 3] = -1
                continue
            for j in range(tt):
                key1[j] = _INF
                best1[j] = -1
            if any_valid:
                _gather_halo(pool_nnf, slots, f, n_tx, tile, h, w, hy0, hx0, ph, pw, halo)
                if mode == 0:
                    _occlusion_tile(cand, f, halo, ph, pw, hy0, hx0, y0, y1, x0, x1, h, w, radius, kappa, tile,
                                    key1, best1, key2, best2)
                else:
                    _direct_tile(cand, f, halo, pw, hy0, hx0, y0, y1, x0, x1, h, w, radius, kappa, tile, key1, best1)
            nv = 0
            by0 = h
            by1 = -1
            bx0 = w
            bx1 = -1
            for y in range(y0, y1):
                for x in range(x0, x1):
                    j = (y - y0) * tile + (x - x0)
                    r = best1[j]
                    pool_nnf[s_new, f, j] = r
                    if r >= 0:
                        pool_depth[s_new, f, j] = cand[f, r, 2]
                        nv += 1
                        ry = r // w
                        rx = r - ry * w
                        by0 = min(by0, ry)
                        by1 = max(by1, ry)
                        bx0 = min(bx0, rx)
                        bx1 = max(bx1, rx)
                    else:
                        pool_depth[s_new, f, j] = np.float32(np.inf)
            pool_nvalid[s_new, f] = nv
            pool_bbox[s_new, f, 0] = by0
            pool_bbox[s_new, f, 1] = by1
            pool_bbox[s_new, f, 2] = bx0
            pool_bbox[s_new, f, 3] = bx1


@njit
def _occlusion_tile(cand, f, halo, ph, pw, hy0, hx0, y0, y1, x0, x1, h, w, radius, kappa, tile, key1, best1,
                    key2, best2):
    """Alg. 2 on one tile and layer, scattered (module docstring): key1 / best1 get the result."""
    for py in range(ph):
        for px in range(pw):
            r = halo[py * pw + px]
            if r >= 0:
                _scatter(cand, f, r, py, px, hy0, hx0, y0, y1, x0, x1, radius, kappa, key1, best1, tile, False, best1)
    n_empty = 0
    for y in range(y0, y1):
        cy = y + 0.5
        for x in range(x0, x1):
            j = (y - y0) * tile + (x - x0)
            if best1[j] >= 0:
                best1[j], key1[j] = _refine3(cand, f, best1[j], h, w, x + 0.5, cy, kappa, best1[j], key1[j])
            else:
                n_empty += 1
    if n_empty == 0:
        return
    # empty[(y - y0 + 1) * (tile + 1) + x - x0 + 1]: pixels without a candidate above and left
    # (a summed-area table), so an entry is refined around only if its window holds such a pixel
    tw = tile + 1
    empty = np.zeros(tw * tw, np.int32)
    for y in range(y0, y1):
        for x in range(x0, x1):
            j = (y - y0) * tile + (x - x0)
            e = (y - y0 + 1) * tw + (x - x0 + 1)
            empty[e] = empty[e - 1] + empty[e - tw] - empty[e - tw - 1] + (1 if best1[j] < 0 else 0)
    if radius == 1:
        _disocclusion_gather(cand, f, halo, ph, pw, hy0, hx0, y0, y1, x0, x1, h, w, radius, kappa, tile, key1,
                             best1, empty)
        return
    for j in range(key2.shape[0]):
        key2[j] = _INF
        best2[j] = -1
    # per source of the refinement, once: can it reach a pixel without a candidate at all (its
    # acceptance box in the tile holds one)? A source that cannot is skipped for every entry it
    # neighbours (up to 9): its scatter would change nothing. live: 0 unknown, 1 no, 2 yes, over
    # the bounding box of the window's sources +-1 (no table where that box is large)
    sy0 = h
    sy1 = -1
    sx0 = w
    sx1 = -1
    for e in range(ph * pw):
        r = halo[e]
        if r >= 0:
            ry = r // w
            rx = r - ry * w
            sy0 = min(sy0, ry)
            sy1 = max(sy1, ry)
            sx0 = min(sx0, rx)
            sx1 = max(sx1, rx)
    sy0 = max(0, sy0 - 1)
    sy1 = min(h - 1, sy1 + 1)
    sx0 = max(0, sx0 - 1)
    sx1 = min(w - 1, sx1 + 1)
    sw = sx1 - sx0 + 1
    n_src = (sy1 - sy0 + 1) * sw
    use_live = n_src <= 16 * ph * pw
    live = np.zeros(n_src if use_live else 1, np.uint8)
    for py in range(ph):
        for px in range(pw):
            r = halo[py * pw + px]
            if r < 0:
                continue
            wy0 = max(y0, hy0 + py - radius) - y0
            wy1 = min(y1 - 1, hy0 + py + radius) - y0 + 1
            wx0 = max(x0, hx0 + px - radius) - x0
            wx1 = min(x1 - 1, hx0 + px + radius) - x0 + 1
            if wy1 <= wy0 or wx1 <= wx0:
                continue
            if empty[wy1 * tw + wx1] - empty[wy0 * tw + wx1] - empty[wy1 * tw + wx0] + empty[wy0 * tw + wx0] == 0:
                continue
            uy = r // w
            ux = r - uy * w
            for oy in range(-1, 2):
                ry = uy + oy
                if ry < 0 or ry >= h:
                    continue
                for ox in range(-1, 2):
                    rx = ux + ox
                    if rx < 0 or rx >= w:
                        continue
                    if use_live:
                        c = (ry - sy0) * sw + rx - sx0
                        if live[c] == 0:
                            live[c] = 2 if _reaches_empty(cand, f, ry * w + rx, y0, y1, x0, x1, empty, tw) else 1
                        if live[c] == 1:
                            continue
                    _scatter(cand, f, ry * w + rx, py, px, hy0, hx0, y0, y1, x0, x1, radius, kappa, key2, best2,
                             tile, True, best1)
    for y in range(y0, y1):
        for x in range(x0, x1):
            j = (y - y0) * tile + (x - x0)
            if best1[j] < 0:
                best1[j] = best2[j]
                key1[j] = key2[j]


@njit(inline="always")
def _reaches_empty(cand, f, q, y0, y1, x0, x1, empty, tw):
    """Whether source q's acceptance box (the pixel range :func:`_scatter` visits, before the
    entry's window narrows it) holds a tile pixel without a candidate (``empty``: the summed-area
    table of :func:`_occlusion_tile`)."""
    qx = np.float64(cand[f, q, 0])
    qy = np.float64(cand[f, q, 1])
    m = np.float64(cand[f, q, 3])
    if not (m > 0.0) or not (abs(qx) < 1e30) or not (abs(qy) < 1e30):
        return False
    ya = max(y0, int(math.floor(qy - m - 0.5)) + 1) - y0
    yb = min(y1 - 1, int(math.ceil(qy + m - 0.5)) - 1) - y0 + 1
    xa = max(x0, int(math.floor(qx - m - 0.5)) + 1) - x0
    xb = min(x1 - 1, int(math.ceil(qx + m - 0.5)) - 1) - x0 + 1
    if yb <= ya or xb <= xa:
        return False
    return empty[yb * tw + xb] - empty[ya * tw + xb] - empty[yb * tw + xa] + empty[ya * tw + xa] > 0


@njit
def _disocclusion_gather(cand, f, halo, ph, pw, hy0, hx0, y0, y1, x0, x1, h, w, radius, kappa, tile, key1, best1,
                         empty):
    """The refinement around every entry of the window at the pixels where nothing was accepted,
    gathered per pixel (cheapest at R = 1: 9 entries). Per entry near such a pixel the bounding
    box of the pixels that any of its 3 x 3 sources can be accepted at is computed once, so an
    entry is refined around only at pixels inside it (the result is that of the plain gather)."""
    tw = tile + 1
    box = np.empty((ph * pw, 4), np.int32)  # y0, y1, x0, x1 inclusive; y0 > y1: none
    uy0 = y1  # the union of the boxes: no pixel outside it can get a candidate
    uy1 = y0 - 1
    ux0 = x1
    ux1 = x0 - 1
    for py in range(ph):
        for px in range(pw):
            e = py * pw + px
            box[e, 0] = 1
            box[e, 1] = 0
            r = halo[e]
            if r < 0:
                continue
            wy0 = max(y0, hy0 + py - radius) - y0
            wy1 = min(y1 - 1, hy0 + py + radius) - y0 + 1
            wx0 = max(x0, hx0 + px - radius) - x0
            wx1 = min(x1 - 1, hx0 + px + radius) - x0 + 1
            if wy1 <= wy0 or wx1 <= wx0:
                continue
            if empty[wy1 * tw + wx1] - empty[wy0 * tw + wx1] - empty[wy1 * tw + wx0] + empty[wy0 * tw + wx0] == 0:
                continue
            uy = r // w
            ux = r - uy * w
            by0 = h
            by1 = -1
            bx0 = w
            bx1 = -1
            for ry in range(max(0, uy - 1), min(h, uy + 2)):
                for rx in range(max(0, ux - 1), min(w, ux + 2)):
                    q = ry * w + rx
                    m = np.float64(cand[f, q, 3])
                    qx = np.float64(cand[f, q, 0])
                    qy = np.float64(cand[f, q, 1])
                    if not (m > 0.0) or not (abs(qx) < 1e30) or not (abs(qy) < 1e30):
                        continue
                    by0 = min(by0, int(math.floor(qy - m - 0.5)) + 1)
                    by1 = max(by1, int(math.ceil(qy + m - 0.5)) - 1)
                    bx0 = min(bx0, int(math.floor(qx - m - 0.5)) + 1)
                    bx1 = max(bx1, int(math.ceil(qx + m - 0.5)) - 1)
            box[e, 0] = by0
            box[e, 1] = by1
            box[e, 2] = bx0
            box[e, 3] = bx1
            if by0 <= by1 and bx0 <= bx1:
                uy0 = min(uy0, by0)
                uy1 = max(uy1, by1)
                ux0 = min(ux0, bx0)
                ux1 = max(ux1, bx1)
    for y in range(max(y0, uy0), min(y1, uy1 + 1)):
        cy = y + 0.5
        for x in range(max(x0, ux0), min(x1, ux1 + 1)):
            j = (y - y0) * tile + (x - x0)
            if best1[j] >= 0:
                continue
            best = -1
            best_key = _INF
            for yy in range(max(0, y - radius), min(h, y + radius + 1)):
                for xx in range(max(0, x - radius), min(w, x + radius + 1)):
                    e = (yy - hy0) * pw + xx - hx0
                    r = halo[e]
                    if r >= 0 and box[e, 0] <= y <= box[e, 1] and box[e, 2] <= x <= box[e, 3]:
                        best, best_key = _refine_all(cand, f, r, h, w, x + 0.5, cy, kappa, best, best_key)
            best1[j] = best
            key1[j] = best_key


@njit
def _direct_tile(cand, f, halo, pw, hy0, hx0, y0, y1, x0, x1, h, w, radius, kappa, tile, key1, best1):
    """Alg. 1 on one tile and layer (a gather around the parent's entry r0 at x, as
    :func:`gpu.cpu._search` mode 1)."""
    for y in range(y0, y1):
        cy = y + 0.5
        for x in range(x0, x1):
            j = (y - y0) * tile + (x - x0)
            r0 = halo[(y - hy0) * pw + (x - hx0)]
            if r0 < 0:
                continue
            uy = r0 // w
            ux = r0 - uy * w
            best = -1
            best_key = _INF
            for ry in range(max(0, uy - radius), min(h, uy + radius + 1)):
                for rx in range(max(0, ux - radius), min(w, ux + radius + 1)):
                    r = ry * w + rx
                    ok, key = _evaluate(cand, f, r, x + 0.5, cy, kappa)
                    if _better(ok, key, r, best_key, best):
                        best_key = key
                        best = r
            best1[j] = best
            key1[j] = best_key


@njit(parallel=True)
def root_slots(slots, pool_nnf, pool_depth, pool_nvalid, pool_bbox, valid, root_depth, n_tx, tile, h, w):
    """The root state: the identity NNF on valid pixels, depth the root depth."""
    n_f = valid.shape[0]
    for t in prange(slots.shape[0]):
        s = slots[t]
        ty = t // n_tx
        tx = t - ty * n_tx
        for f in range(n_f):
            nv = 0
            by0 = h
            by1 = -1
            bx0 = w
            bx1 = -1
            for j in range(tile * tile):
                pool_nnf[s, f, j] = -1
                pool_depth[s, f, j] = np.float32(np.inf)
            for y in range(ty * tile, min(h, ty * tile + tile)):
                for x in range(tx * tile, min(w, tx * tile + tile)):
                    i = y * w + x
                    if not valid[f, i]:
                        continue
                    j = (y - ty * tile) * tile + x - tx * tile
                    pool_nnf[s, f, j] = i
                    pool_depth[s, f, j] = root_depth[f, i]
                    nv += 1
                    by0 = min(by0, y)
                    by1 = max(by1, y)
                    bx0 = min(bx0, x)
                    bx1 = max(bx1, x)
            pool_nvalid[s, f] = nv
            pool_bbox[s, f, 0] = by0
            pool_bbox[s, f, 1] = by1
            pool_bbox[s, f, 2] = bx0
            pool_bbox[s, f, 3] = bx1


@njit(parallel=True)
def frame_to_slots(active_list, new_slots, nnf, depth, pool_nnf, pool_depth, pool_nvalid, pool_bbox, n_tx, tile,
                   h, w):
    """Full-frame NNF (F, N) and depth into the slots of the listed tiles (the splat mode)."""
    n_f = nnf.shape[0]
    for a in prange(active_list.shape[0]):
        t = active_list[a]
        s = new_slots[t]
        ty = t // n_tx
        tx = t - ty * n_tx
        for f in range(n_f):
            nv = 0
            by0 = h
            by1 = -1
            bx0 = w
            bx1 = -1
            for y in range(ty * tile, min(h, ty * tile + tile)):
                for x in range(tx * tile, min(w, tx * tile + tile)):
                    i = y * w + x
                    j = (y - ty * tile) * tile + x - tx * tile
                    r = nnf[f, i]
                    pool_nnf[s, f, j] = r
                    pool_depth[s, f, j] = depth[f, i]
                    if r >= 0:
                        nv += 1
                        ry = r // w
                        rx = r - ry * w
                        by0 = min(by0, ry)
                        by1 = max(by1, ry)
                        bx0 = min(bx0, rx)
                        bx1 = max(bx1, rx)
            pool_nvalid[s, f] = nv
            pool_bbox[s, f, 0] = by0
            pool_bbox[s, f, 1] = by1
            pool_bbox[s, f, 2] = bx0
            pool_bbox[s, f, 3] = bx1


# --- shade and aggregate ---------------------------------------------------------------------


@njit(parallel=True)
def shade_tiles(active_list, new_slots, pool_nnf, cand, jac, n_tx, tile, h, w, n_surface, shadow_index, color,
                albedo, irr, vis, depth, coverage, alpha, light_w, lit, subpixel, kappa, ztol, escapes, pool_rgb,
                pool_flag, pool_pick):
    """Pick and shade (:func:`gpu.cpu._shade`, per pixel the same code) on the active tiles,
    into their slots: rgba (S, T*T, 4) float32 (premultiplied rgb, coverage), flag (S, T*T)
    uint8 (DEFINED | COVERED), pick (S, T*T, 2) int32 (surface flow layer, source)."""
    for a in prange(active_list.shape[0]):
        t = active_list[a]
        s = new_slots[t]
        ty = t // n_tx
        tx = t - ty * n_tx
        nnf_s = pool_nnf[s]
        for y in range(ty * tile, min(h, ty * tile + tile)):
            cy = y + 0.5
            for x in range(tx * tile, min(w, tx * tile + tile)):
                cx = x + 0.5
                i = y * w + x
                j = (y - ty * tile) * tile + x - tx * tile
                best_k, best, c0, c1, c2, cov = _composite(cand, jac, nnf_s, j, h, w, n_surface, cx, cy,
                                                           shadow_index, color, albedo, irr, vis, depth, coverage,
                                                           alpha, light_w, lit, subpixel, kappa, ztol, escapes[i])
                pool_pick[s, j, 0] = best_k
                pool_pick[s, j, 1] = best
                if best < 0:
                    pool_flag[s, j] = DEFINED if escapes[i] else 0
                else:
                    pool_flag[s, j] = DEFINED | COVERED
                pool_rgb[s, j, 0] = c0
                pool_rgb[s, j, 1] = c1
                pool_rgb[s, j, 2] = c2
                pool_rgb[s, j, 3] = cov


@njit(parallel=True)
def flush_slots(flush, pool_tile, pool_pend, pool_rgb, pool_flag, n_tx, tile, h, w, acc_rgb, acc_w, acc_cov):
    """Add every listed slot's tile image with its summed aggregation weights ``pool_pend (S,
    n_o, C)`` to the accumulators (n_o, N, ...) float64, as :func:`gpu.cpu._accumulate` adds one
    sample. The listed slots must lie on distinct tiles (no two threads write one pixel)."""
    n_o = pool_pend.shape[1]
    n_c = pool_pend.shape[2]
    for a in prange(flush.shape[0]):
        s = flush[a]
        t = pool_tile[s]
        ty = t // n_tx
        tx = t - ty * n_tx
        for o in range(n_o):
            a_mean = 0.0
            nonzero = False
            for c in range(n_c):
                a_mean += pool_pend[s, o, c]
                if pool_pend[s, o, c] != 0.0:
                    nonzero = True
            if not nonzero:
                continue
            a_mean /= n_c
            for y in range(ty * tile, min(h, ty * tile + tile)):
                for x in range(tx * tile, min(w, tx * tile + tile)):
                    i = y * w + x
                    j = (y - ty * tile) * tile + x - tx * tile
                    fl = pool_flag[s, j]
                    if not (fl & DEFINED):
                        continue
                    for c in range(3):
                        acc_rgb[o, i, c] += pool_pend[s, o, c if n_c == 3 else 0] * np.float64(pool_rgb[s, j, c])
                    for c in range(n_c):
                        acc_w[o, i, c] += pool_pend[s, o, c]
                    if fl & COVERED:
                        acc_cov[o, i] += a_mean * np.float64(pool_rgb[s, j, 3])


@njit
def release_state(slots, refcount, free, n_free):
    """Drop one reference of every slot of a state; returns (slots whose count reached 0, the
    new free count). The caller flushes them, then they may be reused (pushed on ``free``)."""
    out = np.empty(slots.shape[0], np.int32)
    n = 0
    for t in range(slots.shape[0]):
        s = slots[t]
        refcount[s] -= 1
        if refcount[s] == 0:
            out[n] = s
            n += 1
            free[n_free] = s
            n_free += 1
    return out[:n], n_free


@njit
def step_slots(parent, active, refcount, free, n_free, pool_tile, pool_pend, row):
    """The slots of a new state: a fresh slot (count 1, pend = row) for every active tile, the
    parent's (count + 1, pend += row) elsewhere. ``active (n_tiles,) uint8``, ``row (n_o, C)``
    float64 the sample's aggregation row. Returns (slots, list of active tiles, free count);
    the caller made sure ``n_free`` covers the active tiles."""
    n_t = parent.shape[0]
    slots = np.empty(n_t, np.int32)
    act = np.empty(n_t, np.int32)
    n_a = 0
    for t in range(n_t):
        if active[t]:
            n_free -= 1
            s = free[n_free]
            refcount[s] = 1
            pool_tile[s] = t
            pool_pend[s] = row
            act[n_a] = t
            n_a += 1
        else:
            s = parent[t]
            refcount[s] += 1
            pool_pend[s] += row
        slots[t] = s
    return slots, act[:n_a], n_free


@njit(parallel=True)
def slots_to_frame(slots, pool_nnf, pool_depth, pool_rgb, pool_flag, pool_pick, n_tx, tile, h, w, nnf, depth, rgb,
                   defined, covered, pick_layer, pick_src):
    """Full-frame arrays of a state (for :class:`gpu.cpu.SampleState`): nnf / depth (F, N),
    rgb (N, 3), defined (N,), covered (N,) coverage, pick_layer / pick_src (N,)."""
    n_f = nnf.shape[0]
    for y in prange(h):
        ty = y // tile
        for x in range(w):
            tx = x // tile
            s = slots[ty * n_tx + tx]
            j = (y - ty * tile) * tile + x - tx * tile
            i = y * w + x
            for f in range(n_f):
                nnf[f, i] = pool_nnf[s, f, j]
                depth[f, i] = pool_depth[s, f, j]
            for c in range(3):
                rgb[i, c] = pool_rgb[s, j, c]
            defined[i] = (pool_flag[s, j] & DEFINED) != 0
            covered[i] = pool_rgb[s, j, 3]
            pick_layer[i] = pool_pick[s, j, 0]
            pick_src[i] = pool_pick[s, j, 1]


# --- tile states -----------------------------------------------------------------------------


class TileStates:
    """The slot pool of one replay (module docstring): per slot the NNF and depth of every flow
    layer, the shaded tile, its tile, reference count and pending aggregation weights. Grows on
    demand (by half) when a step needs more free slots than there are."""

    def __init__(self, n_tiles: int, tile: int, n_f: int, n_o: int, n_c: int, capacity: int):
        self.n_tiles, self.tile, self.n_f, self.n_o, self.n_c = n_tiles, tile, n_f, n_o, n_c
        self.capacity = 0
        self.n_free = 0
        self.peak = 0
        self._grow(max(capacity, n_tiles))

    def _grow(self, capacity: int) -> None:
        tt, old = self.tile * self.tile, self.capacity
        fields = {"nnf": ((self.n_f, tt), np.int32), "depth": ((self.n_f, tt), np.float32),
                  "nvalid": ((self.n_f,), np.int32), "bbox": ((self.n_f, 4), np.int32),
                  "rgb": ((tt, 4), np.float32), "flag": ((tt,), np.uint8), "pick": ((tt, 2), np.int32),
                  "pend": ((self.n_o, self.n_c), np.float64), "tile_of": ((), np.int32), "refcount": ((), np.int32)}
        for name, (shape, dtype) in fields.items():
            new = np.zeros((capacity,) + shape, dtype)
            if old:
                new[:old] = getattr(self, name)
            setattr(self, name, new)
        free = np.empty(capacity, np.int32)
        if old:
            free[: self.n_free] = self.free[: self.n_free]
        added = np.arange(capacity - 1, old - 1, -1, dtype=np.int32)
        free[self.n_free: self.n_free + added.size] = added
        self.free = free
        self.n_free += added.size
        self.capacity = capacity

    def new_state(self, parent: np.ndarray, active: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(slots (n_tiles,) int32, active tile list) of a step (see :func:`step_slots`)."""
        need = int(active.sum())
        if need > self.n_free:
            self._grow(max(self.capacity + need, self.capacity * 3 // 2))
        slots, act, self.n_free = step_slots(parent, active, self.refcount, self.free, self.n_free, self.tile_of,
                                             self.pend, row)
        self.peak = max(self.peak, self.capacity - self.n_free)
        return slots, act

    def accumulate_now(self, slots: np.ndarray, act: np.ndarray, n_tx: int, h: int, w: int, acc) -> None:
        """Add the step's own row times its freshly shaded tiles now (the samples' order, as
        :func:`gpu.cpu._accumulate`); only the later samples that show a slot wait in ``pend``."""
        if act.size:
            fresh = slots[act]
            flush_slots(fresh, self.tile_of, self.pend, self.rgb, self.flag, n_tx, self.tile, h, w, *acc)
            self.pend[fresh] = 0.0

    def release(self, slots: np.ndarray, n_tx: int, h: int, w: int, acc) -> None:
        """Drop a state; flush and free the slots it was the last to show."""
        done, self.n_free = release_state(slots, self.refcount, self.free, self.n_free)
        if done.size:
            flush_slots(done, self.tile_of, self.pend, self.rgb, self.flag, n_tx, self.tile, h, w, *acc)

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, k).nbytes for k in ("nnf", "depth", "nvalid", "bbox", "rgb", "flag", "pick", "pend",
                                                     "tile_of", "refcount", "free"))
