"""GL executor (gpu.runtime) against the CPU executor (gpu.cpu) on the same hand-made cases.

NNFs must be identical (both compare candidate keys in double precision on the same float32
flow, sum the request in float32 in pilot order, and break ties to the smaller source index);
they may only differ where the GPU's double ``sqrt`` or a contracted multiply-add rounds a key
differently from the CPU's, which would flip a near-tie: allowed on < 1e-4 of the pixels, and
no such flip occurs on these scenes with Mesa llvmpipe. Images agree to float32 rounding
(the GL accumulators are float32, the CPU's float64).

Builders are minimal copies of those in test_cpu_executor.py (small LDIs, flow models in
cardinal form, plans with their stack ops from the parent array).
"""

from __future__ import annotations


import numpy as np
import pytest

from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from gpu import executor as ex
from gpu import runtime
from gpu.cpu import CpuExecutor
from gpu.runtime import GlExecutor
from usd_plugin.errors import MinwarpError
from tests.gpu_builders import (LENS, TIME, chain_plan, environment_scene, linear_flow, make_ldi, make_plan, pixel_root,
                                rgb_weight_scene, shadow_slide_scene, square_scene, three_cluster_plan)

#: fraction of pixels whose NNF entry may differ between GL and CPU (see the module docstring)
NNF_MISMATCH = 1e-4
#: per-sample image: float64 shading on both sides, rounded to float32
RGB_ATOL = 1e-6
#: aggregated outputs: float32 accumulators on the GPU
OUT_ATOL = 2e-6

# --- builders (copied from test_cpu_executor.py) -------------------------------------------------


def states_of(executor_cls, ctx=None, **options):
    got = []

    def keep(st):
        got.append(dict(i=st.index, nnf=st.nnf.copy(), depth=st.depth.copy(), flow=st.flow.copy(),
                        mag=st.magnification.copy(), rgb=st.rgb.copy(), defined=st.defined.copy(),
                        covered=st.covered.copy(), pick_layer=st.pick_layer.copy(), pick_src=st.pick_src.copy(),
                        active=st.active.copy()))

    kw = dict(ctx=ctx) if executor_cls is GlExecutor else {}
    return executor_cls(on_sample=keep, **kw, **options), got


def compare(ctx, ldi, flow, plan, progressive=1.0, **options):
    """Replay on both executors; assert the per-sample states and outputs agree. Returns
    (gl outputs, cpu outputs, gl stats)."""
    gl, gl_states = states_of(GlExecutor, ctx, **options)
    cpu, cpu_states = states_of(CpuExecutor, **options)
    gl_stats, cpu_stats = {}, {}
    out_gl = gl.replay(ldi, flow, plan, progressive=progressive, stats=gl_stats)
    out_cpu = cpu.replay(ldi, flow, plan, progressive=progressive, stats=cpu_stats)
    assert len(gl_states) == len(cpu_states) == ex.n_progressive_steps(plan.n_samples, progressive)
    for g, c in zip(gl_states, cpu_states):
        assert g["i"] == c["i"]
        assert np.array_equal(g["flow"], c["flow"])  # float32 request, same order of summation
        assert np.array_equal(g["mag"], c["mag"])
        assert np.array_equal(g["active"], c["active"])
        assert np.mean(g["nnf"] != c["nnf"]) < NNF_MISMATCH
        assert np.array_equal(g["nnf"], c["nnf"])  # observed: identical on every scene here
        same = g["nnf"] == c["nnf"]
        assert np.array_equal(g["depth"][same], c["depth"][same])
        assert np.array_equal(g["defined"], c["defined"]) and np.array_equal(g["covered"], c["covered"])
        assert np.array_equal(g["pick_layer"], c["pick_layer"]) and np.array_equal(g["pick_src"], c["pick_src"])
        assert np.allclose(g["rgb"], c["rgb"], atol=RGB_ATOL, rtol=0)
    assert out_gl.keys() == out_cpu.keys()
    for name in out_gl:
        assert out_gl[name].dtype == np.float32 and out_gl[name].shape == out_cpu[name].shape
        assert np.allclose(out_gl[name], out_cpu[name], atol=OUT_ATOL, rtol=0)
    for key in ("steps", "tiles_searched", "tiles_total", "nnf_sets_peak", "sorted_layers"):
        assert gl_stats[key] == cpu_stats[key]
    return out_gl, out_cpu, gl_stats


