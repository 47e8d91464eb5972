"""The direct-search and optimum-pass competitors (gpu/competitors/direct.py, optimum.py)."""

from __future__ import annotations

import dataclasses

import numpy as np

from gpu.competitors.direct import DirectSearch, root_radius, star_plan
from gpu.competitors.optimum import OptimumPass
from gpu.cpu import CpuExecutor
from tests.gpu_builders import TIME, chain_plan, environment_scene, linear_flow, make_ldi, square_scene


def _moving_square(n=9):
    ldi, inside, bg, fg = square_scene(40, 48, box=(12, 26, 10, 24), seed=3)
    off = np.zeros((2, 40, 48, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 8.0, 0.0)  # the square: +1 px per 1/8 of time
    flow = linear_flow(TIME, ldi.depth, [off])
    plan = chain_plan(TIME, np.arange(n) / 8.0)
    plan.b = np.array([8.0])  # the Eq. 2 bound of this flow at p = 1: 8 px per unit of time
    return ldi, flow, plan


def test_star_plan_reaches_the_farthest_sample_and_gives_minimal_warpings_images():
    ldi, flow, plan = _moving_square()
    star = star_plan(plan)
    assert root_radius(plan) == 8.0 and star.p == 8.0
    assert np.all(star.parent[1:] == 0) and star.stack_pushes[0] == 1 and not star.stack_pops.any()
    ours = CpuExecutor().replay(ldi, flow, plan)["beauty"]
    stats = {}
    direct = DirectSearch().replay(ldi, flow, plan, stats=stats)["beauty"]
    assert np.array_equal(direct, ours)  # the candidate order has no memory of the path
    assert stats["executor"] == "direct" and stats["search_radius_px"] == 8.0
    # with the plan's own p the root is too far for the last samples: the image changes
    short = CpuExecutor().replay(ldi, flow, dataclasses.replace(star, p=1.0))
    assert not np.array_equal(short["beauty"], ours)


def test_optimum_pass_is_exact_for_a_constant_shift_and_wrong_at_occlusions():
    h, w = 16, 24
    rng = np.random.default_rng(2)
    color = rng.random((1, h, w, 3)).astype(np.float32)
    depth = np.full((1, h, w), 6.0, np.float32)
    off = np.zeros((1, h, w, 3), np.float32)
    off[..., 0] = 24.0  # 3 px at s = 1/8
    flow = linear_flow(TIME, depth, [off])
    plan = chain_plan(TIME, [0.0, 1.0 / 8.0], weights=np.array([[0.0], [1.0]]))
    stats = {}
    out = OptimumPass().replay(make_ldi(color, depth), flow, plan, stats=stats)["beauty"]
    assert np.array_equal(out[:, 3:, :3], color[0][:, :-3])
    assert stats["steps"] == 2 and {"request_ms_per_sample", "lookup_ms_per_sample"} <= stats.keys()
    # a square moving over a static background: the lookup reads the background's own (zero)
    # flow there, so the square does not move; minimal warping moves it
    ldi, flow, plan = _moving_square(3)
    plan = chain_plan(TIME, [0.0, 0.25], weights=np.array([[0.0], [1.0]]))
    opt = OptimumPass().replay(ldi, flow, plan)["beauty"]
    ours = CpuExecutor().replay(ldi, flow, plan)["beauty"]
    assert np.abs(opt - ours).max() > 0.1


def test_optimum_pass_keeps_the_environment_empty():
    ldi, flow, plan, x0, x1 = environment_scene()
    out = OptimumPass().replay(ldi, flow, plan)["beauty"]
    assert np.all(out[:, : x0, 3] == 0.0) and np.all(out[:, x1 + 8:, 3] == 1.0)
