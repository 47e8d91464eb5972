"""Point splatting (paper §6.2, Table 1 "point" [ZPVBG01] in its simplest form): every valid
texel of every LDI surface layer goes to the output pixel that contains its warped position
(the nearest pixel centre), nearest warped camera depth wins. No reconstruction filter: holes
open wherever the flow magnifies (more than one output pixel per texel).

Warps the shaded LDI colour; moving shadows are not re-shaded (see :mod:`.forward`).
"""

from __future__ import annotations

from gpu.competitors.forward import ForwardWarper, _splat_points


class PointSplat(ForwardWarper):
    """Forward point splatting, z-buffered. Options: ``premultiplied``, ``threads``."""

    name = "point"

    def warp_layer(self, layers, j, q, zbuf, rgb, counters) -> None:
        _splat_points(q, layers.color[j], layers.valid[j], layers.height, layers.width, self.n_bands, -1.0, zbuf, rgb)


__all__ = ["PointSplat"]
