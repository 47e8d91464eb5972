"""Competitor renderers of the paper's comparison (§6.2, Table 1), for benchmarks and tests.

- :mod:`gpu.competitors.splat` point splatting, :mod:`~gpu.competitors.grid` grid warping (Mark et
  al. 1997), :mod:`~gpu.competitors.quadtree` quad-tree warping (Didyk et al. 2010): forward warps
  of the root LDI sharing :mod:`~gpu.competitors.forward`;
- :mod:`~gpu.competitors.direct` inverse search from the root per sample (no tree);
- :mod:`~gpu.competitors.optimum` the "theoretical optimum" lookup pass;

Each has the executors' ``replay(ldi, flow, plan, progressive, stats)``. The accumulation buffer
(Haeberli and Akeley 1990), which re-renders the shot instead of warping it, is
:mod:`tools.accum`, beside the reference renderer it resembles (it needs the shot, the planner's
camera and lights: above both ``gpu`` and ``planner``). :mod:`~gpu.competitors.warmup` compiles
the forward competitors' kernels before a benchmark times them.
"""

