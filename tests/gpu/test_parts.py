"""A plan split into parts (issue 14 item 4, gpu.parts): every step aggregated by one part, parts
reach their range through its root path, the sub-plans replay on the unchanged executors, and
the parts' accumulators add up to the whole replay's (CPU; GL where a context exists)."""

from __future__ import annotations

import numpy as np
import pytest

from gpu import executor as ex
from gpu import parts as gp
from gpu.cpu import CpuExecutor
from gpu.outputs import read_partial, write_partial
from planner.plan import make_plan
from tests.gpu.test_stop_rule import moving_square
from tests.gpu_builders import TIME, linear_flow, square_scene
from usd_plugin.errors import MinwarpError


@pytest.fixture(scope="module")
def shot():
    return moving_square()


def _sums(executor_cls, ldi, flow, plan, **options):
    got = []
    images = executor_cls(on_accumulators=got.append, tolerance=0.0, premultiplied=True, **options).replay(
        ldi, flow, plan)
    return got[0], images


@pytest.mark.parametrize("count", [1, 2, 3, 7])
def test_parts_cover_every_step_once_through_their_root_paths(shot, count):
    _, _, plan = shot
    parts = gp.split(plan, count)
    assert [p.index for p in parts] == list(range(1, count + 1))
    assert parts[0].start == 0 and parts[-1].stop == plan.n_samples
    assert all(a.stop == b.start and a.start < a.stop for a, b in zip(parts, parts[1:]))
    dense = plan.aggregation_dense()
    summed = np.zeros_like(dense)
    for p in parts:
        sub = gp.part_plan(plan, p)
        list(ex.traversal(sub))  # its stack operations are valid (every parent on top)
        keep = p.samples
        np.testing.assert_array_equal(sub.samples, plan.samples[keep])
        np.testing.assert_array_equal(sub.step_p(), plan.step_p()[keep])  # each step keeps its level's radius
        np.testing.assert_array_equal(sub.cluster_updates, plan.cluster_updates[keep])
        # the path is the root path of the range's first step, and only the range is aggregated
        chain = [p.start]
        while plan.parent[chain[-1]] >= 0:
            chain.append(int(plan.parent[chain[-1]]))
        assert list(p.path) == chain[:0:-1]
        a = sub.aggregation_dense()
        assert not a[: len(p.path)].any()
        summed[keep] += a
    np.testing.assert_array_equal(summed, dense)


