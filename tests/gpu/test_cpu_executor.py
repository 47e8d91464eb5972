"""CPU executor (gpu.cpu): minimal warps, occlusion, tiles, stack, aggregation (paper §5.3, §5.4).

All inputs are built by hand (no planner): small LDIs, flow models in cardinal form whose pilots
make the interpolant exactly linear, and plans with their stack ops from the parent array.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flowschema.domain import SampleDomain
from gpu import executor as ex
from gpu.cpu import CpuExecutor, replay, sample_state, warmup
from usd_plugin.errors import MinwarpError
from tests.gpu_builders import (LENS, TIME, chain_plan, environment_scene, linear_flow, make_ldi, make_plan,
                                rgb_weight_scene, shadow_slide_scene, square_scene, three_cluster_plan)

# --- builders ------------------------------------------------------------------------------------


def record(**options):
    """A CpuExecutor and the list its on_sample callback fills with copies of every step."""
    states = []

    def keep(st):
        states.append(dict(i=st.index, nnf=st.nnf.copy(), depth=st.depth.copy(), flow=st.flow.copy(),
                           mag=st.magnification.copy(), rgb=st.rgb.copy(), defined=st.defined.copy(),
                           covered=st.covered.copy(), pick_layer=st.pick_layer.copy(), pick_src=st.pick_src.copy(),
                           pick_ldi=st.pick_ldi_layer(), active=st.active.copy(), scene=st.scene))

    return CpuExecutor(on_sample=keep, **options), states


def expected_images(states, plan):
    """Aggregation by hand from the per-sample images (straight RGB): (n_o, H, W, 4)."""
    a = plan.aggregation_dense()
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=-1)
    n_o = a.shape[1]
    h, w = states[0]["defined"].shape
    num = np.zeros((n_o, h, w, 3))
    den = np.zeros((n_o, h, w, 3))
    cov = np.zeros((n_o, h, w))
    for st in states:
        d = st["defined"][..., None].astype(np.float64)
        for o in range(n_o):
            num[o] += a[st["i"], o] * d * st["rgb"]
            den[o] += a[st["i"], o] * d
            cov[o] += a[st["i"], o].mean() * (st["defined"] * st["covered"])
    premult = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    dm = den.mean(-1)
    alpha = np.divide(cov, dm, out=np.zeros_like(cov), where=dm > 0)
    rgb = np.divide(premult, alpha[..., None], out=np.zeros_like(premult), where=alpha[..., None] > 0)
    return np.concatenate([rgb, alpha[..., None]], axis=-1)




# --- tests ---------------------------------------------------------------------------------------


def test_identity_flow_gives_the_ldi_front_colour_exactly():
    rng = np.random.default_rng(3)
    h, w = 24, 20
    depth = np.full((2, h, w), np.inf, np.float32)
    depth[0, :, 5:] = 4.0
    depth[1, :, :15] = 9.0  # behind layer 0 on 5..14; alone on 0..4 (sorting moves it)
    depth[0, :2, :] = np.inf
    depth[1, :2, :] = np.inf  # two empty rows: alpha 0
    color = rng.random((2, h, w, 3)).astype(np.float32)
    e = np.full((2, h, w, 1, 3), 3.0, np.float32)
    v = (rng.random((2, h, w, 1)) > 0.3).astype(np.float32)
    albedo = rng.random((2, h, w, 3)).astype(np.float32)
    lit_color = (albedo / np.pi * e[..., 0, :] * v).astype(np.float32)
    front = np.where(np.isfinite(depth[0])[..., None], 0, 1)
    for ldi in (make_ldi(color, depth), make_ldi(lit_color, depth, albedo, e, v, shading="lit", kinds=("rect",))):
        flow = linear_flow(TIME, depth, [np.zeros((2, h, w, 3), np.float32)])
        plan = chain_plan(TIME, np.arange(5) / 8.0, tile_size=8, clusters=np.zeros((3, 3)), updates=np.ones((5, 1)))
        executor, states = record()
        out = executor.replay(ldi, flow, plan)["beauty"]
        ident = states[0]["scene"].identity_nnf
        for st in states:
            assert np.array_equal(st["nnf"], ident)
        want = np.take_along_axis(ldi.color, front[None], axis=0)[0]
        covered = np.isfinite(depth).any(axis=0)
        assert np.array_equal(out[..., :3][covered], want[covered])
        assert np.array_equal(out[..., 3], covered.astype(np.float32))
        assert np.all(out[~covered] == 0)


def test_translation_chain_shifts_by_n_without_accumulating_error():
    h, w, n = 16, 40, 7
    rng = np.random.default_rng(1)
    color = rng.random((1, h, w, 3)).astype(np.float32)
    depth = np.full((1, h, w), 6.0, np.float32)
    off = np.zeros((1, h, w, 3), np.float32)
    off[..., 0] = 8.0  # 1 px per step of 1/8
    flow = linear_flow(TIME, depth, [off])
    plan = chain_plan(TIME, np.arange(n) / 8.0)
    executor, states = record()
    stats = {}
    out = executor.replay(make_ldi(color, depth), flow, plan, stats=stats)["beauty"]
    yy, xx = np.mgrid[0:h, 0:w]
    for st in states:
        i = st["i"]
        src = st["nnf"][0]
        inside = xx >= i
        assert np.array_equal(src[inside], (yy * w + xx - i)[inside])
        assert np.all(src[~inside] == -1)  # disoccluded at the left border: undefined
        assert np.array_equal(st["rgb"][inside], color[0][yy[inside], xx[inside] - i])
    # renormalised over the samples where each pixel is defined; alpha = fraction defined
    num = np.zeros((h, w, 3))
    cnt = np.zeros((h, w))
    for i in range(n):
        ok = xx >= i
        num[ok] += color[0][yy[ok], xx[ok] - i]
        cnt[ok] += 1
    assert np.allclose(out[..., :3], num / cnt[..., None], atol=1e-6)
    assert np.allclose(out[..., 3], 1.0, atol=1e-7)
    assert stats["steps"] == n and stats["tile_searched_fraction"] == 1.0


def test_environment_counts_as_empty_and_holes_are_renormalised():
    ldi, flow, plan, x0, x1 = environment_scene()
    n = plan.n_samples
    executor, states = record()
    out = executor.replay(ldi, flow, plan)["beauty"]
    scene = states[0]["scene"]
    assert scene.escapes[:, :x1].all() and not scene.escapes[:, x1:x1 + 8].any() and scene.escapes[:, x1 + 8:].all()
    for x in range(x0, x0 + 8 + n - 1):
        # over empty space: alpha = the fraction of samples the square covers x, RGB the square's
        frac = sum(x0 + i <= x < x0 + 8 + i for i in range(n)) / n
        assert np.allclose(out[:, x, 3], frac, atol=1e-6), x
        assert np.allclose(out[:, x, :3], (0.9, 0.2, 0.1), atol=1e-6)
    for st in states[1:]:
        i = st["i"]
        assert st["defined"][:, x0:x0 + i].all() and not st["covered"][:, x0:x0 + i].any()  # environment
        assert not st["defined"][:, x1:x1 + i].any()  # a disocclusion the LDI did not capture
    # the disocclusion is left out: the right square's trail keeps alpha 1 and the square's colour
    assert np.allclose(out[:, x1:, 3], 1.0, atol=1e-6)
    assert np.allclose(out[:, x1:x1 + 8, :3], (0.9, 0.2, 0.1), atol=1e-6)
    premult = CpuExecutor(premultiplied=True).replay(ldi, flow, plan)["beauty"]
    assert np.allclose(premult[..., :3], out[..., :3] * out[..., 3:], atol=1e-6)



def test_subpixel_fetch_follows_the_local_inverse_of_the_flow():
    h, w, n = 12, 32, 6
    yy, xx = np.mgrid[0:h, 0:w]
    color = np.stack([0.02 * xx, 0.05 * yy, 0.3 + 0 * xx], axis=-1)[None].astype(np.float32)
    depth = np.full((1, h, w), 6.0, np.float32)
    off = np.zeros((1, h, w, 3), np.float32)
    off[..., 0] = 6.0  # 0.75 px per step
    flow = linear_flow(TIME, depth, [off])
    plan = chain_plan(TIME, np.arange(n) / 8.0)
    executor, states = record()
    executor.replay(make_ldi(color, depth), flow, plan)
    for st in states:
        shift = 0.75 * st["i"]
        ok = xx >= math.ceil(shift) + 1
        assert np.all(st["defined"][xx >= math.ceil(shift)])
        assert np.allclose(st["rgb"][..., 0][ok], (0.02 * (xx - shift))[ok], atol=2e-6)
        assert np.allclose(st["rgb"][..., 1][ok], (0.05 * yy)[ok], atol=2e-6)
        ref, _ = ex.forward_splat_reference(st["flow"], st["mag"], st["scene"].valid)
        assert np.array_equal(st["nnf"], ref)  # integer NNF = brute-force optimum
    nearest = CpuExecutor(subpixel=False)
    assert nearest.subpixel is False


@pytest.mark.parametrize("sort", [True, False])
def test_occlusion_aware_search_matches_the_forward_splat_optimum(sort):
    ldi, inside, bg, fg = square_scene()
    h, w = inside.shape
    off0 = np.zeros((2, h, w, 3), np.float32)
    off0[0, ..., 0] = np.where(inside, 8.0, 0.0)  # the square moves right 1 px per 1/8, background stays
    flow = linear_flow(TIME, ldi.depth, [off0])
    steps = [0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0]  # right and back: the uncovered background must come back
    plan = chain_plan(TIME, np.asarray(steps) / 8.0)
    executor, states = record(sort_layers=sort)
    executor.replay(ldi, flow, plan)
    yy, xx = np.mgrid[0:h, 0:w]
    ys, xs = np.nonzero(inside)
    for st, n in zip(states, steps):
        scene = st["scene"]
        # per-layer NNFs against the brute force on the same (sorted) layers
        ref, _ = ex.forward_splat_reference(st["flow"], st["mag"], scene.valid)
        either = (ref >= 0) | (st["nnf"] >= 0)
        assert np.mean(ref[either] == st["nnf"][either]) > 0.999
        # the picked LDI pixel against a z-buffered splat of every LDI pixel (original layers)
        f = flow.evaluate(plan.samples[st["i"]], dtype=np.float32)
        assert np.all(st["mag"][scene.valid] == np.float32(ex.M_MIN))  # a rigid shift: the pixel's own footprint
        ref_nnf, _ = ex.forward_splat_reference(f, np.full(f.shape[:3], ex.M_MIN, np.float32), flow.valid)
        ref_layer, ref_src = ex.pick_layers(f, ref_nnf, range(2))
        defined = ref_layer >= 0
        assert np.array_equal(defined, st["defined"])
        agree = (ref_layer == st["pick_ldi"]) & (ref_src == st["pick_src"])
        assert np.mean(agree[defined]) > 0.999
        # the square sits n px to the right; the strip it uncovered comes from LDI layer 1
        moved = np.zeros_like(inside)
        moved[ys, xs + n] = True
        strip = inside & ~moved
        assert np.all(st["pick_ldi"][strip] == 1)
        assert np.array_equal(st["rgb"][strip], bg[strip])
        assert np.array_equal(st["rgb"][moved], fg[yy[moved], xx[moved] - n])
        assert np.array_equal(st["rgb"][~inside & ~moved], bg[~inside & ~moved])
    assert np.array_equal(states[-1]["nnf"], states[0]["nnf"])  # back at s = 0: the root NNF again


def _tile_scene():
    h = w = 64
    ldi, inside, bg, fg = square_scene(h, w, box=(8, 20, 6, 18), seed=5)
    off = np.zeros((2, h, w, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 8.0, 0.0)
    return ldi, linear_flow(TIME, ldi.depth, [off])


def test_tile_skipping_keeps_root_and_parent_nnfs_and_the_image():
    ldi, flow = _tile_scene()
    n = 6
    # 4 x 4 tiles of 16 px: the square moves in the top-left 2 x 2 tiles (cluster 0, updates each
    # step); the right half never moves (-1 and cluster 1, never updating); the bottom-left is
    # static and updates every other step (cluster 2)
    plan = three_cluster_plan(n)
    clusters, updates = plan.tile_clusters, plan.cluster_updates
    skipping, states = record()
    stats = {}
    out = skipping.replay(ldi, flow, plan, stats=stats)["beauty"]
    full, states_full = record(skip_tiles=False)
    out_full = full.replay(ldi, flow, plan)["beauty"]
    root = states[0]["nnf"]
    never = np.kron(clusters < 0, np.ones((16, 16))).astype(bool) | np.kron(clusters == 1, np.ones((16, 16))).astype(bool)
    every_other = np.kron(clusters == 2, np.ones((16, 16))).astype(bool)
    for prev, st in zip(states, states[1:]):
        assert np.array_equal(st["nnf"][:, never], root[:, never])
        if not updates[st["i"], 2]:
            assert np.array_equal(st["nnf"][:, every_other], prev["nnf"][:, every_other])
        want_active = (clusters == 0) | ((clusters == 2) & bool(updates[st["i"], 2]))
        assert np.array_equal(st["active"].astype(bool), want_active)
    # the flow is zero outside the square's tiles: skipping changes nothing
    assert np.array_equal(out, out_full)
    for a, b in zip(states, states_full):
        assert np.array_equal(a["nnf"], b["nnf"])
    want = (4 * (n - 1) + 4 * len(range(2, n, 2))) / (16 * (n - 1))
    assert stats["tile_searched_fraction"] == pytest.approx(want)


def _lens_tree():
    # pre-order of a branching tree in units of 1/8 (lens_u, lens_v)
    samples = np.array([(0, 0), (1, 0), (2, 0), (3, 0), (2, 1), (2, 2), (1, -1), (-1, 0), (-1, -1), (-2, -1)], float) / 8
    parent = [-1, 0, 1, 2, 2, 4, 1, 0, 7, 8]
    return samples, parent


def _lens_scene():
    ldi, inside, bg, fg = square_scene(40, 40, box=(12, 26, 12, 28), seed=2)
    h, w = inside.shape
    ou = np.zeros((2, h, w, 3), np.float32)
    ov = np.zeros((2, h, w, 3), np.float32)
    ou[0, ..., 0] = np.where(inside, 8.0, 0.0)
    ov[0, ..., 1] = np.where(inside, 8.0, 0.0)
    ou[..., 2] = np.where(np.isfinite(ldi.depth), 0.4, 0.0)  # depth changes too
    return ldi, linear_flow(LENS, ldi.depth, [ou, ov])


def test_stack_tree_equals_recomputing_each_sample_along_its_path():
    ldi, flow = _lens_scene()
    samples, parent = _lens_tree()
    plan = make_plan(LENS, samples, parent)
    executor, states = record()
    stats = {}
    executor.replay(ldi, flow, plan, stats=stats)
    assert stats["nnf_sets_peak"] <= plan.max_stack_depth + 1
    for st in states:
        path = [st["i"]]
        while parent[path[-1]] >= 0:
            path.append(parent[path[-1]])
        path = path[::-1]
        chain, chain_states = record()
        chain.replay(ldi, flow, chain_plan(LENS, samples[path]))
        last = chain_states[-1]
        assert np.array_equal(last["nnf"], st["nnf"])
        assert np.array_equal(last["rgb"], st["rgb"])
        assert np.array_equal(last["defined"], st["defined"])
    for i in (5, 8):  # the same through the public helper
        got = sample_state(ldi, flow, plan, i)
        assert got.index == i and np.array_equal(got.nnf, states[i]["nnf"]) and np.array_equal(got.rgb, states[i]["rgb"])
        assert np.array_equal(got.nnf_yx()[..., 0] * ldi.width + got.nnf_yx()[..., 1], np.where(got.nnf >= 0, got.nnf, -ldi.width - 1))


def test_aggregation_with_rgb_weights_renormalises_over_defined_pixels():
    ldi, flow, plan, _ = rgb_weight_scene()
    executor, states = record()
    out = executor.replay(ldi, flow, plan)
    want = expected_images(states, plan)
    for o, name in enumerate(("first", "second")):
        assert out[name].dtype == np.float32 and out[name].shape == ldi.depth.shape[1:] + (4,)
        assert np.allclose(out[name], want[o], atol=1e-6)
    # the left border is undefined in some samples: renormalised away (every root ray hits the
    # LDI's one surface, so nothing there is the environment)
    assert np.all(out["first"][..., 3] == 1.0)


def test_progressive_replay_gives_a_valid_image_close_to_the_full_one():
    ldi, flow = _lens_scene()
    samples, parent = _lens_tree()
    plan = make_plan(LENS, samples, parent)
    executor, states = record()
    full = executor.replay(ldi, flow, plan)["beauty"]
    quarter_exec, quarter_states = record()
    quarter = quarter_exec.replay(ldi, flow, plan, progressive=0.25)["beauty"]
    assert len(quarter_states) == math.ceil(0.25 * len(parent))
    assert np.all(np.isfinite(quarter)) and np.all((quarter[..., 3] >= 0) & (quarter[..., 3] <= 1))
    assert np.allclose(quarter, expected_images(quarter_states, make_plan(LENS, samples[:3], parent[:3]))[0], atol=1e-6)
    # defined pixels of the preview lie within the spread of the samples' images
    rgb = np.stack([st["rgb"] for st in states])
    dfn = np.stack([st["defined"] for st in states])
    lo = np.where(dfn[..., None], rgb, np.inf).min(axis=0)
    hi = np.where(dfn[..., None], rgb, -np.inf).max(axis=0)
    ok = quarter[..., 3] > 0
    assert np.all(quarter[..., :3][ok] >= lo[ok] - 1e-6) and np.all(quarter[..., :3][ok] <= hi[ok] + 1e-6)
    assert np.all((full[..., 3] > 0) >= ok)


def test_shadow_layer_moves_visibility_over_a_static_surface():
    h, w, n = 8, 32, 5
    ldi, flow, plan = shadow_slide_scene(h, w, n)
    xx = np.broadcast_to(np.arange(w), (h, w))
    executor, states = record()
    out = executor.replay(ldi, flow, plan)["beauty"]
    from planner.lights import elliptical_weight

    want = np.zeros((h, w, 3))
    for st in states:
        i = st["i"]
        v = np.where(xx >= i, (xx - i >= 12), xx >= 12).astype(np.float64)
        rad = 0.5 / np.pi * 2.0 * float(elliptical_weight(i / 8.0, 0.0)) * v
        assert np.allclose(st["rgb"], rad[..., None], atol=1e-6)
        want += rad[..., None] / n
    assert np.allclose(out[..., :3], want, atol=1e-6)


def test_executor_protocol_and_errors():
    warmup()
    assert isinstance(CpuExecutor(), ex.Executor) and CpuExecutor().name == "cpu"
    with pytest.raises(ValueError):
        CpuExecutor(search="nope")
    h, w = 8, 8
    depth = np.full((1, h, w), 5.0, np.float32)
    ldi = make_ldi(np.zeros((1, h, w, 3)), depth)
    flow = linear_flow(TIME, depth, [np.zeros((1, h, w, 3), np.float32)])
    plan = chain_plan(TIME, np.arange(3) / 8.0)
    bad = chain_plan(TIME, np.arange(3) / 8.0)
    bad.stack_pushes[1] = 0  # step 2's parent is not on the stack
    with pytest.raises(MinwarpError, match="stack"):
        replay(ldi, flow, bad)
    small = linear_flow(TIME, depth[:, :4], [np.zeros((1, 4, w, 3), np.float32)])
    with pytest.raises(MinwarpError, match="pixels"):
        replay(ldi, small, plan)
    with pytest.raises(MinwarpError, match="progressive"):
        replay(ldi, flow, plan, progressive=0.0)
    direct = replay(ldi, flow, plan, search="direct")["beauty"]
    assert np.all(direct[..., 3] == 1)


def test_layer_sorting_pushes_surfaces_back():
    cov = np.array([[[1, 0, 1]], [[1, 1, 0]], [[0, 0, 1]]], bool)  # (L=3, H=1, W=3)
    src = ex.sort_layers(cov)
    assert src[:, 0, 0].tolist() == [-1, 0, 1]
    assert src[:, 0, 1].tolist() == [-1, -1, 1]
    assert src[:, 0, 2].tolist() == [-1, 0, 2]
    assert ex.search_radius(1.0) == 1 and ex.search_radius(1.5) == 2 and ex.search_radius(0.5) == 1
    assert ex.n_progressive_steps(10, 0.25) == 3 and ex.n_progressive_steps(10, 1.0) == 10


def test_sorted_shadow_layers_follow_their_surface():
    # a lit square over a lit background; the shadow on the background slides far from the square
    ldi0, inside, bg, fg = square_scene(32, 40, box=(10, 22, 24, 36), seed=7)
    h, w = inside.shape
    xx = np.broadcast_to(np.arange(w), (h, w))
    cov = np.isfinite(ldi0.depth)
    vis = np.where(cov, 1.0, 0.0)[..., None].astype(np.float32)
    vis[0, :, 4:10, 0] = 0.0  # a shadow band on the background (layer 0), left of the square
    e = np.where(cov[..., None, None], 2.0, 0.0) * np.ones((2, h, w, 1, 3), np.float32)
    albedo = np.where(cov[..., None], 0.6, 0.0).astype(np.float32) * np.ones((2, h, w, 3), np.float32)
    color = (albedo / np.pi * e[..., 0, :] * vis).astype(np.float32)
    ldi = make_ldi(color, ldi0.depth, albedo, e, vis, shading="lit", kinds=("rect",))
    dom = SampleDomain(("light_u",))
    off = np.zeros((3, h, w, 3), np.float32)
    off[2, ..., 0] = np.where(inside, 0.0, 8.0)  # shadow:0:0 slides on the background only
    depth3 = np.concatenate([ldi.depth, ldi.depth[:1]])
    flow = linear_flow(dom, depth3, [off], sources=("surface:0", "surface:1", "shadow:0:0"))
    plan = chain_plan(dom, np.arange(5) / 8.0)
    sorted_exec, states = record(sort_layers=True)
    out_sorted = sorted_exec.replay(ldi, flow, plan)["beauty"]
    out_plain = replay(ldi, flow, plan, sort_layers=False)["beauty"]
    scene = states[0]["scene"]
    assert scene.sorted and scene.n_flow_layers == 4  # 2 surfaces + shadow layers of sorted layers 0 and 1
    assert scene.shadow_index[:, 0].tolist() == [2, 3]
    assert np.allclose(out_sorted, out_plain, atol=1e-6)
    last = states[-1]
    band = (xx >= 8) & (xx < 14) & ~inside  # the band moved 4 px right
    assert np.allclose(last["rgb"][band], 0.0, atol=1e-7)
    assert np.all(last["rgb"][(xx >= 4) & (xx < 8)] > 0.1)


def test_a_plan_read_from_a_file_reuses_the_compiled_kernels():
    import gpu.cpu as cpu

    ldi, flow, plan, _ = rgb_weight_scene()
    CpuExecutor().replay(ldi, flow, plan)
    for a in plan.aggregation:
        a.setflags(write=False)  # as flowschema.usd_io hands them out
    kernels = {n: k for n, k in vars(cpu).items() if hasattr(k, "signatures")}
    before = {n: len(k.signatures) for n, k in kernels.items()}
    CpuExecutor().replay(ldi, flow, plan)
    assert {n: len(k.signatures) for n, k in kernels.items()} == before  # no second compile


def test_splat_mode_is_a_z_splat_from_the_root():
    ldi, inside, bg, fg = square_scene(24, 32, box=(6, 14, 8, 16), seed=6)
    off = np.zeros((2, 24, 32, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 16.0, 0.0)  # the square: +2 px per 1/8 of time
    flow = linear_flow(TIME, ldi.depth, [off])
    plan = chain_plan(TIME, np.arange(4) / 8.0)
    executor, states = record(search="splat")
    out = executor.replay(ldi, flow, plan)["beauty"]
    ys, xs = np.nonzero(inside)
    last = states[-1]  # 6 px to the right; the square wins the z-test over the background it covers
    assert np.array_equal(last["pick_src"][ys, xs + 6], (ys * 32 + xs).astype(np.int32))
    assert np.array_equal(last["rgb"][ys, xs + 6], fg[ys, xs])
    assert np.isfinite(out).all() and np.all(last["active"] == 1)


def test_rays_that_saw_every_surface_escape_to_the_environment():
    h, w = 8, 12
    depth = np.full((1, h, w), 6.0, np.float32)  # one plane over the whole frame
    ldi = make_ldi(np.full((1, h, w, 3), 0.5, np.float32), depth)
    flow = linear_flow(TIME, depth, [np.zeros((1, h, w, 3), np.float32)])
    assert not ex.prepare(ldi, flow).escapes.any()  # an LDI that does not say its budget: no ray escapes
    ldi.extra["max_layers"] = 4  # rendered with 4 layers, one surface found: every ray passed it
    assert ldi.max_layers == 4 and ex.prepare(ldi, flow).escapes.all()
