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
