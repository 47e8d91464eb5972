"""Compile the forward competitors' numba kernels before a benchmark times them."""

from __future__ import annotations


def warmup_forward() -> None:
    """Compile the kernels of every forward competitor on :func:`gpu.executor.warmup_case` (numba
    compiles on the first call), so benchmark timings exclude JIT time."""
    from gpu import executor as ex
    from gpu.competitors.grid import GridWarp
    from gpu.competitors.quadtree import QuadtreeWarp
    from gpu.competitors.splat import PointSplat

    case = ex.warmup_case(8, lit=False)
    for cls in (PointSplat, GridWarp, QuadtreeWarp):
        cls().replay(*case)
