"""Tiling and batching (paper §5.2): flow AABBs, inverse-flow tile bounds, skipping, clusters
and their update patterns along the traversal.

- :func:`flow_aabbs`: per pixel, the box ``(xmin, xmax, ymin, ymax)`` of ``f_xy(0, s)`` over the
  domain box (pixel coordinates, pixel centres at ``i + 0.5``), NaN for pixels without flow.
  Same vectorisation as :mod:`planner.bounds`: the flow of every pixel at every candidate
  sample (:func:`planner.bounds.candidate_samples`: the pilots, so every exact pilot flow is
  inside, the corners of every smooth piece of the box, for ``n_d <= 3`` its 3^n_d grid, each
  time kink) is one float32 BLAS product per chunk of pixels,
  then a min and a max; projected gradient descent / ascent then refines, in every tile and for
  each of the four sides, the ``per_tile`` pixels (over all layers) that reach furthest on that
  side, because only a tile's union of boxes is used. Other pixels keep their candidate boxes.
- :func:`inverse_tile_bounds`: ``b~_i = max { b_j : the union box of tile j, widened by
  ``margin`` pixels (:data:`DEFAULT_MARGIN`), meets tile i }`` (component-wise; ``b_j`` = ``tile_b``, the MIP level of
  :func:`planner.bounds.flow_bounds`). Every source tile's box covers a rectangle of tiles; the
  max over all rectangles is painted through a 2-D *sparse table*: each rectangle writes its
  value into the 4 power-of-two blocks that cover it (``np.maximum.at`` at the block level
  ``(floor log2 height, floor log2 width)``), then every level is pushed down into the two
  half-size blocks it consists of, x levels first, then y levels. That is exact and costs
  ``O(n_tiles log^2 n_tiles)`` vectorised, whatever the boxes' sizes (no ``n_tiles^2`` pairs).
- Tiles with ``b~ = 0`` need no work at all: cluster -1 (:func:`cluster_tiles`).
- :func:`cluster_tiles`: k-means (``scipy.cluster.vq.kmeans2``, ``minit='++'``, seeded) over the
  ``b~`` vectors of the active tiles; a cluster's bound is the **max** of its members' ``b~``
  (conservative), empty clusters are dropped (k' <= k), fewer distinct vectors than k give one
  cluster each.
- :func:`cluster_updates`: along the traversal, cluster c updates at step i when the
  ``b~_c``-weighted distance ``|diag(b~_c) (s_i - s_last)|_2`` from the sample of c's last
  update on the path from the root to i is >= 1 (the paper's "moved more than 1/b~" in any
  dimension is the max norm; the 2-norm is never smaller, so this updates at least as often).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.cluster.vq import kmeans2

from flowschema.flow import FlowModel
from planner.bounds import (
    CHUNK,
    DEFAULT_TILE,
    Bounds,
    _ascend_parallel,
    _block_to_flat,
    _Kernel,
    _log2,
    _ranks,
    _RowBuffer,
    _tile_blocks,
    candidate_samples,
)
from planner.threads import in_threads, single_threaded_blas, split_range, workers

DEFAULT_CLUSTERS = 20
#: flow AABBs are widened by this many pixels before meeting tiles: a forward flow landing
#: within half a pixel of a tile's edge may be taken by a pixel of the next tile. (A tile's own
#: pixel centres lie half a pixel inside it, so a static tile widened by 0.5 still meets only
#: itself; a larger margin would spread every moving tile to its eight neighbours.)
DEFAULT_MARGIN = 0.5
#: a sample closer than this below distance 1 still counts as an update (float rounding)
UPDATE_TOLERANCE = 1e-9


@dataclass
class TilePlan:
    """What the tiling stage hands to the plan (see :class:`flowschema.plan.Plan`)."""

    tile_size: int
    tile_b: np.ndarray  # (n_ty, n_tx, n_d) forward per-tile bound
    b_tilde: np.ndarray  # (n_ty, n_tx, n_d) inverse-flow bound
    tile_clusters: np.ndarray  # (n_ty, n_tx) int32, -1 = skipped
    cluster_bounds: np.ndarray  # (k', n_d) float64
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def skipped_fraction(self) -> float:
        return float(np.mean(self.tile_clusters < 0)) if self.tile_clusters.size else 0.0


# ---------------------------------------------------------------------------------------------
# flow AABBs


def flow_aabbs(model: FlowModel, tile: int = DEFAULT_TILE, per_tile: int = 1, starts: int = 2,
               chunk: int = CHUNK, stats: dict | None = None) -> np.ndarray:
    """(F, H, W, 4) float32 per-pixel ``(xmin, xmax, ymin, ymax)``; see :func:`_flow_aabbs`."""
    with single_threaded_blas():
        return _flow_aabbs(model, tile, per_tile, starts, chunk, stats)


def _flow_aabbs(model: FlowModel, tile: int = DEFAULT_TILE, per_tile: int = 1, starts: int = 2,
                chunk: int = CHUNK, stats: dict | None = None) -> np.ndarray:
    """(F, H, W, 4) float32 per-pixel ``(xmin, xmax, ymin, ymax)`` of the flow over the domain
    box; NaN where the pixel has no flow. ``tile``: the tile size whose per-side extremal pixels
    are refined by gradient descent / ascent (``per_tile`` of them per tile and side, each from
    its ``starts`` best candidates). ``stats``, when given, receives timings and counts."""
    t0 = time.perf_counter()
    _log2(tile)
    f_, h, w = model.valid.shape
    n_px = f_ * h * w
    k = model.n_pilots
    out = np.full((n_px, 4), np.nan, np.float32)
    root = model.root.reshape(-1, 3)
    idx = np.flatnonzero(model.valid.reshape(-1))
    if model.domain.n_d == 0 or idx.size == 0:
        out[idx] = root[idx][:, [0, 0, 1, 1]]
        return out.reshape(f_, h, w, 4)
    kernel = _Kernel(model)
    cand, cand_signs = candidate_samples(model, kernel)
    coef = kernel.basis.coefficients(cand)  # exact at the pilots
    n_c = cand.shape[0]
    g = np.ascontiguousarray(coef, dtype=np.float32)  # (n_c, K)
    box = np.empty((4, idx.size), np.float32)

    def job(span):
        buf = _RowBuffer(model.weights, idx, chunk)
        prod = np.empty((n_c, 2 * chunk), np.float32)
        for a, b in buf.spans(*span):
            n = b - a
            pr = prod[:, : 2 * n]
            np.matmul(g, buf.load(a, b), out=pr)
            np.min(pr[:, :n], axis=0, out=box[0, a:b])
            np.max(pr[:, :n], axis=0, out=box[1, a:b])
            np.min(pr[:, n:], axis=0, out=box[2, a:b])
            np.max(pr[:, n:], axis=0, out=box[3, a:b])

    in_threads(job, split_range(idx.size, workers(), chunk))
    box += root[idx][:, [0, 0, 1, 1]].T
    out[idx] = box.T
    t1 = time.perf_counter()

    # refine, per tile and side, the pixels that reach furthest (sides as maxima: -xmin, xmax, ...)
    sign = np.array([-1.0, 1.0, -1.0, 1.0])
    reach = np.where(np.isnan(out), -np.inf, out * sign.astype(np.float32))
    pix, side = _side_leaders(reach.reshape(f_, h, w, 4), tile, per_tile)
    comp = side // 2  # 0: x, 1: y
    wsel = model.weights.reshape(-1, k, 3)[pix, :, comp].astype(np.float64)  # (m, K)
    rsel = root[pix, comp].astype(np.float64)
    vals = sign[side][:, None] * (rsel[:, None] + wsel @ coef.T)  # (m, n_c), exact float64
    n_start = np.full(pix.size, min(starts, n_c))
    order = np.argsort(-vals, axis=1, kind="stable")
    traj_p = np.repeat(np.arange(pix.size), n_start)
    traj_c = order[traj_p, _ranks(n_start)]
    tw, tr, ts = wsel[traj_p], rsel[traj_p], sign[side][traj_p]
    tsg = cand_signs[traj_c]
    lo, hi = kernel.piece(tsg)  # each trajectory stays on its side of every kink (f is smooth there)

    def fun(s, ids):
        value, grad = kernel.flow1(s, tsg[ids], tw[ids])
        return ts[ids] * (tr[ids] + value), ts[ids, None] * grad

    _, found = _ascend_parallel(fun, cand[traj_c], lo, hi)
    best = np.full(pix.size, -np.inf)
    np.maximum.at(best, traj_p, found)
    cur = out[pix, side].astype(np.float64) * sign[side]
    out[pix, side] = (np.maximum(cur, best) * sign[side]).astype(np.float32)
    if stats is not None:
        stats.update(aabb_candidates=t1 - t0, aabb_ascent=time.perf_counter() - t1,
                     aabb_trajectories=int(traj_p.size))
    return out.reshape(f_, h, w, 4)


def _side_leaders(reach: np.ndarray, tile: int, per_tile: int):
    """Per tile and side, the ``per_tile`` pixels of largest finite reach: (flat pixel, side)."""
    f_, h, w, _ = reach.shape
    if per_tile < 1:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    blocks = _tile_blocks(reach, tile, -np.inf)
    m = min(per_tile, blocks.shape[1])
    top = np.argmax(blocks, axis=1)[:, None, :] if m == 1 else np.argpartition(-blocks, m - 1, axis=1)[:, :m, :]
    vals = np.take_along_axis(blocks, top, axis=1)
    tiles = np.broadcast_to(np.arange(blocks.shape[0])[:, None, None], top.shape)
    sides = np.broadcast_to(np.arange(4)[None, None, :], top.shape)
    keep = np.isfinite(vals)
    flat = _block_to_flat(top[keep], tiles[keep], (f_, h, w), tile)
    ok = flat >= 0
    return flat[ok].astype(np.int64), sides[keep][ok].astype(np.int64)


# ---------------------------------------------------------------------------------------------
# inverse-flow tile bounds


def tile_unions(aabbs: np.ndarray, tile: int) -> np.ndarray:
    """(n_ty, n_tx, 4) union of the pixel AABBs (all layers) of every tile; NaN for a tile
    without flow."""
    blocks = _tile_blocks(aabbs, tile, np.nan)  # (n_tiles, F T T, 4)
    f_, h, w, _ = aabbs.shape
    n_ty, n_tx = -(-h // tile), -(-w // tile)
    u = np.stack([np.fmin.reduce(blocks[:, :, 0], axis=1), np.fmax.reduce(blocks[:, :, 1], axis=1),
                  np.fmin.reduce(blocks[:, :, 2], axis=1), np.fmax.reduce(blocks[:, :, 3], axis=1)], axis=1)
    return u.reshape(n_ty, n_tx, 4)


def inverse_tile_bounds(aabbs: np.ndarray, tile_b: np.ndarray, tile: int = DEFAULT_TILE,
                        margin: float = DEFAULT_MARGIN) -> np.ndarray:
    """(n_ty, n_tx, n_d) ``b~``: for every tile i, the component-wise max of ``tile_b[j]`` over
    the tiles j whose flow AABB (union of their pixels' boxes, widened by ``margin`` pixels, as
    an open box) meets tile i (pixel coordinates ``[tx T, (tx + 1) T) x [ty T, (ty + 1) T)``).
    Tiles without flow or with ``tile_b = 0`` paint nothing; a box off screen paints nothing."""
    _log2(tile)
    tile_b = np.asarray(tile_b, np.float64)
    n_ty, n_tx, n_d = tile_b.shape
    u = tile_unions(aabbs, tile)
    if u.shape[:2] != (n_ty, n_tx):
        raise ValueError(f"tile_b is {n_ty} x {n_tx} tiles, the AABBs give {u.shape[0]} x {u.shape[1]}")
    src = np.all(np.isfinite(u), axis=-1) & np.any(tile_b > 0, axis=-1)
    u, vals = u[src], tile_b[src]
    # the widened box, taken as open, meets the tiles tx with tx T < xmax and (tx + 1) T > xmin
    x0 = np.floor((u[:, 0] - margin) / tile)
    x1 = np.maximum(np.ceil((u[:, 1] + margin) / tile) - 1, x0)
    y0 = np.floor((u[:, 2] - margin) / tile)
    y1 = np.maximum(np.ceil((u[:, 3] + margin) / tile) - 1, y0)
    on = (x1 >= 0) & (x0 <= n_tx - 1) & (y1 >= 0) & (y0 <= n_ty - 1)  # not entirely off screen
    rects = np.stack([np.clip(y0, 0, n_ty - 1), np.clip(y1, 0, n_ty - 1),
                      np.clip(x0, 0, n_tx - 1), np.clip(x1, 0, n_tx - 1)], axis=1)[on].astype(np.int64)
    return paint_max(rects, vals[on], (n_ty, n_tx))


def paint_max(rects: np.ndarray, values: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(ny, nx, C): per cell, the max of ``values`` (n, C) over the rectangles ``rects`` (n, 4)
    = inclusive ``(y0, y1, x0, x1)`` containing it (0 where none does), by a 2-D sparse table."""
    ny, nx = int(shape[0]), int(shape[1])
    c = values.shape[1]
    ly, lx = max(ny, 1).bit_length(), max(nx, 1).bit_length()
    # table[ky][kx]: (ny - 2^ky + 1, nx - 2^kx + 1, C), cell (y, x) = block [y, y + 2^ky) x [x, x + 2^kx)
    table = [[np.zeros((max(ny - (1 << a) + 1, 0), max(nx - (1 << b) + 1, 0), c)) for b in range(lx)]
             for a in range(ly)]
    if rects.shape[0]:
        y0, y1, x0, x1 = rects.T
        ky = np.floor(np.log2(y1 - y0 + 1)).astype(np.int64)
        kx = np.floor(np.log2(x1 - x0 + 1)).astype(np.int64)
        ys = np.stack([y0, y1 - (1 << ky) + 1])
        xs = np.stack([x0, x1 - (1 << kx) + 1])
        for a, b in {(int(p), int(q)) for p, q in zip(ky, kx)}:
            sel = np.flatnonzero((ky == a) & (kx == b))
            for yy in ys[:, sel]:
                for xx in xs[:, sel]:
                    np.maximum.at(table[a][b], (yy, xx), values[sel])
    for a in range(ly):  # push x levels down: a block of width 2^b is two blocks of width 2^(b-1)
        for b in range(lx - 1, 0, -1):
            src, dst, half = table[a][b], table[a][b - 1], 1 << (b - 1)
            n = src.shape[1]
            np.maximum(dst[:, :n], src, out=dst[:, :n])
            np.maximum(dst[:, half : half + n], src, out=dst[:, half : half + n])
    for a in range(ly - 1, 0, -1):
        src, dst, half = table[a][0], table[a - 1][0], 1 << (a - 1)
        n = src.shape[0]
        np.maximum(dst[:n], src, out=dst[:n])
        np.maximum(dst[half : half + n], src, out=dst[half : half + n])
    return table[0][0]


