"""Direct inverse search from the root per sample, no tree (paper §5.3.2, §6.2 "direct").

Every sample is warped straight from the root LDI: the plan's traversal becomes a star (parent
0 for every sample), and the search neighbourhood must then reach the largest motion from the
root instead of the plan's per-edge bound p. The radius per plan is the Eq. 2 bound of the
farthest sample, ``max_i sum_d |s_id| * b_d * p`` pixels (``b_d * p`` is the planner's bound on
the speed along dimension d, px per unit). The search itself is the CPU executor's (:mod:`gpu.cpu`,
occlusion-aware, Alg. 2, or direct, Alg. 1), so the images equal minimal warping's wherever the
radius suffices and the cost grows with the radius squared: what the tree saves.
Tile skipping is off (every tile moves from the root at some sample).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import Plan
from gpu.cpu import CpuExecutor


def root_radius(plan: Plan) -> float:
    """Largest motion from the root over the plan's samples, pixels (Eq. 2 bound)."""
    speed = np.asarray(plan.b, np.float64) * float(plan.p)
    if plan.n_samples == 0 or speed.size == 0:
        return 0.0
    return float(np.max(np.abs(plan.samples) @ speed))


def star_plan(plan: Plan) -> Plan:
    """``plan`` with every sample warped from the root: parent 0, the root on the stack for good,
    and p = :func:`root_radius` (at least the plan's p), tiling off."""
    n = plan.n_samples
    parent = np.zeros(n, np.int32)
    parent[0] = -1
    pushes = np.zeros(n, np.uint8)
    pushes[0] = 1 if n > 1 else 0
    return dataclasses.replace(
        plan, p=max(float(plan.p), root_radius(plan)), parent=parent, stack_pops=np.zeros(n, np.int32),
        stack_pushes=pushes, tile_clusters=np.zeros((0, 0), np.int32),
        cluster_bounds=np.zeros((0, plan.domain.n_d)), cluster_updates=np.zeros((n, 0), np.uint8),
    )


class DirectSearch:
    """Star-plan replay with the CPU executor; options as :class:`gpu.cpu.CpuExecutor`."""

    name = "direct"

    def __init__(self, premultiplied: bool = False, search: str = "occlusion", threads: int | None = None):
        self.executor = CpuExecutor(search=search, premultiplied=premultiplied, threads=threads)

    def replay(self, ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0,
               stats: dict | None = None) -> dict[str, np.ndarray]:
        star = star_plan(plan)
        out = self.executor.replay(ldi, flow, star, progressive=progressive, stats=stats)
        if stats is not None:
            stats.update({"executor": self.name, "search_radius_px": star.p})
        return out
