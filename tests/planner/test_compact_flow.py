"""Compact flow model (issue 10 item 3): the fit streams pilot batches into offsets of the
precision the side-car stores (half by default), in float64 chunks, and gives the values of the
whole-array fit; its memory is measured with tracemalloc against that whole-array layout."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import examples
from planner import flowmodel as fm
from planner.rbf import pilot_offsets


@pytest.fixture(scope="module")
def shot_inputs(tmp_path_factory):
    from planner.domain import build_domain
    from planner.effects import resolve_effects
    from planner.flow.compose import FlowContext
    from planner.ldi import render_ldi
    from tools.shot import Shot

    path = examples.SHOTS["dancing_dummies"].author(tmp_path_factory.mktemp("dd") / "dancing_dummies.usda")
    shot = Shot.open(path)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    domain = build_domain(effects)
    ldi = render_ldi(shot.snapshot(effects.root_time), 64, 48, 3, "albedo", shot.frame, str(path))
    return ldi, domain, FlowContext(shot, effects.shutter)


def whole_array_fit(ldi, domain, ctx, k=fm.DEFAULT_PILOTS):
    """The fit as it was before streaming: every pilot's float64 flow at once, float64 offsets
    of the valid pixels, then float32 (the reference layout of the memory and value tests)."""
    pilots = fm.pilot_samples(domain.n_d, k)
    flows = fm.pilot_flows(ldi, domain, pilots, ctx, fm.flow_layer_sources(ldi, []))
    root = flows[0]
    valid = np.all(np.isfinite(flows), axis=(0, -1))
    offsets = np.zeros(root.shape[:3] + (pilots.shape[0], 3))
    offsets[valid] = pilot_offsets(flows[:, valid], root[valid])
    return np.where(valid[..., None], root, 0.0).astype(np.float32), offsets.astype(np.float32), valid


def test_streamed_chunked_fit_equals_the_whole_array_fit(shot_inputs, monkeypatch):
    ldi, domain, ctx = shot_inputs
    root, weights, valid = whole_array_fit(ldi, domain, ctx)
    assert 0 < valid.sum() < valid.size  # empty back-layer pixels are part of the test
    monkeypatch.setattr(fm, "MAX_BATCH_BYTES", 1)  # one pilot per batch
    monkeypatch.setattr(fm, "FIT_CHUNK", 97)  # chunks that do not divide the frame
    m = fm.build_flow_model(ldi, domain, ctx, precision="float").model
    assert m.weights.dtype == np.float32
    np.testing.assert_array_equal(m.root, root)
    np.testing.assert_array_equal(m.weights, weights)
    np.testing.assert_array_equal(m.valid, valid)


def test_half_model_holds_the_float_model_rounded_to_half(shot_inputs):
    ldi, domain, ctx = shot_inputs
    half = fm.build_flow_model(ldi, domain, ctx).model  # the default precision
    full = fm.build_flow_model(ldi, domain, ctx, precision="float").model
    assert half.weights.dtype == np.float16 and half.root.dtype == np.float32
    np.testing.assert_array_equal(half.weights, full.weights.astype(np.float16))  # what a half side-car stores
    np.testing.assert_array_equal(half.root, full.root)
    k = half.n_pilots
    per_pixel = (half.root.nbytes + half.weights.nbytes + half.valid.nbytes) / half.valid.size
    assert per_pixel == 12 + 2 * 3 * k + 1  # float32 root, half offsets, bool flag
    assert per_pixel < 0.55 * (full.root.nbytes + full.weights.nbytes + full.valid.nbytes) / full.valid.size


def test_an_offset_beyond_the_half_range_keeps_the_model_float32():
    flows = np.zeros((3, 1, 2, 2, 3))
    flows[2, 0, 1, 1, 0] = 1e5  # 100000 px: beyond float16's 65504
    with pytest.raises(fm._HalfOverflow):
        fm._fit_offsets(iter([(0, flows)]), 3, np.float16)
    root, w, valid, _ = fm._fit_offsets(iter([(0, flows[:1]), (1, flows[1:])]), 3, np.float32)
    assert w.dtype == np.float32 and w[0, 1, 1, 2, 0] == 1e5 and valid.all()


def test_the_streamed_fit_peaks_at_a_fraction_of_the_whole_array_fit(shot_inputs, monkeypatch):
    """tracemalloc (NumPy reports its buffers to it): the peak of the build over the peak of
    the whole-array fit, both in this process on the same LDI, with batches of one pilot (as a
    frame of more than ~2.7 megapixel-layers gets with :data:`planner.flowmodel.MAX_BATCH_BYTES`)."""
    ldi, domain, ctx = shot_inputs
    monkeypatch.setattr(fm, "MAX_BATCH_BYTES", 1)

    def peak(fn):
        tracemalloc.start()
        try:
            fn()
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    before = peak(lambda: whole_array_fit(ldi, domain, ctx))
    after = peak(lambda: fm.build_flow_model(ldi, domain, ctx))
    assert after < 0.45 * before, (after, before)