# ---------------------------------------------------------------------------------------------
# clusters and update patterns


def cluster_tiles(b_tilde: np.ndarray, k: int = DEFAULT_CLUSTERS, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(tile_clusters (n_ty, n_tx) int32 with -1 = skipped, cluster_bounds (k', n_d) float64).

    Tiles with ``b~ = 0`` are skipped; the others are clustered by k-means over their ``b~``
    (``kmeans2(..., seed=seed, minit='++')``) and each cluster's bound is the max of its
    members' ``b~``. Clusters are numbered in lexicographic order of their bounds; empty ones
    are dropped (k' <= k); with at most k distinct vectors, each is its own cluster."""
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    b_tilde = np.asarray(b_tilde, np.float64)
    n_ty, n_tx, n_d = b_tilde.shape
    if n_d == 0:  # no sample dimension: nothing moves, every tile is skipped
        return np.full((n_ty, n_tx), -1, np.int32), np.zeros((0, 0))
    flat = b_tilde.reshape(-1, n_d)
    active = np.any(flat > 0, axis=1)
    labels = np.full(flat.shape[0], -1, np.int64)
    x = flat[active]
    if x.shape[0] == 0:
        return labels.reshape(n_ty, n_tx).astype(np.int32), np.zeros((0, n_d))
    distinct, inverse = np.unique(x, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    if distinct.shape[0] <= k:
        lab, bounds = inverse, distinct
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "One of the clusters is empty": dropped below
            _, lab = kmeans2(x, k, seed=seed, minit="++")
        used, lab = np.unique(lab, return_inverse=True)
        lab = lab.reshape(-1)
        bounds = np.zeros((used.size, n_d))
        np.maximum.at(bounds, lab, x)
        order = np.lexsort(bounds.T[::-1])
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        lab, bounds = rank[lab], bounds[order]
    labels[active] = lab
    return labels.reshape(n_ty, n_tx).astype(np.int32), bounds


def tree_depth(parent: np.ndarray) -> np.ndarray:
    """(n_s,) depth of every node of a tree rooted at node 0 (``parent[0] = -1``), by pointer
    doubling: O(n_s log depth)."""
    parent = np.asarray(parent, np.int64)
    up = np.where(parent < 0, 0, parent)  # the ancestor `dist` edges up (the root: itself)
    dist = (parent >= 0).astype(np.int64)
    while np.any(up != 0):
        dist = dist + dist[up]
        up = up[up]
    return dist


def cluster_updates(samples: np.ndarray, parent: np.ndarray, cluster_bounds: np.ndarray) -> tuple[np.ndarray, float]:
    """(updates (n_s, k') uint8, largest distance at an update).

    ``samples`` (n_s, n_d) in traversal order with ``parent[i] < i`` (``parent[0] = -1``, the
    root: an update for every cluster). Cluster c updates at step i when
    ``|diag(b~_c) (s_i - s_last)|_2 >= 1``, ``s_last`` its last update on the path from the
    root to i; otherwise its last update carries over to i. Nodes are processed level by level
    of the tree (all nodes of one depth at once): O(n_s k') work in O(depth) vectorised steps.
    The distance at an update can exceed 1 (by up to one step); it is returned so that callers
    can report it (the executors search with radius ``search_radius(p)`` and do not widen it)."""
    samples = np.asarray(samples, np.float64)
    parent = np.asarray(parent, np.int64)
    bounds = np.asarray(cluster_bounds, np.float64)
    n_s, k = samples.shape[0], bounds.shape[0]
    if n_s == 0:
        return np.zeros((0, k), np.uint8), 0.0
    if parent[0] >= 0 or np.any(parent[1:] < 0) or np.any(parent[1:] >= np.arange(1, n_s)):
        raise ValueError("parent must have parent[0] = -1 and 0 <= parent[i] < i")
    depth = tree_depth(parent)
    last = np.zeros((n_s, k), np.int64)
    updates = np.zeros((n_s, k), np.uint8)
    updates[0] = 1
    worst = 0.0
    order = np.argsort(depth, kind="stable")
    cuts = np.flatnonzero(np.diff(depth[order])) + 1
    for level in np.split(order, cuts)[1:]:
        lp = last[parent[level]]  # (m, k)
        diff = (samples[level][:, None, :] - samples[lp]) * bounds[None]  # (m, k, n_d)
        dist = np.sqrt(np.sum(diff * diff, axis=2))
        up = dist >= 1.0 - UPDATE_TOLERANCE
        last[level] = np.where(up, level[:, None], lp)
        updates[level] = up
        if np.any(up):
            worst = max(worst, float(dist[up].max()))
    return updates, worst


def plan_tiles(model: FlowModel, bounds: Bounds, k: int = DEFAULT_CLUSTERS, seed: int = 0,
               margin: float = DEFAULT_MARGIN) -> TilePlan:
    """AABBs → ``b~`` → skipping and clusters, at ``bounds.tile_size``; timings per stage."""
    t0 = time.perf_counter()
    stats: dict = {}
    aabbs = flow_aabbs(model, bounds.tile_size, stats=stats)
    t1 = time.perf_counter()
    b_tilde = inverse_tile_bounds(aabbs, bounds.tile_b, bounds.tile_size, margin)
    t2 = time.perf_counter()
    clusters, cb = cluster_tiles(b_tilde, k, seed)
    t3 = time.perf_counter()
    return TilePlan(bounds.tile_size, bounds.tile_b, b_tilde, clusters, cb,
                    {"aabbs": t1 - t0, "inverse_bounds": t2 - t1, "clusters": t3 - t2})