def test_parts_are_balanced_by_warps_not_by_steps(shot):
    _, _, plan = shot
    frac = gp.searched_fractions(plan)
    assert frac[0] == 1.0 and 0.0 <= frac[1:].min() < frac[1:].max() <= 1.0  # tiles skipped: steps differ
    cost = gp.step_costs(plan)
    np.testing.assert_allclose(cost, frac + gp.STEP_OVERHEAD)
    parts = gp.split(plan, 4)
    b = gp.balance(plan, parts)
    worst_path = max(cost[p.path].sum() for p in parts)
    assert max(b["costs"]) <= b["whole"] / 4 + worst_path + cost.max() + 1e-9
    assert b["overhead"] >= 1.0 and b["imbalance"] >= 1.0
    # an equal split by step count would be worse (or no better) than the warp-balanced one
    n = plan.n_samples
    naive = [gp.PartRange(k + 1, 4, k * n // 4, (k + 1) * n // 4, np.zeros(0, np.int64), 0.0) for k in range(4)]
    anc = gp._path_costs(np.asarray(plan.parent, np.int64), cost)
    naive_max = max(cost[r.start:r.stop].sum() + anc[r.start] for r in naive)
    assert max(b["costs"]) <= naive_max + 1e-9


def test_more_parts_than_samples_leaves_the_last_parts_empty(shot):
    _, _, plan = shot
    n = plan.n_samples
    parts = gp.split(plan, n + 2)
    assert [p.stop - p.start for p in parts] == [1] * n + [0, 0]
    assert all(p.count == n + 2 for p in parts) and [p.index for p in parts] == list(range(1, n + 3))
    for bad in ("0/3", "4/3", "2", "a/b", "1/0"):
        with pytest.raises(MinwarpError, match="--part"):
            gp.parse_part(bad)


def test_the_accumulator_hook_gives_what_the_images_are_normalised_from(shot):
    ldi, flow, plan = shot
    acc, images = _sums(CpuExecutor, ldi, flow, plan)
    np.testing.assert_array_equal(acc.finalize(premultiplied=True)[0], images["beauty"])
    assert acc.rgb.dtype == np.float64 and acc.weight.shape[:3] == acc.rgb.shape[:3]


@pytest.mark.parametrize("count", [2, 5])
def test_the_parts_sum_to_the_whole_replay_cpu(shot, count):
    ldi, flow, plan = shot
    whole, images = _sums(CpuExecutor, ldi, flow, plan)
    total = None
    for p in gp.split(plan, count):
        acc, _ = _sums(CpuExecutor, ldi, flow, gp.part_plan(plan, p))
        total = acc if total is None else total + acc
    np.testing.assert_allclose(total.weight, whole.weight, rtol=0, atol=1e-12)
    np.testing.assert_allclose(total.finalize(True)[0], images["beauty"], rtol=0, atol=1e-6)


def test_a_progressive_prefix_splits_like_a_plan(shot):
    ldi, flow, plan = shot
    pre = gp.prefix(plan, 0.4)
    assert pre.n_samples == ex.n_progressive_steps(plan.n_samples, 0.4)
    got = []
    CpuExecutor(on_accumulators=got.append, tolerance=0.0).replay(ldi, flow, plan, progressive=0.4)
    total = None
    for p in gp.split(pre, 3):
        acc, _ = _sums(CpuExecutor, ldi, flow, gp.part_plan(pre, p))
        total = acc if total is None else total + acc
    np.testing.assert_allclose(total.finalize(True), got[0].finalize(True), rtol=0, atol=1e-6)


def test_several_outputs_with_rgb_weights_sum_per_output():
    ldi, inside, _, _ = square_scene(h=32, w=32)
    off = np.zeros((2, 32, 32, 3), np.float32)
    off[0][inside] = (4.0, 0.0, 0.0)
    flow = linear_flow(TIME, ldi.depth, [off], ("surface:0", "surface:1"))
    plan = make_plan(flow, p=1.0, tile=8, clusters=4, outputs="upsample:3")
    assert plan.n_outputs == 3
    whole, images = _sums(CpuExecutor, ldi, flow, plan)
    total = None
    for p in gp.split(plan, 3):
        acc, _ = _sums(CpuExecutor, ldi, flow, gp.part_plan(plan, p))
        total = acc if total is None else total + acc
    out = total.finalize(True)
    for o, spec in enumerate(plan.outputs):
        np.testing.assert_allclose(out[o], images[spec.name], rtol=0, atol=1e-6)


def test_the_parts_sum_to_the_whole_replay_gl(shot, gl_ctx):
    from gpu.runtime import GlExecutor

    ldi, flow, plan = shot
    whole, images = _sums(GlExecutor, ldi, flow, plan, ctx=gl_ctx)
    total = None
    for p in gp.split(plan, 3):
        acc, _ = _sums(GlExecutor, ldi, flow, gp.part_plan(plan, p), ctx=gl_ctx)
        total = acc if total is None else total + acc
    np.testing.assert_allclose(total.finalize(True)[0], images["beauty"], rtol=0, atol=1e-5)


def test_partial_files_round_trip_and_refuse_other_files(shot, tmp_path):
    from flowschema.images import write_exr

    ldi, flow, plan = shot
    acc, _ = _sums(CpuExecutor, ldi, flow, plan)
    path = write_partial(tmp_path / "p.exr", acc, plan.outputs, {"part": 1, "parts": 1})
    back, outputs, meta = read_partial(path)
    assert outputs == plan.outputs and meta["part"] == 1 and meta["format"] == "minwarp.part"
    np.testing.assert_array_equal(back.total, acc.total)  # float64 totals exactly
    np.testing.assert_allclose(back.rgb, acc.rgb, rtol=2**-23, atol=0)  # float32 pixels
    np.testing.assert_allclose(back.finalize(True), acc.finalize(True), rtol=0, atol=1e-6)
    plain = write_exr(tmp_path / "image.exr", np.zeros((4, 4, 4), np.float32))
    with pytest.raises(MinwarpError, match="image.exr"):
        read_partial(plain)
