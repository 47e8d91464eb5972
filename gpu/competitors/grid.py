"""Grid warping with one-pixel cells (paper §6.2, Table 1 "grid", Mark, McMillan, Bishop 1997).

Per LDI surface layer and sample, every 2x2 block of neighbouring texels is a cell whose four
warped texel centres form two triangles (diagonal 00-11; a cell with one invalid texel keeps
the triangle of the other three), rasterised with the shared z-buffer at pixel centres, warped
depth and colour interpolated barycentrically. Triangles across depth edges are discarded by
the rule of :mod:`.forward` (relative warped-depth spread > ``depth_edge`` while an edge grew
by more than :data:`~gpu.competitors.forward.EDGE_STRETCH` px, or a warped edge longer than
``max_edge`` pixels per root pixel); then the fill splat.

Warps the shaded LDI colour; moving shadows are not re-shaded.
"""

from __future__ import annotations

import numpy as np
from numba import prange

from gpu.competitors import forward as fw
from gpu.jit import njit


@njit(parallel=True)
def _grid_leaves(q, valid, h, w, depth_edge, max_edge, leaves):
    """leaves ((H-1) * (W-1), 4) int32: (x, y, 1, triangle bits) of every one-texel cell."""
    for y in prange(h - 1):
        for x in range(w - 1):
            i00 = y * w + x
            li = y * (w - 1) + x
            leaves[li, 0] = x
            leaves[li, 1] = y
            leaves[li, 2] = 1
            leaves[li, 3] = fw._cell_triangles(q, valid, i00, i00 + 1, i00 + w, i00 + w + 1, depth_edge, max_edge)


class GridWarp(fw.ForwardWarper):
    """Grid warping [MMB97]. Options: ``depth_edge`` (relative, default
    :data:`~gpu.competitors.forward.DEPTH_EDGE`), ``max_edge`` (pixels per root pixel, default
    :data:`~gpu.competitors.forward.MAX_EDGE`), ``fill_splat`` (the fill splat of
    :mod:`.forward`, default True), ``premultiplied``, ``threads``."""

    name = "grid"

    def __init__(self, premultiplied: bool = False, depth_edge: float = fw.DEPTH_EDGE, max_edge: float = fw.MAX_EDGE,
                 fill_splat: bool = True, threads: int | None = None):
        super().__init__(premultiplied, threads)
        self.depth_edge = float(depth_edge)
        self.max_edge = float(max_edge)
        self.fill_splat = fill_splat

    def warp_layer(self, layers, j, q, zbuf, rgb, counters) -> None:
        h, w = layers.height, layers.width
        cap = max(w - 1, 0)
        leaves = np.zeros((max(h - 1, 0) * cap, 4), np.int32)
        if leaves.shape[0]:
            _grid_leaves(q, layers.valid[j], h, w, self.depth_edge, self.max_edge, leaves)
        counts = np.full(max(h - 1, 0), cap, np.int64)
        counters["triangles"] = counters.get("triangles", 0) + fw.draw_leaves(
            layers, j, q, leaves, counts, cap, fw.COLOR_BARYCENTRIC, self.depth_edge, self.fill_splat, zbuf, rgb,
            self.n_bands)

    def extra_stats(self, counters, n_steps):
        return {"triangles_per_sample": counters.get("triangles", 0) / n_steps}


__all__ = ["GridWarp"]
