"""Sub-pixel coverage (planner.ldi_aa) flows through the executors' coverage accumulator: a
partly covered front texel blends with what lies behind it, on the CPU and in GL alike."""

from __future__ import annotations

import dataclasses

import numpy as np

from gpu.cpu import CpuExecutor
from gpu.runtime import GlExecutor
from tests.gpu_builders import LENS, chain_plan, linear_flow, square_scene


def _half_covered_square():
    """square_scene with the square's right column (x = 27) half covered (alpha .5)."""
    ldi, inside, bg, fg = square_scene()
    ldi.alpha = ldi.coverage.astype(np.float32)
    ldi.alpha[0, 16:32, 27] = 0.5
    return ldi, bg, fg


def _root_plan(ldi):
    flow = linear_flow(LENS, ldi.depth, [np.zeros(ldi.depth.shape + (3,))] * 2)
    return flow, chain_plan(LENS, [[0.0, 0.0]])


def test_a_half_covered_front_texel_shows_half_of_the_background_behind_it():
    ldi, bg, fg = _half_covered_square()
    flow, plan = _root_plan(ldi)
    out = CpuExecutor().replay(ldi, flow, plan)["beauty"]
    want = 0.5 * fg[16:32, 27] + 0.5 * bg[16:32, 27]
    np.testing.assert_allclose(out[16:32, 27, :3], want, atol=1e-6)
    np.testing.assert_array_equal(out[16:32, 27, 3], 1.0)  # .5 + .5 * 1: the plane fills the rest
    np.testing.assert_allclose(out[16:32, 26, :3], fg[16:32, 26], atol=0)  # coverage 1: the front alone


def test_coverage_without_anything_behind_is_the_output_alpha():
    ldi, bg, fg = _half_covered_square()
    ldi.object_id[1, 16:32, 27] = -1  # nothing behind the half-covered texel: the environment
    ldi.depth[1, 16:32, 27] = np.inf
    ldi.alpha[1, 16:32, 27] = 0.0
    flow, plan = _root_plan(ldi)
    out = CpuExecutor().replay(ldi, flow, plan)["beauty"]
    np.testing.assert_allclose(out[16:32, 27, 3], 0.5, atol=1e-7)
    np.testing.assert_allclose(out[16:32, 27, :3], fg[16:32, 27], atol=1e-6)  # straight colour


def test_gl_composites_coverage_as_the_cpu_does(gl_ctx):
    from tests.gpu.test_gl_runtime import compare

    ldi, bg, fg = _half_covered_square()
    flow = linear_flow(LENS, ldi.depth, [np.stack(np.broadcast_arrays(1.5, 0.0, 0.0), -1) * np.ones(ldi.depth.shape + (3,)),
                                         np.zeros(ldi.depth.shape + (3,))])
    plan = chain_plan(LENS, [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]])
    out_gl, out_cpu, _ = compare(gl_ctx, ldi, flow, plan)
    assert np.any((out_cpu["beauty"][..., 3] > 0.0) & (out_cpu["beauty"][..., 3] < 1.0)) or \
        np.any(np.abs(out_cpu["beauty"][16:32, 27:34, 0] - fg[16:32, 27:34, 0]) > 1e-3)


def test_what_a_partly_covered_texel_leaves_is_undefined_where_the_ray_does_not_escape():
    """The LDI kept one surface per ray (max_layers 1): behind the half-covered texel lies a
    surface it does not hold, so the composite is renormalised over the covered half."""
    ldi, bg, fg = _half_covered_square()
    names = ("color", "depth", "position", "normal", "albedo", "object_id", "prim_id", "bary", "irradiance",
             "visibility", "alpha")
    ldi = dataclasses.replace(ldi, **{n: getattr(ldi, n)[:1] for n in names}, extra={"max_layers": 1})
    flow, plan = _root_plan(ldi)
    out = CpuExecutor().replay(ldi, flow, plan)["beauty"]
    np.testing.assert_array_equal(out[16:32, 27, 3], 1.0)
    np.testing.assert_allclose(out[16:32, 27, :3], fg[16:32, 27], atol=1e-6)
