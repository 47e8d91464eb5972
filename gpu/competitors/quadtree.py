"""Quad-tree warping (paper §6.2, Table 1 "quad-tree", Didyk, Ritschel, Eisemann, Myszkowski,
Seidel 2010): adaptive grid warping with fewer, larger cells.

Per LDI surface layer and sample, root cells of ``root_size`` x ``root_size`` texels (a power
of two, default 16) are split into four while the cell is not *smooth*: a cell of s > 1 texels
(corner texels (x, y) .. (x + s, y + s), shared with its neighbours) is a leaf when all its
(s + 1)^2 texels are valid and inside the image, every texel's warped screen position is within
``max_deviation`` pixels (default 0.5) of the bilinear interpolation of the four warped corners,
and its warped depth within ``depth_edge`` (relative) of the bilinear corner depth (no depth
edge inside). Cells of one texel are always leaves and follow the grid's depth-edge rule
(:mod:`.forward`). Each leaf is drawn as two triangles through its four warped corners (the grid
rasteriser, shared z-buffer); the colour is a bilinear fetch of the layer at the
barycentrically interpolated root position. The flow evaluation costs what it costs the grid;
the gain is fewer triangles. T-junctions between leaves of different size can leave sub-pixel
cracks (up to ``max_deviation``), as in the original.

Warps the shaded LDI colour; moving shadows are not re-shaded.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from gpu.competitors import forward as fw
from gpu.jit import njit

#: default root cell size (texels) and largest deviation from the bilinear cell map (pixels)
ROOT_SIZE = 16
MAX_DEVIATION = 0.5


@njit
def _smooth(q, valid, x, y, s, w, max_dev, depth_edge):
    """True when cell (x, y, s) is smooth (see the module docstring)."""
    i00 = y * w + x
    i10 = i00 + s
    i01 = i00 + s * w
    i11 = i01 + s
    if not (valid[i00] and valid[i10] and valid[i01] and valid[i11]):
        return False
    inv = 1.0 / s
    dev2 = max_dev * max_dev
    for yy in range(s + 1):
        b = yy * inv
        for xx in range(s + 1):
            t = (y + yy) * w + x + xx
            if not valid[t]:
                return False
            a = xx * inv
            w00 = (1.0 - a) * (1.0 - b)
            w10 = a * (1.0 - b)
            w01 = (1.0 - a) * b
            w11 = a * b
            bx = w00 * q[i00, 0] + w10 * q[i10, 0] + w01 * q[i01, 0] + w11 * q[i11, 0]
            by = w00 * q[i00, 1] + w10 * q[i10, 1] + w01 * q[i01, 1] + w11 * q[i11, 1]
            bz = w00 * q[i00, 2] + w10 * q[i10, 2] + w01 * q[i01, 2] + w11 * q[i11, 2]
            dx = np.float64(q[t, 0]) - bx
            dy = np.float64(q[t, 1]) - by
            if dx * dx + dy * dy > dev2:
                return False
            if not (abs(np.float64(q[t, 2]) - bz) <= depth_edge * abs(bz)):
                return False
    return True


@njit(parallel=True)
def _quadtree_leaves(q, valid, h, w, size, levels, max_dev, depth_edge, max_edge, leaves, counts):
    """Leaves (n_roots * size^2, 4) int32 (x, y, s, triangle bits) of every root cell (row-major
    over (ceil((W-1)/size), ceil((H-1)/size)) root cells), counts (n_roots,) per root cell."""
    n_rx = -(-(w - 1) // size)
    n_ry = -(-(h - 1) // size)
    cap = size * size
    for r in prange(n_rx * n_ry):
        stack = np.empty((3 * levels + 4, 3), np.int64)
        stack[0, 0] = (r % n_rx) * size
        stack[0, 1] = (r // n_rx) * size
        stack[0, 2] = size
        sp = 1
        n = 0
        base = r * cap
        while sp > 0:
            sp -= 1
            x, y, s = stack[sp, 0], stack[sp, 1], stack[sp, 2]
            if x >= w - 1 or y >= h - 1:
                continue
            if s == 1:
                i00 = y * w + x
                bits = fw._cell_triangles(q, valid, i00, i00 + 1, i00 + w, i00 + w + 1, depth_edge, max_edge)
                if bits:
                    leaves[base + n, 0] = x
                    leaves[base + n, 1] = y
                    leaves[base + n, 2] = 1
                    leaves[base + n, 3] = bits
                    n += 1
                continue
            if x + s <= w - 1 and y + s <= h - 1 and _smooth(q, valid, x, y, s, w, max_dev, depth_edge):
                leaves[base + n, 0] = x
                leaves[base + n, 1] = y
                leaves[base + n, 2] = s
                leaves[base + n, 3] = fw.TRI_A | fw.TRI_B
                n += 1
                continue
            c = s // 2  # children pushed so that they come off the stack row-major
            for k in range(3, -1, -1):
                stack[sp, 0] = x + (k % 2) * c
                stack[sp, 1] = y + (k // 2) * c
                stack[sp, 2] = c
                sp += 1
        counts[r] = n


class QuadtreeWarp(fw.ForwardWarper):
    """Quad-tree warping [DRE*10]. Options: ``root_size`` (texels, power of two, default 16),
    ``max_deviation`` (pixels, default 0.5), ``depth_edge``, ``max_edge`` (the grid's rule,
    :mod:`.forward`), ``fill_splat`` (default True), ``premultiplied``, ``threads``.
    ``stats['leaves_per_sample']``: mean leaf cells per sample over all layers."""

    name = "quadtree"

    def __init__(self, premultiplied: bool = False, root_size: int = ROOT_SIZE, max_deviation: float = MAX_DEVIATION,
                 depth_edge: float = fw.DEPTH_EDGE, max_edge: float = fw.MAX_EDGE, fill_splat: bool = True,
                 threads: int | None = None):
        super().__init__(premultiplied, threads)
        root_size = int(root_size)
        if root_size < 1 or root_size & (root_size - 1):
            raise ValueError(f"root_size must be a power of two, got {root_size}")
        self.root_size = root_size
        self.max_deviation = float(max_deviation)
        self.depth_edge = float(depth_edge)
        self.max_edge = float(max_edge)
        self.fill_splat = fill_splat

    def warp_layer(self, layers, j, q, zbuf, rgb, counters) -> None:
        h, w, s = layers.height, layers.width, self.root_size
        n_roots = (-(-(w - 1) // s)) * (-(-(h - 1) // s)) if h > 1 and w > 1 else 0
        leaves = np.empty((n_roots * s * s, 4), np.int32)
        counts = np.zeros(n_roots, np.int64)
        if n_roots:
            _quadtree_leaves(q, layers.valid[j], h, w, s, int(np.log2(s)), self.max_deviation, self.depth_edge,
                             self.max_edge, leaves, counts)
        counters["leaves"] = counters.get("leaves", 0) + int(counts.sum())
        counters["triangles"] = counters.get("triangles", 0) + fw.draw_leaves(
            layers, j, q, leaves, counts, s * s, fw.COLOR_BILINEAR, self.depth_edge, self.fill_splat, zbuf, rgb,
            self.n_bands)

    def extra_stats(self, counters, n_steps):
        return {"leaves_per_sample": counters.get("leaves", 0) / n_steps,
                "triangles_per_sample": counters.get("triangles", 0) / n_steps}


__all__ = ["QuadtreeWarp", "ROOT_SIZE", "MAX_DEVIATION"]
