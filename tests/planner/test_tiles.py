"""Tiling and batching (paper §5.2): flow AABBs, inverse-flow tile bounds b~, skipping,
conservative clusters and their update patterns along the traversal."""

from __future__ import annotations

import numpy as np
import pytest

from planner.bounds import flow_bounds
from planner.tiles import (
    cluster_tiles,
    cluster_updates,
    flow_aabbs,
    inverse_tile_bounds,
    paint_max,
    plan_tiles,
    tile_unions,
    tree_depth,
)
from tests.helpers import make_flow_model


def affine(a):
    """Offsets of f = root + s @ A(x), A (F, H, W, n_d, 2)."""
    def fn(pilots):
        out = np.zeros(a.shape[:3] + (pilots.shape[0], 3))
        out[..., :2] = np.einsum("kd,fhwdc->fhwkc", pilots, a)
        return out
    return fn


def wavy(f_, h, w, n_d, amp=2.0, seed=0):
    """A smooth nonlinear flow of moderate amplitude."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(2, n_d))

    def fn(pilots):
        ys, xs = np.mgrid[0:h, 0:w] / max(h, w)
        out = np.zeros((f_, h, w, pilots.shape[0], 3))
        for c in range(2):
            out[..., c] = amp * (1 + xs + ys)[None, ..., None] * (np.sin(pilots @ a[c] + 1.0) - np.sin(1.0))
        return out
    return fn


def block_motion(h, w, y0, y1, x0, x1, ax, ay=0.0, layers=1):
    """Pixels [y0, y1) x [x0, x1) move by s_time * (ax, ay) (1-D domain); the rest is static."""
    a = np.zeros((layers, h, w, 1, 2))
    a[:, y0:y1, x0:x1, 0, 0] = ax
    a[:, y0:y1, x0:x1, 0, 1] = ay
    return make_flow_model(affine(a), 1)


# ---------------------------------------------------------------------------------------------
# AABBs


@pytest.mark.parametrize("n_d", [1, 2, 3])
def test_affine_aabb_is_exact(n_d):
    rng = np.random.default_rng(n_d)
    a = rng.normal(size=(2, 12, 20, n_d, 2)) * 4.0
    m = make_flow_model(affine(a), n_d)
    box = flow_aabbs(m, tile=8)
    reach = np.abs(a).sum(axis=3)  # (F, H, W, 2): the box corners s = +-1
    np.testing.assert_allclose(box[..., 0], m.root[..., 0] - reach[..., 0], atol=1e-3)
    np.testing.assert_allclose(box[..., 1], m.root[..., 0] + reach[..., 0], atol=1e-3)
    np.testing.assert_allclose(box[..., 2], m.root[..., 1] - reach[..., 1], atol=1e-3)
    np.testing.assert_allclose(box[..., 3], m.root[..., 1] + reach[..., 1], atol=1e-3)


@pytest.mark.parametrize("n_d,kinks", [(1, (0.0,)), (2, ()), (3, ())])
def test_aabbs_hold_the_flow(n_d, kinks):
    m = make_flow_model(wavy(2, 20, 24, n_d, seed=n_d), n_d, kinks)
    box = flow_aabbs(m, tile=8)
    rng = np.random.default_rng(0)
    s = rng.uniform(-1, 1, (400, n_d))
    snap = rng.random(s.shape) < 0.3
    s[snap] = np.sign(s[snap])
    flows = np.stack([m.evaluate(x)[..., :2] for x in np.concatenate([s, m.pilots])])  # (n, F, H, W, 2)
    lo, hi = flows.min(axis=0), flows.max(axis=0)
    # every exact pilot flow is inside every pixel's box; random samples inside the tile unions
    pil = np.stack([m.evaluate(x)[..., :2] for x in m.pilots])
    assert np.all(box[..., 0] <= pil[..., 0].min(axis=0) + 1e-4)
    assert np.all(box[..., 1] >= pil[..., 0].max(axis=0) - 1e-4)
    assert np.all(box[..., 2] <= pil[..., 1].min(axis=0) + 1e-4)
    assert np.all(box[..., 3] >= pil[..., 1].max(axis=0) - 1e-4)
    got = tile_unions(box, 8)
    want = tile_unions(np.stack([lo[..., 0], hi[..., 0], lo[..., 1], hi[..., 1]], axis=-1).astype(np.float32), 8)
    assert np.all(got[..., 0] <= want[..., 0] + 1e-4) and np.all(got[..., 2] <= want[..., 2] + 1e-4)
    assert np.all(got[..., 1] >= want[..., 1] - 1e-4) and np.all(got[..., 3] >= want[..., 3] - 1e-4)
    # and not much larger than the flow (the search is not a loose bound)
    assert np.all(np.abs(got - want) < 0.05 * (want[..., [1, 1, 3, 3]] - want[..., [0, 0, 2, 2]]) + 1e-3)


def test_invalid_pixels_have_no_aabb():
    valid = np.ones((2, 8, 8), bool)
    valid[1, :, 4:] = False
    m = make_flow_model(wavy(2, 8, 8, 2), 2, valid=valid)
    box = flow_aabbs(m)
    assert np.all(np.isnan(box[~valid])) and np.all(np.isfinite(box[valid]))
    u = tile_unions(box, 4)
    assert np.all(np.isfinite(u))  # layer 0 covers every tile


# ---------------------------------------------------------------------------------------------
# inverse-flow tile bounds and skipping


def test_paint_max_matches_brute_force():
    rng = np.random.default_rng(3)
    for _ in range(30):
        ny, nx = rng.integers(1, 23, 2)
        n = int(rng.integers(0, 40))
        y0, x0 = rng.integers(0, ny, n), rng.integers(0, nx, n)
        y1, x1 = np.minimum(ny - 1, y0 + rng.integers(0, ny, n)), np.minimum(nx - 1, x0 + rng.integers(0, nx, n))
        rects, vals = np.stack([y0, y1, x0, x1], 1), rng.uniform(0, 1, (n, 2))
        want = np.zeros((ny, nx, 2))
        for (a, b, c, d), v in zip(rects, vals):
            want[a : b + 1, c : d + 1] = np.maximum(want[a : b + 1, c : d + 1], v)
        np.testing.assert_array_equal(paint_max(rects, vals, (ny, nx)), want)


def test_tile_whose_flow_stays_inside_keeps_its_bound():
    # tile (1, 1) of a 64 x 64 image moves +-3 px around its centre: its flow stays inside it
    a = np.zeros((1, 64, 64, 1, 2))
    yy, xx = np.mgrid[0:64, 0:64]
    inner = (yy >= 20) & (yy < 28) & (xx >= 20) & (xx < 28)
    a[0, inner, 0, 0] = 3.0
    m = make_flow_model(affine(a), 1)
    bounds = flow_bounds(m, tile=16)
    bt = inverse_tile_bounds(flow_aabbs(m, tile=16), bounds.tile_b, 16)
    assert np.all(bt >= bounds.tile_b)
    assert bt[1, 1, 0] == bounds.tile_b[1, 1, 0] == pytest.approx(3.0, rel=1e-4)
    mask = np.ones((4, 4), bool)
    mask[1, 1] = False
    assert np.all(bt[mask] == 0)  # nothing else is touched
    clusters, cb = cluster_tiles(bt)
    assert clusters[1, 1] == 0 and np.all(clusters[mask] == -1) and cb.shape == (1, 1)


def test_static_region_is_skipped_and_moving_region_is_not():
    # the left half moves +-3 px in x, the right half is static
    m = block_motion(64, 64, 0, 64, 0, 32, ax=3.0)
    bounds = flow_bounds(m, tile=16)
    bt = inverse_tile_bounds(flow_aabbs(m, tile=16), bounds.tile_b, 16)
    clusters, _ = cluster_tiles(bt)
    assert np.all(bounds.tile_b[:, 2:] == 0)
    assert np.all(clusters[:, :2] >= 0)  # moving
    assert np.all(clusters[:, 2] >= 0)  # static, but the left half's pixels land in it
    assert np.all(clusters[:, 3] == -1)  # static and out of reach: skipped
    assert np.all(bt >= bounds.tile_b)


def test_tile_receiving_fast_pixels_inherits_their_speed():
    # tile (1, 1) moves fast (+-10 px in x) into its static neighbours (1, 0) and (1, 2)
    m = block_motion(64, 64, 16, 32, 16, 32, ax=10.0)
    bounds = flow_bounds(m, tile=16)
    assert bounds.tile_b[1, 0, 0] == 0 and bounds.tile_b[1, 2, 0] == 0
    bt = inverse_tile_bounds(flow_aabbs(m, tile=16), bounds.tile_b, 16, margin=0.0)
    fast = bounds.tile_b[1, 1, 0]
    assert fast == pytest.approx(10.0, rel=1e-4)
    assert bt[1, 0, 0] == fast and bt[1, 2, 0] == fast and bt[1, 1, 0] == fast
    assert np.all(bt[[0, 2, 3]] == 0) and bt[1, 3, 0] == 0  # beyond its reach
    # the default half-pixel margin keeps the rows apart (pixel centres are half a pixel inside);
    # a wider one reaches rows 0 and 2
    assert np.array_equal(inverse_tile_bounds(flow_aabbs(m, tile=16), bounds.tile_b, 16), bt)
    wide = inverse_tile_bounds(flow_aabbs(m, tile=16), bounds.tile_b, 16, margin=1.0)
    assert wide[0, 1, 0] == fast and wide[2, 1, 0] == fast and wide[3, 1, 0] == 0
    # a box off screen paints nothing; tile_b of the wrong shape is refused
    with pytest.raises(ValueError, match="tiles"):
        inverse_tile_bounds(flow_aabbs(m, tile=16), bounds.tile_b[:2], 16)


def test_odd_image_sizes_and_layers():
    m = block_motion(37, 50, 0, 37, 0, 10, ax=2.0, layers=2)
    bounds = flow_bounds(m, tile=16)
    box = flow_aabbs(m, tile=16)
    bt = inverse_tile_bounds(box, bounds.tile_b, 16)
    assert bt.shape == bounds.tile_b.shape == (3, 4, 1)
    assert np.all(bt >= bounds.tile_b)
    clusters, _ = cluster_tiles(bt)
    assert np.all(clusters[:, 0] >= 0) and np.all(clusters[:, 2:] == -1)


# ---------------------------------------------------------------------------------------------
# clusters


def test_clusters_are_conservative_and_deterministic():
    rng = np.random.default_rng(5)
    bt = rng.gamma(2.0, 3.0, (12, 14, 2))
    bt[rng.random((12, 14)) < 0.3] = 0.0
    bt[0, 0] = (0.0, 4.0)  # one dimension zero is still active
    clusters, cb = cluster_tiles(bt, k=6, seed=11)
    assert clusters.dtype == np.int32 and cb.shape[1] == 2 and 1 <= cb.shape[0] <= 6
    active = np.any(bt > 0, axis=-1)
    assert np.all((clusters >= 0) == active)
    assert set(np.unique(clusters[active])) == set(range(cb.shape[0]))  # no empty clusters
    assert np.all(bt[active] <= cb[clusters[active]])  # max, not mean: every member is covered
    again = cluster_tiles(bt, k=6, seed=11)
    np.testing.assert_array_equal(again[0], clusters)
    np.testing.assert_array_equal(again[1], cb)


def test_few_distinct_vectors_give_one_cluster_each():
    bt = np.zeros((4, 5, 2))
    bt[0] = (1.0, 2.0)
    bt[1, :3] = (3.0, 0.5)
    bt[2, 4] = (1.0, 2.0)
    clusters, cb = cluster_tiles(bt, k=20)
    np.testing.assert_array_equal(cb, [[1.0, 2.0], [3.0, 0.5]])
    assert np.all(clusters[0] == 0) and np.all(clusters[1, :3] == 1) and clusters[2, 4] == 0
    assert np.all(clusters[3] == -1) and clusters[1, 3] == -1
    none, empty = cluster_tiles(np.zeros((2, 2, 3)))
    assert np.all(none == -1) and empty.shape == (0, 3)


# ---------------------------------------------------------------------------------------------
# update patterns


def _updates_reference(samples, parent, bounds):
    n, k = samples.shape[0], bounds.shape[0]
    last = np.zeros((n, k), int)
    up = np.zeros((n, k), np.uint8)
    up[0] = 1
    worst = 0.0
    for i in range(1, n):
        for c in range(k):
            j = last[parent[i], c]
            d = np.linalg.norm(bounds[c] * (samples[i] - samples[j]))
            if d >= 1 - 1e-9:
                up[i, c], last[i, c] = 1, i
                worst = max(worst, d)
            else:
                last[i, c] = j
    return up, worst


def test_update_pattern_along_a_chain():
    b = 4.0
    samples = (np.arange(13) / b)[:, None]
    parent = np.arange(-1, 12)
    up, worst = cluster_updates(samples, parent, np.array([[b], [b / 3], [0.0]]))
    assert up.dtype == np.uint8 and up.shape == (13, 3)
    assert np.all(up[:, 0] == 1)  # b~ = b: every step
    np.testing.assert_array_equal(np.flatnonzero(up[:, 1]), [0, 3, 6, 9, 12])  # b~ = b / 3: every third
    np.testing.assert_array_equal(np.flatnonzero(up[:, 2]), [0])  # b~ = 0: only the root
    assert worst == pytest.approx(1.0)


def test_last_update_is_taken_on_the_path_from_the_root():
    # 0 (s = 0) -> 1 (0.5) -> 2 (1.0); 0 -> 3 (-0.5) -> 4 (-1.0), in that traversal order
    samples = np.array([[0.0], [0.5], [1.0], [-0.5], [-1.0]])
    parent = np.array([-1, 0, 1, 0, 3])
    up, worst = cluster_updates(samples, parent, np.array([[1.0]]))
    # at node 3 the last update on its path is the root (distance 0.5), not node 2 (1.5)
    np.testing.assert_array_equal(up[:, 0], [1, 0, 1, 0, 1])
    assert worst == pytest.approx(1.0)


def test_update_patterns_match_a_reference_on_random_trees():
    rng = np.random.default_rng(2)
    for n in (1, 2, 60, 400):
        parent = np.r_[-1, [rng.integers(max(0, i - 5), i) for i in range(1, n)]].astype(np.int64)
        samples = rng.uniform(-1, 1, (n, 2))
        samples[0] = 0.0
        bounds = rng.uniform(0, 4, (4, 2))
        up, worst = cluster_updates(samples, parent, bounds)
        ref_up, ref_worst = _updates_reference(samples, parent, bounds)
        np.testing.assert_array_equal(up, ref_up)
        assert worst == pytest.approx(ref_worst)
        depth = np.zeros(n, int)
        for i in range(1, n):
            depth[i] = depth[parent[i]] + 1
        np.testing.assert_array_equal(tree_depth(parent), depth)
    with pytest.raises(ValueError, match="parent"):
        cluster_updates(np.zeros((3, 1)), np.array([-1, 2, 0]), np.ones((1, 1)))


# ---------------------------------------------------------------------------------------------
# the stage on a real shot


def test_plan_tiles_on_an_example_shot(tmp_path):
    import examples
    from planner.domain import build_domain
    from planner.effects import resolve_effects
    from planner.flow.compose import FlowContext
    from planner.flowmodel import build_flow_model
    from planner.ldi import render_ldi
    from tools.shot import Shot

    mod = examples.SHOTS["dancing_dummies"]
    shot = Shot.open(mod.author(tmp_path / "dancing_dummies.usda"))
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    ldi = render_ldi(shot.snapshot(effects.root_time), 48, 40, 2, "albedo", shot.frame)
    m = build_flow_model(ldi, build_domain(effects), FlowContext(shot, effects.shutter)).model
    bounds = flow_bounds(m, tile=8)
    plan = plan_tiles(m, bounds, k=4, seed=3)
    assert plan.tile_clusters.shape == (5, 6) and plan.tile_clusters.dtype == np.int32
    assert np.all(plan.b_tilde >= plan.tile_b)
    active = plan.tile_clusters >= 0
    assert np.all(np.any(plan.b_tilde > 0, axis=-1) == active)
    assert np.all(plan.b_tilde[active] <= plan.cluster_bounds[plan.tile_clusters[active]])
    assert 0.0 <= plan.skipped_fraction < 1.0
    assert np.all(plan.cluster_bounds <= bounds.b + 1e-12)
    assert set(plan.seconds) == {"aabbs", "inverse_bounds", "clusters"}
