"""The tile pass of the CPU executor (gpu.warp) against the per-pixel kernels of gpu.cpu.

The scattered search must give the gather's NNF (gpu.cpu._search, the form of paper Alg. 2 and
of search.glsl) bit for bit at every radius, also where nothing is accepted (disocclusions),
and requesting only the flow a step reads must not change a pixel of the result.
"""

from __future__ import annotations

import numpy as np
import pytest

from gpu import cpu
from gpu import executor as ex
from gpu.cpu import CpuExecutor
from tests.gpu_builders import TIME, chain_plan, linear_flow, make_ldi, make_plan


def _rough_scene(h=40, w=44, seed=3, amplitude=1.0):
    """Two layers: a noisy near surface with holes, a sparse far one; flow offsets that change
    from pixel to pixel (folds, magnification, disocclusions)."""
    rng = np.random.default_rng(seed)
    depth = np.full((2, h, w), np.inf, np.float32)
    depth[0] = np.where(rng.random((h, w)) < 0.85, 5.0 + rng.random((h, w)), np.inf)
    depth[1] = np.where(rng.random((h, w)) < 0.3, 12.0 + rng.random((h, w)), np.inf)
    color = rng.random((2, h, w, 3)).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    off = np.zeros((2, h, w, 3), np.float32)
    off[0, ..., 0] = 8.0 * np.sin(xx / 5.0) + 4.0 * (xx > w // 2) + rng.normal(0, 1.5, (h, w))
    off[0, ..., 1] = 6.0 * np.cos(yy / 7.0) + rng.normal(0, 1.5, (h, w))
    off[1, ..., 0] = -6.0 + rng.normal(0, 1.0, (h, w))
    off *= amplitude
    return make_ldi(color, depth), linear_flow(TIME, depth, [off])


def _record(**options):
    got = []
    ex_ = CpuExecutor(on_sample=lambda st: got.append((st.index, st.parent, st.nnf.copy(), st.depth.copy(),
                                                         st.flow.copy(), st.magnification.copy())), **options)
    return ex_, got


@pytest.mark.parametrize("p,search", [(1.0, "occlusion"), (2.0, "occlusion"), (3.0, "occlusion"), (2.0, "direct")])
def test_scattered_search_equals_the_gather(p, search):
    ldi, flow = _rough_scene()
    plan = chain_plan(TIME, np.arange(6) * p / 8.0, p=p)
    executor, states = _record(search=search)
    executor.replay(ldi, flow, plan)
    h, w = ldi.height, ldi.width
    by_index = {s[0]: s for s in states}
    radius = ex.search_radius(p)
    checked = 0
    for i, parent, nnf, depth, f, m in states[1:]:
        _, _, pnnf, pdepth, _, _ = by_index[parent]
        n_f = nnf.shape[0]
        cand = np.concatenate([f, m[..., None]], axis=-1).reshape(n_f, h * w, 4)
        want = np.empty((n_f, h * w), np.int32)
        want_depth = np.empty((n_f, h * w), np.float32)
        active = np.ones((-(-h // 16), -(-w // 16)), np.uint8)
        cpu._search(cand, pnnf.reshape(n_f, -1), pdepth.reshape(n_f, -1), want, want_depth, active, h, w, 16,
                    radius, cpu.SEARCH_MODES.index(search), ex.DISTANCE_WEIGHT)
        assert np.array_equal(nnf.reshape(n_f, -1), want)
        assert np.array_equal(depth.reshape(n_f, -1), want_depth)
        checked += int(np.sum(want < 0) > 0 and np.sum(want >= 0) > 0)
    assert checked == len(states) - 1  # every step has both found and undefined entries


def test_requesting_only_what_a_step_reads_changes_nothing():
    ldi, flow = _rough_scene(128, 128, seed=5, amplitude=0.25)
    n = 9
    clusters = np.full((8, 8), -1, np.int32)
    clusters[:2, :2] = 0
    clusters[:2, 2] = 1
    clusters[2, :2] = 2
    updates = np.zeros((n, 3), np.uint8)
    updates[:, 0] = 1
    updates[::2, 1] = 1
    updates[::3, 2] = 1
    samples = np.array([0, 1, 2, 3, 2, 1, -1, -2, -1], float) / 8.0
    parent = [-1, 0, 1, 2, 2, 0, 0, 6, 6]
    plan = make_plan(TIME, samples, parent, tile_size=16, clusters=clusters, updates=updates)
    stats = {}
    lean = CpuExecutor(premultiplied=True).replay(ldi, flow, plan, stats=stats)["beauty"]
    full_executor, states = _record(premultiplied=True)  # on_sample: the whole flow is requested
    full = full_executor.replay(ldi, flow, plan)["beauty"]
    assert 0.0 < stats["requested_fraction"] < 1.0
    assert np.array_equal(lean, full)
    assert np.all(states[-1][2][:, 64:, 64:] == states[0][2][:, 64:, 64:])  # cluster -1: the root NNF


def _sparse_back_layers(h=64, w=64, n_layers=3, seed=7):
    """A dense front layer and back layers with a few pixels in two tiles that are not neighbours
    (tiles (0, 0) and (2, 2) of 16 px): the bounding box of a back layer's sources around tile
    (1, 1) spans tiles where that layer is empty."""
    rng = np.random.default_rng(seed)
    depth = np.full((n_layers, h, w), np.inf, np.float32)
    depth[0] = np.where(rng.random((h, w)) < 0.9, 5.0 + rng.random((h, w)), np.inf)
    for k in range(1, n_layers):
        depth[k, 12:16, 12:16] = 10.0 + k
        depth[k, 32:35, 32:36] = 10.0 + k
    color = rng.random((n_layers, h, w, 3)).astype(np.float32)
    off = np.zeros((n_layers, h, w, 3), np.float32)
    off[..., 0] = 3.0 + rng.normal(0, 0.5, (n_layers, h, w))
    off[..., 1] = -2.0 + rng.normal(0, 0.5, (n_layers, h, w))
    return make_ldi(color, depth), linear_flow(TIME, depth, [off])


def test_empty_layer_tiles_are_not_requested(monkeypatch):
    from gpu import warp

    ldi, flow = _sparse_back_layers()
    plan = make_plan(TIME, np.arange(6) / 8.0, np.arange(-1, 5), clusters=np.zeros((4, 4)),
                     updates=np.ones((6, 1)))  # 16 px tiles, all updating at every step
    requested = []
    real = warp.request_tiles

    def spy(pairs, *args):
        requested.append(pairs.copy())
        return real(pairs, *args)

    monkeypatch.setattr(warp, "request_tiles", spy)
    lean = CpuExecutor(premultiplied=True).replay(ldi, flow, plan)["beauty"]
    monkeypatch.setattr(warp, "request_tiles", real)
    full = CpuExecutor(premultiplied=True, on_sample=lambda st: None).replay(ldi, flow, plan)["beauty"]
    np.testing.assert_array_equal(lean, full)  # the full request (on_sample) gives the same image

    scene = ex.prepare(ldi, flow)
    occupied = scene.valid.reshape(scene.n_flow_layers, 4, 16, 4, 16).any(axis=(2, 4)).reshape(scene.n_flow_layers, -1)
    pairs = np.concatenate(requested)
    assert len(requested) == plan.n_samples - 1 and pairs.size
    assert np.all(occupied[pairs[:, 0], pairs[:, 1]])  # no (layer, tile) pair without a valid pixel
    sparse = np.nonzero(occupied.sum(axis=1) == 2)[0]  # the back layers (sorted: in front of the dense one)
    assert sparse.size == 2
    back = pairs[np.isin(pairs[:, 0], sparse)]
    assert back.shape[0] > 0 and set(back[:, 1].tolist()) <= {0, 10}  # only their two tiles


def test_a_frame_of_mostly_empty_layers_replays_on_one_thread():
    import numba

    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    # 6 layers of 128^2: frame x LDI layers x flow layers = 589,824 (the old count), but only
    # 128^2 / 4 + 5 x 24 valid pixel-layers: the work of a small frame
    h = w = 128
    depth = np.full((6, h, w), np.inf, np.float32)
    depth[0, :64, :64] = 5.0
    for k in range(1, 6):
        depth[k, 10:14, 10 + k: 16 + k] = 10.0 + k
    off = np.zeros((6, h, w, 3), np.float32)
    off[..., 0] = 1.0
    ldi, flow = make_ldi(np.ones((6, h, w, 3), np.float32), depth), linear_flow(TIME, depth, [off])
    plan = chain_plan(TIME, np.arange(3) / 8.0, p=1.0)
    assert cpu.occupied_work(ex.prepare(ldi, flow)) == 64 * 64 + 5 * 24 <= cpu.SMALL_WORK
    before = numba.get_num_threads()
    seen = []
    try:
        numba.set_num_threads(2)
        CpuExecutor(on_step=lambda done: seen.append(numba.get_num_threads())).replay(ldi, flow, plan)
        assert seen and set(seen) == {1}
        assert numba.get_num_threads() == 2  # restored after the replay
        big = np.where(np.isfinite(depth), depth, 7.0).astype(np.float32)[:1]  # one full layer of 128^2
        ldi1 = make_ldi(np.ones((1, h, w, 3), np.float32), big)
        flow1 = linear_flow(TIME, big, [off[:1]])
        assert cpu.occupied_work(ex.prepare(ldi1, flow1)) > cpu.SMALL_WORK
        seen.clear()
        CpuExecutor(on_step=lambda done: seen.append(numba.get_num_threads())).replay(ldi1, flow1, plan)
        assert set(seen) == {2}
    finally:
        numba.set_num_threads(before)