# --- tests ---------------------------------------------------------------------------------------


def test_identity_flow_lit_and_albedo_match_the_cpu(gl_ctx):
    rng = np.random.default_rng(3)
    h, w = 24, 20
    depth = np.full((2, h, w), np.inf, np.float32)
    depth[0, :, 5:] = 4.0
    depth[1, :, :15] = 9.0
    depth[:, :2, :] = np.inf
    color = rng.random((2, h, w, 3)).astype(np.float32)
    e = np.full((2, h, w, 1, 3), 3.0, np.float32)
    v = (rng.random((2, h, w, 1)) > 0.3).astype(np.float32)
    albedo = rng.random((2, h, w, 3)).astype(np.float32)
    lit_color = (albedo / np.pi * e[..., 0, :] * v).astype(np.float32)
    for ldi in (make_ldi(color, depth), make_ldi(lit_color, depth, albedo, e, v, shading="lit", kinds=("rect",))):
        flow = linear_flow(TIME, depth, [np.zeros((2, h, w, 3), np.float32)])
        plan = chain_plan(TIME, np.arange(5) / 8.0, tile_size=8, clusters=np.zeros((3, 3)), updates=np.ones((5, 1)))
        out, _, _ = compare(gl_ctx, ldi, flow, plan)
        covered = np.isfinite(depth).any(axis=0)
        assert np.array_equal(out["beauty"][..., 3], covered.astype(np.float32))


def test_translation_and_subpixel_chains_match_the_cpu(gl_ctx):
    h, w, n = 16, 40, 7
    yy, xx = np.mgrid[0:h, 0:w]
    color = np.stack([0.02 * xx, 0.05 * yy, 0.3 + 0 * xx], axis=-1)[None].astype(np.float32)
    depth = np.full((1, h, w), 6.0, np.float32)
    for speed in (8.0, 6.0):  # 1 px and 0.75 px per step
        off = np.zeros((1, h, w, 3), np.float32)
        off[..., 0] = speed
        flow = linear_flow(TIME, depth, [off])
        plan = chain_plan(TIME, np.arange(n) / 8.0)
        out, _, stats = compare(gl_ctx, make_ldi(color, depth), flow, plan)
        assert stats["executor"] == "gl" and stats["tile_searched_fraction"] == 1.0
    compare(gl_ctx, make_ldi(color, depth), flow, plan, subpixel=False)


@pytest.mark.parametrize("sort", [True, False])
@pytest.mark.parametrize("search", ["occlusion", "direct"])
def test_occlusion_scene_matches_the_cpu(gl_ctx, sort, search):
    ldi, inside, bg, fg = square_scene()
    h, w = inside.shape
    off0 = np.zeros((2, h, w, 3), np.float32)
    off0[0, ..., 0] = np.where(inside, 8.0, 0.0)
    flow = linear_flow(TIME, ldi.depth, [off0])
    steps = [0, 1, 2, 3, 4, 5, 4, 3, 2, 1, 0]
    plan = chain_plan(TIME, np.asarray(steps) / 8.0)
    compare(gl_ctx, ldi, flow, plan, sort_layers=sort, search=search)


