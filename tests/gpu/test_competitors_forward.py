"""Forward-warping competitors (gpu.competitors: point, grid, quad-tree; paper §6.2, Table 1).

Hand-made LDIs and flow models whose pilots make the interpolant exactly linear
(tests.gpu_builders), plans whose aggregation weights pick one sample; one real plan of an
example shot against the minimal-warp CPU executor.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gpu.competitors.warmup import warmup_forward as warmup
from gpu.competitors.grid import GridWarp
from gpu.competitors.quadtree import QuadtreeWarp
from gpu.competitors.splat import PointSplat
from tests.gpu_builders import TIME, chain_plan, linear_flow, make_ldi, make_plan, square_scene

ALL = (PointSplat, GridWarp, QuadtreeWarp)


@pytest.fixture(scope="module", autouse=True)
def compiled():
    warmup()


def only_sample_one(samples=(0.0, 1.0)):
    """A two-sample plan whose output is sample 1 alone (the root gets weight 0)."""
    return make_plan(TIME, list(samples), [-1, 0], weights=[[0.0], [1.0]])


def textured(h, w, seed=0):
    return np.random.default_rng(seed).random((1, h, w, 3)).astype(np.float32)


@pytest.mark.parametrize("cls", ALL)
def test_zero_flow_gives_the_front_layer_colour_exactly(cls):
    rng = np.random.default_rng(1)
    h, w = 20, 24
    depth = np.full((2, h, w), np.inf, np.float32)
    depth[0, :, 6:] = 4.0
    depth[1, :, :16] = 9.0  # alone on columns 0..5
    depth[:, :3] = np.inf  # three empty rows
    color = rng.random((2, h, w, 3)).astype(np.float32)
    ldi = make_ldi(color, depth)
    flow = linear_flow(TIME, depth, [np.zeros((2, h, w, 3), np.float32)])
    plan = chain_plan(TIME, np.arange(4) / 4.0)
    stats = {}
    out = cls().replay(ldi, flow, plan, stats=stats)["beauty"]
    front = np.where(np.isfinite(depth[0])[..., None], ldi.color[0], ldi.color[1])
    covered = np.isfinite(depth).any(axis=0)
    np.testing.assert_array_equal(out[covered, :3], front[covered])
    np.testing.assert_array_equal(out[..., 3], covered.astype(np.float32))
    assert stats["executor"] == cls.name and stats["steps"] == 4
    for key in ("seconds", "request_ms_per_sample", "warp_ms_per_sample", "aggregate_ms_per_sample"):
        assert stats[key] >= 0.0


@pytest.mark.parametrize("cls", ALL)
def test_integer_translation_shifts_the_image_exactly(cls):
    h, w, (dx, dy) = 22, 20, (3, -2)
    color = textured(h, w)
    depth = np.full((1, h, w), 6.0, np.float32)
    off = np.zeros((1, h, w, 3), np.float32)
    off[..., 0], off[..., 1] = dx, dy
    out = cls().replay(make_ldi(color, depth), linear_flow(TIME, depth, [off]), only_sample_one())["beauty"]
    yy, xx = np.mgrid[0:h, 0:w]
    sy, sx = yy - dy, xx - dx
    inside = (sy >= 0) & (sy < h) & (sx >= 0) & (sx < w)
    np.testing.assert_array_equal(out[inside, :3], color[0, sy[inside], sx[inside]])
    np.testing.assert_array_equal(out[..., 3], inside.astype(np.float32))


def magnified(h=16, w=16, factor=2.0):
    """One textured layer scaled by ``factor`` about the image centre at sample 1."""
    depth = np.full((1, h, w), 6.0, np.float32)
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    off = np.zeros((1, h, w, 3), np.float32)
    off[0, ..., 0] = (factor - 1.0) * (xx - w / 2)
    off[0, ..., 1] = (factor - 1.0) * (yy - h / 2)
    return make_ldi(textured(h, w, 2), depth), linear_flow(TIME, depth, [off])


def test_grid_fills_the_cracks_that_point_splatting_leaves_under_magnification():
    ldi, flow = magnified()
    plan = only_sample_one()
    splat = PointSplat().replay(ldi, flow, plan)["beauty"]
    grid = GridWarp(fill_splat=False).replay(ldi, flow, plan)["beauty"]  # the triangles alone
    quad = QuadtreeWarp(fill_splat=False).replay(ldi, flow, plan)["beauty"]
    interior = (slice(2, -2), slice(2, -2))
    assert splat[interior][..., 3].mean() < 0.5  # one texel per 2x2 pixels: three in four are holes
    assert np.all(grid[..., 3] == 1.0) and np.all(quad[..., 3] == 1.0)
    # the grid interpolates between the texels it stretched: values stay within the texture's range
    assert np.all(np.isfinite(grid)) and grid[..., :3].min() >= 0.0 and grid[..., :3].max() <= 1.0


def test_fill_splat_gives_back_the_half_pixel_rim_of_a_silhouette():
    """A square moved by 0.4 px: the mesh through texel centres misses the column its right edge
    texels land in; the fill splat covers it like point splatting, the bare mesh does not."""
    h, w = 16, 16
    depth = np.full((1, h, w), np.inf, np.float32)
    depth[0, 4:12, 4:12] = 6.0
    off = np.zeros((1, h, w, 3), np.float32)
    off[..., 0] = 0.4
    ldi, flow, plan = make_ldi(textured(h, w, 5), depth), linear_flow(TIME, depth, [off]), only_sample_one()
    splat = PointSplat().replay(ldi, flow, plan)["beauty"][..., 3]
    bare = GridWarp(fill_splat=False).replay(ldi, flow, plan)["beauty"][..., 3]
    for cls in (GridWarp, QuadtreeWarp):
        filled = cls().replay(ldi, flow, plan)["beauty"][..., 3]
        np.testing.assert_array_equal(filled, splat)
    assert bare.sum() == splat.sum() - 8  # column 11 (texels at x = 11.9) is outside the mesh


def depth_edge_case(shift=3):
    """The square (depth 5) moves ``shift`` px right over a static background (depth 10); the
    background behind it is LDI layer 1. Returns ldi, flow, plan and the expected image."""
    h, w, (y0, y1, x0, x1) = 24, 32, (8, 18, 8, 18)
    ldi, inside, bg, fg = square_scene(h, w, (y0, y1, x0, x1), seed=3)
    off = np.zeros((2, h, w, 3), np.float32)
    off[0, ..., 0] = np.where(inside, float(shift), 0.0)
    flow = linear_flow(TIME, ldi.depth, [off])
    expected = bg.copy()
    expected[y0:y1, x0 + shift:x1 + shift] = ldi.color[0, y0:y1, x0:x1]
    return ldi, flow, only_sample_one(), expected, (y0, y1, x0, x0 + shift)


@pytest.mark.parametrize("cls", ALL)
def test_depth_edge_foreground_wins_and_no_triangle_stretches_across(cls):
    ldi, flow, plan, expected, _ = depth_edge_case()
    out = cls().replay(ldi, flow, plan)["beauty"]
    np.testing.assert_array_equal(out[..., :3], expected)
    assert np.all(out[..., 3] == 1.0)


def test_without_the_depth_edge_rule_the_grid_stretches_over_the_disocclusion():
    """The rule is what keeps the disoccluded strip clean (the test above can fail)."""
    ldi, flow, plan, expected, (y0, y1, s0, s1) = depth_edge_case()
    torn = GridWarp(depth_edge=np.inf, max_edge=np.inf).replay(ldi, flow, plan)["beauty"]
    strip = (slice(y0 + 1, y1 - 1), slice(s0 + 1, s1))
    assert np.abs(torn[strip][..., :3] - expected[strip]).max() > 0.05


def test_quadtree_uses_few_leaves_and_matches_the_grid_on_a_smooth_flow():
    h = w = 64
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    color = np.stack([0.5 + 0.4 * np.sin(xx / 5.0) * np.cos(yy / 7.0), 0.5 + 0.3 * np.cos(xx / 9.0),
                      0.5 + 0.2 * np.sin(yy / 6.0)], axis=-1)[None].astype(np.float32)
    depth = np.full((1, h, w), 6.0, np.float32)
    off = np.zeros((1, h, w, 3), np.float32)
    u, v = (xx - w / 2) / w, (yy - h / 2) / h  # smooth, mildly non-linear: some cells must split
    off[0, ..., 0] = 4.0 + 10.0 * u + 12.0 * u * u
    off[0, ..., 1] = -3.0 + 6.0 * v + 8.0 * u * v
    ldi, flow, plan = make_ldi(color, depth), linear_flow(TIME, depth, [off]), only_sample_one()
    stats = {}
    quad = QuadtreeWarp().replay(ldi, flow, plan, stats=stats)["beauty"]
    grid = GridWarp().replay(ldi, flow, plan)["beauty"]
    # mean over the root (identity) and the warped sample; the last row and column of cells do
    # not fill a 16-texel root cell (63 cells across) and split down to 1 texel
    assert stats["leaves_per_sample"] < h * w / 10, stats["leaves_per_sample"]
    fine = QuadtreeWarp(root_size=1).replay(ldi, flow, plan, stats=(fine_stats := {}))["beauty"]
    assert fine_stats["leaves_per_sample"] > 10 * stats["leaves_per_sample"]
    both = (quad[..., 3] == 1.0) & (grid[..., 3] == 1.0)
    assert np.mean(quad[..., 3] == grid[..., 3]) > 0.99
    assert np.abs(quad[both, :3] - grid[both, :3]).max() < 0.03
    assert np.abs(fine[both, :3] - grid[both, :3]).max() < 0.03


def test_non_surface_flow_layers_are_ignored_and_progressive_replays_a_prefix():
    ldi, flow, plan, expected, _ = depth_edge_case()
    extra = dataclasses.replace(
        flow, root=np.concatenate([flow.root, flow.root[:1] + 50.0]),
        weights=np.concatenate([flow.weights, flow.weights[:1] * 9.0]), valid=np.concatenate([flow.valid, flow.valid[:1]]),
        layer_sources=("surface:0", "surface:1", "environment"))
    for cls in ALL:
        np.testing.assert_array_equal(cls().replay(ldi, extra, plan)["beauty"], cls().replay(ldi, flow, plan)["beauty"])
    stats = {}
    first = GridWarp().replay(ldi, flow, plan, progressive=0.5, stats=stats)["beauty"]
    assert stats["steps"] == 1 and np.all(first[..., 3] == 0.0)  # sample 0 carries no weight


# --- a real plan ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dummies_plan(tmp_path_factory):
    import examples
    from planner.plan import make_plan as plan_of
    from tools.bake import BakeSettings, build_flow

    scene = examples.SHOTS["dancing_dummies"].author(tmp_path_factory.mktemp("dd") / "d.usda")
    _, _, _, ldi, model, _ = build_flow(scene, BakeSettings(res=(32, 32), shading="albedo"), log=lambda m: None)
    return ldi, model, plan_of(model, p=1.0, tile=8, clusters=4)


def test_competitors_agree_with_minimal_warping_on_an_example_shot(dummies_plan):
    from skimage.metrics import structural_similarity

    from gpu.cpu import CpuExecutor

    ldi, model, plan = dummies_plan
    ref = CpuExecutor(premultiplied=True).replay(ldi, model, plan)["beauty"]
    for cls in ALL:
        stats = {}
        out = cls(premultiplied=True).replay(ldi, model, plan, stats=stats)["beauty"]
        assert out.shape == ref.shape and out.dtype == np.float32 and np.all(np.isfinite(out))
        ssim = structural_similarity(np.clip(out, 0, 1), np.clip(ref, 0, 1), gaussian_weights=True, sigma=1.5,
                                     use_sample_covariance=False, data_range=1.0, channel_axis=-1)
        assert ssim > 0.9, (cls.name, ssim)  # measured 0.994 at 32² (albedo)
        assert stats["steps"] == plan.n_samples


def test_row_bands_make_the_image_independent_of_the_thread_count():
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    ldi, flow, plan, _, _ = depth_edge_case(shift=2)
    ldi2, flow2 = magnified(factor=1.7)
    before = numba.get_num_threads()
    try:
        for cls in ALL:
            for case in ((ldi, flow, plan), (ldi2, flow2, plan)):
                one = cls(threads=1).replay(*case)["beauty"]
                two = cls(threads=2).replay(*case)["beauty"]
                np.testing.assert_array_equal(one, two)
    finally:
        numba.set_num_threads(before)
