"""The stop rule of nested levels (issue 12, gpu.executor.StopRule) in the CPU and GL executors:
a converged tile stops updating and keeps its level's result, a tile with error keeps refining,
the estimate tracks the measured error, and GL = CPU (NNFs, active tiles) with the rule on."""

from __future__ import annotations

import numpy as np
import pytest

from gpu import executor as ex
from gpu.cpu import CpuExecutor
from planner.plan import make_plan
from tests.gpu_builders import TIME, linear_flow, square_scene


def moving_square(h=48, w=48, speed=6.0):
    """A square over a textured, static plane moving ``2 speed`` px over the shutter (tiles of 8)."""
    ldi, inside, _, _ = square_scene(h=h, w=w)
    off = np.zeros((2, h, w, 3), np.float32)
    off[0][inside] = (speed, 0.0, 0.0)
    flow = linear_flow(TIME, ldi.depth, [off], ("surface:0", "surface:1"))
    return ldi, flow, make_plan(flow, p=1.0, tile=8, clusters=6, tolerance=0.01)


def replay(ldi, flow, plan, **options):
    actives, stats = [], {}
    out = CpuExecutor(on_sample=lambda st: actives.append(st.active.copy()), **options).replay(
        ldi, flow, plan, stats=stats)["beauty"]
    return out, actives, stats


def test_a_converged_tile_stops_updating_and_a_tile_with_error_keeps_refining():
    ldi, flow, plan = moving_square()
    assert plan.n_levels == 3
    ends = ex.level_ends(plan, plan.n_samples)
    end1 = next(i for i, lv in ends.items() if lv == 1)
    out, actives, stats = replay(ldi, flow, plan, tolerance=1e-3)
    level = np.array(stats["tile_level"])
    assert level[0, 0] == 1 and level[2, 1] == 2  # a static corner converges; the square's path refines
    assert 0.0 < stats["converged_fraction"] < 1.0
    later = np.array(actives[end1 + 1:])
    assert not later[:, 0, 0].any()  # a converged tile is never searched again
    assert later[:, 2, 1].any()
    # the converged tiles keep the result of the level they converged at (the prefix to level 1)
    prefix = CpuExecutor().replay(ldi, flow, plan, progressive=(end1 + 1) / plan.n_samples)["beauty"]
    full = CpuExecutor(tolerance=0.0).replay(ldi, flow, plan)["beauty"]
    px = np.kron(level == 1, np.ones((8, 8), bool))
    assert np.array_equal(out[px], prefix[px])
    assert np.array_equal(out[~px], full[~px])
    assert not np.array_equal(prefix[~px], full[~px])  # the refined tiles did change
    # a large tolerance stops the whole replay at level 1's end: fewer steps and samples warped
    _, _, loose = replay(ldi, flow, plan, tolerance=0.5)
    assert loose["steps"] == end1 + 1 and loose["converged_fraction"] == 1.0
    assert loose["samples_warped"] < stats["samples_warped"] <= replay(ldi, flow, plan, tolerance=0.0)[2]["samples_warped"]


def test_estimate_tracks_the_measured_error():
    """Estimated error of the finest level against its measured error (a plan of 8x the samples as
    the truth; the square's blur is what differs): within 2.5x, and the estimate grows where the
    error does (a faster square)."""
    pm = lambda a: a[..., :3] * a[..., 3:]  # noqa: E731
    got = []
    for speed in (3.0, 6.0):
        ldi, flow, plan = moving_square(speed=speed)
        _, _, stats = replay(ldi, flow, plan, tolerance=0.0)
        dense = make_plan(flow, p=0.125, tile=8, clusters=6)
        truth = CpuExecutor().replay(ldi, flow, dense)["beauty"]
        finest = CpuExecutor(tolerance=0.0).replay(ldi, flow, plan)["beauty"]
        measured = float(ex.relative_error(pm(finest), pm(truth)).mean())
        est = stats["estimated_error"]
        assert measured / 2.5 <= est <= 2.5 * measured, (est, measured)
        got.append(est)
    assert got[1] > got[0]


def test_a_plan_without_levels_has_no_stop_rule():
    ldi, flow, _ = moving_square()
    fixed = make_plan(flow, p=1.0, tile=8, clusters=6)
    _, _, stats = replay(ldi, flow, fixed, tolerance=0.5)
    assert "estimated_error" not in stats and stats["steps"] == fixed.n_samples


@pytest.mark.parametrize("tolerance", [1e-3, 0.5])
def test_gl_matches_the_cpu_with_the_stop_rule(gl_ctx, tolerance):
    from gpu.runtime import GlExecutor
    from tests.gpu.test_gl_runtime import OUT_ATOL, RGB_ATOL, states_of

    ldi, flow, plan = moving_square()
    gl, gl_states = states_of(GlExecutor, gl_ctx, tolerance=tolerance)
    cpu, cpu_states = states_of(CpuExecutor, tolerance=tolerance)
    gl_stats, cpu_stats = {}, {}
    out_gl = gl.replay(ldi, flow, plan, stats=gl_stats)["beauty"]
    out_cpu = cpu.replay(ldi, flow, plan, stats=cpu_stats)["beauty"]
    assert len(gl_states) == len(cpu_states) == gl_stats["steps"] == cpu_stats["steps"]
    for g, c in zip(gl_states, cpu_states):
        assert np.array_equal(g["active"], c["active"])  # the same tiles stopped
        assert np.array_equal(g["nnf"], c["nnf"])
        assert np.allclose(g["rgb"], c["rgb"], atol=RGB_ATOL, rtol=0)
    assert np.allclose(out_gl, out_cpu, atol=OUT_ATOL, rtol=0)
    assert gl_stats["converged_fraction"] > 0.0
    assert gl_stats["tile_level"] == cpu_stats["tile_level"] and gl_stats["tiles_searched"] == cpu_stats["tiles_searched"]
    assert gl_stats["estimated_error"] == pytest.approx(cpu_stats["estimated_error"], rel=1e-4)