def test_tile_skipping_matches_the_cpu_and_keeps_parent_tiles(gl_ctx):
    h = w = 64
    ldi, inside, bg, fg = square_scene(h, w, box=(8, 20, 6, 18), seed=5)
    off = np.zeros((2, h, w, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 8.0, 0.0)
    off[:, ..., 1] = np.where(np.isfinite(ldi.depth), 3.0, 0.0)  # everything drifts down a little too
    flow = linear_flow(TIME, ldi.depth, [off])
    n = 6
    plan = three_cluster_plan(n)
    _, _, stats = compare(gl_ctx, ldi, flow, plan)
    want = (4 * (n - 1) + 4 * len(range(2, n, 2))) / (16 * (n - 1))
    assert stats["tile_searched_fraction"] == pytest.approx(want)
    compare(gl_ctx, ldi, flow, plan, skip_tiles=False)


def _lens_case():
    ldi, inside, bg, fg = square_scene(40, 40, box=(12, 26, 12, 28), seed=2)
    h, w = inside.shape
    ou = np.zeros((2, h, w, 3), np.float32)
    ov = np.zeros((2, h, w, 3), np.float32)
    ou[0, ..., 0] = np.where(inside, 8.0, 0.0)
    ov[0, ..., 1] = np.where(inside, 8.0, 0.0)
    ou[..., 2] = np.where(np.isfinite(ldi.depth), 0.4, 0.0)
    samples = np.array([(0, 0), (1, 0), (2, 0), (3, 0), (2, 1), (2, 2), (1, -1), (-1, 0), (-1, -1), (-2, -1)], float) / 8
    parent = [-1, 0, 1, 2, 2, 4, 1, 0, 7, 8]
    return ldi, linear_flow(LENS, ldi.depth, [ou, ov]), samples, parent


def test_stack_tree_and_progressive_replay_match_the_cpu(gl_ctx):
    ldi, flow, samples, parent = _lens_case()
    plan = make_plan(LENS, samples, parent)
    _, _, stats = compare(gl_ctx, ldi, flow, plan)
    assert stats["nnf_sets_peak"] <= plan.max_stack_depth + 1
    compare(gl_ctx, ldi, flow, plan, progressive=0.25)


def test_reused_stack_buffers_with_skipped_tiles_hold_no_stale_data(gl_ctx):
    """A branching tree whose tiles skip differently per step: pooled NNF buffers are reused by
    later samples, so a tile copied instead of searched must come from the parent, not from the
    buffer's previous owner (the ping-pong pitfall)."""
    ldi, flow, samples, parent = _lens_case()
    n = len(parent)
    clusters = np.array([[0, 1, 1], [1, 0, 1], [0, 1, -1]])  # 3 x 3 tiles of 16 px over 40 x 40
    updates = np.zeros((n, 2), np.uint8)
    updates[::2, 0] = 1
    updates[1::3, 1] = 1
    plan = make_plan(LENS, samples, parent, tile_size=16, clusters=clusters, updates=updates)
    compare(gl_ctx, ldi, flow, plan)


def test_rgb_aggregation_weights_match_the_cpu(gl_ctx):
    ldi, flow, plan, _ = rgb_weight_scene()
    out, _, _ = compare(gl_ctx, ldi, flow, plan)
    assert np.allclose(out["first"][..., 3], 1.0, atol=OUT_ATOL)  # border disocclusions renormalised away
    prem = GlExecutor(ctx=gl_ctx, premultiplied=True).replay(ldi, flow, plan)["first"]
    assert np.allclose(prem[..., :3], out["first"][..., :3] * out["first"][..., 3:], atol=1e-6)


def test_environment_and_holes_match_the_cpu(gl_ctx):
    ldi, flow, plan, x0, x1 = environment_scene()
    out, _, _ = compare(gl_ctx, ldi, flow, plan)
    alpha = out["beauty"][..., 3]
    assert 0.0 < alpha[0, x0 + 8 + 3] < 1.0 and alpha[0, x1 + 3] == 1.0  # over empty space, over a hole


def test_shadow_layers_match_the_cpu(gl_ctx):
    # a shadow sliding over a static surface (disk light: elliptical sampling weights) ...
    compare(gl_ctx, *shadow_slide_scene())
    dom = SampleDomain(("light_u",))
    # ... and shadow layers of sorted layers (they follow their surface)
    ldi0, inside, bg, fg = square_scene(32, 40, box=(10, 22, 24, 36), seed=7)
    h, w = inside.shape
    cov = np.isfinite(ldi0.depth)
    vis = np.where(cov, 1.0, 0.0)[..., None].astype(np.float32)
    vis[0, :, 4:10, 0] = 0.0
    e = np.where(cov[..., None, None], 2.0, 0.0) * np.ones((2, h, w, 1, 3), np.float32)
    albedo = np.where(cov[..., None], 0.6, 0.0).astype(np.float32) * np.ones((2, h, w, 3), np.float32)
    color = (albedo / np.pi * e[..., 0, :] * vis).astype(np.float32)
    ldi = make_ldi(color, ldi0.depth, albedo, e, vis, shading="lit", kinds=("rect",))
    off = np.zeros((3, h, w, 3), np.float32)
    off[2, ..., 0] = np.where(inside, 0.0, 8.0)
    off[0, ..., 0] = np.where(inside, -4.0, 0.0)  # the square moves left over its shadowed background
    depth3 = np.concatenate([ldi.depth, ldi.depth[:1]])
    flow = linear_flow(dom, depth3, [off], sources=("surface:0", "surface:1", "shadow:0:0"))
    for sort in (True, False):
        compare(gl_ctx, ldi, flow, chain_plan(dom, np.arange(5) / 8.0), sort_layers=sort)


def _curved_case(h=32, w=40):
    """A non-linear flow: 9 scattered pilots over the lens, per-pixel offsets that bend, so the
    cardinal coefficients are general float64 numbers (not 0 / 1) and the float32 request sum
    and the Jacobian (with magnification above 1) are exercised."""
    rng = np.random.default_rng(11)
    ldi, inside, bg, fg = square_scene(h, w, box=(8, 22, 10, 26), seed=3)
    pilots = np.concatenate([np.zeros((1, 2)), rng.uniform(-1, 1, (8, 2))])
    yy, xx = np.mgrid[0:h, 0:w]
    valid = np.isfinite(ldi.depth)
    weights = np.zeros((2, h, w, 9, 3), np.float32)
    for k in range(1, 9):
        u, v = pilots[k]
        zoom = 1.0 + 0.3 * u
        weights[..., k, 0] = (zoom - 1) * (xx - w / 2) + 2.5 * u * np.where(inside, 1.0, 0.2)
        weights[..., k, 1] = (zoom - 1) * (yy - h / 2) + 2.5 * v * np.where(inside, 1.0, 0.2) + 0.02 * xx * u * v
        weights[..., k, 2] = 0.3 * u
    weights = np.where(valid[..., None, None], weights, 0).astype(np.float32)
    flow = FlowModel(domain=LENS, pilots=pilots, root=pixel_root(ldi.depth), weights=weights, valid=valid,
                     kernel_scale=4.0)
    samples = np.array([(0, 0), (0.2, 0.1), (0.4, 0.15), (0.55, 0.3), (0.3, -0.2), (-0.2, 0.1), (-0.45, 0.3)])
    parent = [-1, 0, 1, 2, 1, 0, 5]
    return ldi, flow, make_plan(LENS, samples, parent)


def test_curved_flow_with_pilot_chunks_matches_the_cpu(gl_ctx, monkeypatch):
    ldi, flow, plan = _curved_case()
    _, _, stats = compare(gl_ctx, ldi, flow, plan)
    assert stats["pilot_chunks"] == 1
    # pilot offsets split into chunks of 2 pilots (as a large image would be under the buffer cap)
    h, w = ldi.height, ldi.width
    monkeypatch.setattr(runtime, "WEIGHT_CHUNK_BYTES", 2 * h * w * 12)
    _, _, stats = compare(gl_ctx, ldi, flow, plan)
    assert stats["pilot_chunks"] == 5
    with pytest.raises(MinwarpError, match="MiB"):  # a buffer over the cap is a clear error
        monkeypatch.setattr(runtime, "MAX_BUFFER_BYTES", 1024)
        GlExecutor(ctx=gl_ctx).replay(ldi, flow, plan)


def test_two_dimensional_dispatch_of_large_images_matches_the_cpu(gl_ctx, monkeypatch):
    """Images whose passes need more than 65535 work groups lay them out in (x, y); forced here
    with 7 groups per row on a small image (tiles and pixels past the end are skipped)."""
    monkeypatch.setattr(runtime, "MAX_GROUPS", 7)
    assert runtime._Replay._grid(64 * 7 * 3 + 1) == (7, 4)
    ldi, flow, plan = _curved_case(24, 40)
    compare(gl_ctx, ldi, flow, plan)
    h = w = 64
    ldi, inside, bg, fg = square_scene(h, w, box=(8, 20, 6, 18), seed=5)
    off = np.zeros((2, h, w, 3), np.float32)
    off[0, ..., 0] = np.where(inside, 8.0, 0.0)
    clusters = np.array([[0, 0, -1, 1], [0, 0, -1, 1], [2, 2, -1, 1], [2, 2, -1, 1]])
    updates = np.zeros((4, 3), np.uint8)
    updates[:, 0] = 1
    compare(gl_ctx, ldi, linear_flow(TIME, ldi.depth, [off]),
            chain_plan(TIME, np.arange(4) / 8.0, tile_size=16, clusters=clusters, updates=updates))


def test_protocol_renderer_and_errors(gl_ctx):
    g = GlExecutor(ctx=gl_ctx)
    assert isinstance(g, ex.Executor) and g.name == "gl"
    assert "GL" in g.renderer()
    with pytest.raises(ValueError):
        GlExecutor(search="nope")
    h, w = 8, 8
    depth = np.full((1, h, w), 5.0, np.float32)
    ldi = make_ldi(np.zeros((1, h, w, 3)), depth)
    flow = linear_flow(TIME, depth, [np.zeros((1, h, w, 3), np.float32)])
    plan = chain_plan(TIME, np.arange(3) / 8.0)
    bad = chain_plan(TIME, np.arange(3) / 8.0)
    bad.stack_pushes[1] = 0
    with pytest.raises(MinwarpError, match="stack"):
        g.replay(ldi, flow, bad)
    with pytest.raises(MinwarpError, match="progressive"):
        g.replay(ldi, flow, plan, progressive=0.0)
    stats = {}
    out = g.replay(ldi, flow, plan, stats=stats)["beauty"]
    assert np.all(out[..., 3] == 1)
    assert stats["timed_with_finish"] and stats["renderer"] == g.renderer()
    assert all(stats[f"{k}_ms_per_sample"] >= 0 for k in ("request", "search", "shade", "aggregate"))


def test_no_egl_is_one_clear_error(monkeypatch):
    import moderngl

    from gpu.context import create_context

    def fail(**kw):
        raise Exception("eglGetDisplay failed")  # noqa: TRY002 - glcontext's own kind

    monkeypatch.setattr(moderngl, "create_standalone_context", fail)
    with pytest.raises(MinwarpError, match=r"^no EGL / OpenGL 4.3 context available: eglGetDisplay failed$"):
        create_context()


def test_point_splat_mode_matches_the_cpu_and_leaves_holes_under_magnification(gl_ctx):
    ldi, inside, bg, fg = square_scene(32, 40, box=(8, 20, 10, 24), seed=4)
    h, w = 32, 40
    off = np.zeros((2, h, w, 3), np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    stretch = 8.0 * (xx - w / 2) / w  # the background: stretched by 1.1 x at s = 1/2
    off[0, ..., 0] = np.where(inside, 8.0, stretch)  # the square: +1 px per 1/8 of time
    off[1, ..., 0] = stretch
    flow = linear_flow(TIME, ldi.depth, [off])
    plan = chain_plan(TIME, np.arange(5) / 8.0)
    out, _, _ = compare(gl_ctx, ldi, flow, plan, search="splat")
    gl, states = states_of(GlExecutor, gl_ctx, search="splat")
    gl.replay(ldi, flow, plan)
    last = states[-1]
    # the square shifted by 4 px exactly; the stretched back layer has pixels nothing landed on
    ys, xs = np.nonzero(inside)
    assert np.array_equal(last["nnf"][0][ys, xs + 4], (ys * w + xs).astype(np.int32))
    assert np.any(last["nnf"][1][:, w // 2:w - 3] < 0)  # holes: no source landed there
