"""Flow bounds (paper Eq. 2) and the max MIP map: analytic speed, gradient ascent against brute
force on synthetic and real flow models, zero motion, tile levels of odd-sized images."""

from __future__ import annotations

import numpy as np
import pytest

from planner.bounds import _mip, cardinal_matrix, flow_bounds, speed
from planner.pilots import pilot_samples
from planner.rbf import factor_pilots
from tests.helpers import make_flow_model


def affine_offsets(a):
    """Offsets of the affine flow f = root + s @ A(x), A (F, H, W, n_d, 2): speed_d = |A[..., d, :]|."""
    def fn(pilots):
        out = np.zeros(a.shape[:3] + (pilots.shape[0], 3))
        out[..., :2] = np.einsum("kd,fhwdc->fhwkc", pilots, a)
        return out
    return fn


def smooth_offsets(f_, h, w, seed=0, amp=5.0):
    """A smooth nonlinear flow (sines and quadratics of s, varying over the image)."""
    def fn(pilots):
        rng = np.random.default_rng(seed)
        n_d = pilots.shape[1]
        ys, xs = np.mgrid[0:h, 0:w] / max(h, w)
        out = np.zeros((f_, h, w, pilots.shape[0], 3))
        for c in range(2):
            a, b, ph = rng.normal(size=n_d), rng.normal(size=n_d), rng.uniform(0, 6)
            for f in range(f_):
                scale = amp * (1 + np.sin(3 * xs + 2 * ys + ph + f))[..., None]
                out[f, ..., c] = scale * (np.sin(pilots @ a + 2 * xs[..., None]) - np.sin(2 * xs[..., None])) + (
                    pilots**2 @ b) * ys[..., None]
        return out
    return fn


def brute_max_speed(model, n=1500, seed=1):
    """Max speed over pixels and a dense random set of samples, a third of the coordinates
    snapped to the faces of the box (where maxima of smooth flows tend to be)."""
    rng = np.random.default_rng(seed)
    n_d = model.domain.n_d
    s = rng.uniform(-1, 1, (n, n_d))
    snap = rng.random(s.shape) < 0.3
    s[snap] = np.sign(s[snap])
    dc = model.basis().coefficient_gradients(s)  # (n, n_d, K), as speed() uses
    w = model.weights[..., :2].astype(np.float64)[model.valid]  # (P, K, 2)
    best = np.zeros(n_d)
    for part in np.array_split(dc, max(1, n // 100)):
        v = np.einsum("ndk,pkc->ndpc", part, w)
        best = np.maximum(best, np.sqrt(np.sum(v * v, axis=-1)).max(axis=(0, 2)))
    return best


# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kinks", [(), (0.0,), (0.3, -0.5)])
def test_coefficient_gradients_match_finite_differences(kinks):
    pilots = pilot_samples(3, 12)
    basis = factor_pilots(pilots, 1, hinges=tuple((0, v) for v in kinks))
    s = np.random.default_rng(0).uniform(-0.9, 0.9, (7, 3))
    s[:, 0] = np.where(np.abs(s[:, 0] - 0.3) < 0.01, 0.25, s[:, 0])
    g = basis.coefficient_gradients(s)
    assert g.shape == (7, 3, pilots.shape[0])
    h = 1e-6
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        fd = (basis.coefficients(s + e) - basis.coefficients(s - e)) / (2 * h)
        np.testing.assert_allclose(g[:, d], fd, atol=1e-4 * max(1.0, np.abs(fd).max()))
    # the cardinal matrix reproduces the coefficients
    from flowschema.flow import rbf_basis

    mt = cardinal_matrix(basis)
    beta = rbf_basis(s, basis.pilots[basis.keep], basis.kernel_scale, 1, basis.hinges)
    np.testing.assert_allclose(beta @ mt, basis.coefficients(s), atol=1e-8)


def test_speed_is_the_derivative_of_the_flow():
    m = make_flow_model(smooth_offsets(2, 6, 7), 2)
    s = np.array([0.31, -0.42])
    v = speed(m, s)
    h = 1e-5
    for d in range(2):
        e = np.zeros(2)
        e[d] = h
        df = (m.evaluate(s + e) - m.evaluate(s - e))[..., :2] / (2 * h)
        np.testing.assert_allclose(v[..., d], np.linalg.norm(df, axis=-1), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("n_d", [1, 2, 3])
def test_affine_flow_bound_is_the_closed_form_speed(n_d):
    rng = np.random.default_rng(n_d)
    f_, h, w = 2, 24, 40
    base = rng.normal(size=(n_d, 2)) * 3.0
    ramp = (1.0 + np.arange(w) / w)[None, None, :, None, None] * (1.0 + np.arange(f_))[:, None, None, None, None]
    a = np.broadcast_to(base, (f_, h, w, n_d, 2)) * ramp
    m = make_flow_model(affine_offsets(a), n_d)
    bounds = flow_bounds(m, p=2.0, tile=16)
    exact = np.linalg.norm(a, axis=-1)  # (F, H, W, n_d): constant in s
    # (the model holds float32 pilot offsets: its speed matches the closed form to ~1e-5)
    np.testing.assert_allclose(bounds.b, exact.reshape(-1, n_d).max(axis=0) / 2.0, rtol=1e-4)
    np.testing.assert_allclose(bounds.max_speed, 2.0 * bounds.b)
    # tiles: 2 x 3 (40 is not a multiple of 16), each the max of its pixels
    per_pixel = exact.max(axis=0)
    assert bounds.tile_b.shape == (2, 3, n_d)
    for ty in range(2):
        for tx in range(3):
            want = per_pixel[16 * ty : 16 * ty + 16, 16 * tx : 16 * tx + 16].reshape(-1, n_d).max(axis=0) / 2.0
            np.testing.assert_allclose(bounds.tile_b[ty, tx], want, rtol=1e-4)
    assert bounds.zero_dims == ()


@pytest.mark.parametrize("n_d,kinks", [(1, ()), (1, (0.0,)), (2, ()), (3, (0.0,))])
def test_bound_against_brute_force_on_a_nonlinear_flow(n_d, kinks):
    m = make_flow_model(smooth_offsets(2, 20, 28, seed=n_d), n_d, kinks)
    bounds = flow_bounds(m, tile=8)
    brute = brute_max_speed(m)
    assert np.all(bounds.b >= brute - 1e-9)
    assert np.all(bounds.b <= 1.03 * brute)
    # the maximum is attained where the bound says
    basis = m.basis()
    for d in range(n_d):
        f, y, x = bounds.argmax_pixel[d]
        s = bounds.argmax_sample[d]
        assert np.all(np.abs(s) <= 1.0)
        if not kinks or s[0] not in kinks:  # at a kink speed() takes the mean of the two sides
            assert speed(m, s, basis)[f, y, x, d] == pytest.approx(bounds.b[d], rel=1e-6)


def test_time_kink_bound_takes_the_faster_side():
    # f_x = |t| * 4 + t: speed 5 for t > 0, 3 for t < 0; exactly modelled with a hinge at 0
    def fn(pilots):
        out = np.zeros((1, 4, 4, pilots.shape[0], 3))
        out[..., 0] = 4.0 * np.abs(pilots[:, 0]) + pilots[:, 0]
        return out

    m = make_flow_model(fn, 1, kinks=(0.0,))
    bounds = flow_bounds(m)
    assert bounds.b[0] == pytest.approx(5.0, rel=1e-4)  # float32 pilot offsets
    assert bounds.argmax_sample[0, 0] >= 0.0


def test_zero_motion_is_reported():
    a = np.zeros((1, 20, 20, 2, 2))
    a[..., 0, 0] = 2.0  # lens_u moves x, lens_v moves nothing
    m = make_flow_model(affine_offsets(a), 2)
    bounds = flow_bounds(m)
    assert bounds.b[0] == pytest.approx(2.0, rel=1e-6)
    assert bounds.b[1] == 0.0
    assert bounds.zero_dims == ("lens_v",)
    static = make_flow_model(affine_offsets(np.zeros((1, 20, 20, 2, 2))), 2)
    sb = flow_bounds(static)
    assert np.all(sb.b == 0) and np.all(sb.tile_b == 0) and sb.zero_dims == ("lens_u", "lens_v")


def test_mip_levels_of_an_odd_image_and_tile_sizes():
    m = make_flow_model(smooth_offsets(2, 37, 21), 2)
    bounds = flow_bounds(m, tile=4)
    level0 = bounds.mip[0]
    assert level0.shape == (37, 21, 2)
    for lvl in range(1, len(bounds.mip)):
        size = 1 << lvl
        got = bounds.mip[lvl]
        assert got.shape == (-(-37 // size), -(-21 // size), 2)
        for i, j in [(0, 0), (got.shape[0] - 1, got.shape[1] - 1)]:
            block = level0[i * size : (i + 1) * size, j * size : (j + 1) * size]
            np.testing.assert_array_equal(got[i, j], block.reshape(-1, 2).max(axis=0))
    assert bounds.mip[-1].shape[:2] == (1, 1)
    np.testing.assert_array_equal(bounds.mip[-1][0, 0], bounds.b)
    np.testing.assert_array_equal(bounds.tile_b, bounds.level(4))
    assert bounds.tile_b.shape == (10, 6, 2)
    # a tile larger than the image: one tile
    assert flow_bounds(m, tile=64).tile_b.shape == (1, 1, 2)
    with pytest.raises(ValueError, match="power of two"):
        flow_bounds(m, tile=12)
    assert len(_mip(np.zeros((1, 1, 1)), 3)) == 4


def test_p_scales_the_bound_and_invalid_pixels_do_not_count():
    off = smooth_offsets(1, 16, 16)
    valid = np.ones((1, 16, 16), bool)
    m = make_flow_model(off, 2)
    b1 = flow_bounds(m, p=1.0).b
    np.testing.assert_allclose(flow_bounds(m, p=4.0).b, b1 / 4.0)
    valid[:, :, 8:] = False
    half = make_flow_model(off, 2, valid=valid)
    bh = flow_bounds(half, tile=8)
    assert np.all(bh.b <= b1 + 1e-12)
    assert np.all(bh.tile_b[:, 1] == 0)


def test_real_shot_bound_against_brute_force(tmp_path):
    import examples
    from planner.domain import build_domain
    from planner.effects import resolve_effects
    from planner.flow.compose import FlowContext
    from planner.flowmodel import build_flow_model
    from planner.ldi import render_ldi
    from tools.shot import Shot

    mod = examples.SHOTS["space_station"]
    shot = Shot.open(mod.author(tmp_path / "space_station.usda"))
    effects = resolve_effects(shot, shot.camera, shot.frame, mod.EFFECTS, "albedo")
    domain = build_domain(effects)
    ldi = render_ldi(shot.snapshot(effects.root_time), 40, 40, 2, "albedo", shot.frame)
    m = build_flow_model(ldi, domain, FlowContext(shot, effects.shutter)).model
    assert m.domain.n_d == 3
    bounds = flow_bounds(m, tile=8)
    brute = brute_max_speed(m, n=1000)
    assert np.all(brute > 0)
    assert np.all(bounds.b >= brute - 1e-9)
    assert np.all(bounds.b <= 1.03 * brute)
    assert bounds.tile_b.shape == (5, 5, 3)
    assert np.all(bounds.tile_b <= bounds.b)


def test_single_threaded_blas_restores_the_setting():
    from planner.threads import _openblas_local_threads, single_threaded_blas

    fn = _openblas_local_threads()
    before = None
    if fn is not None:
        before = fn(1)  # learn this thread's setting ...
        fn(before)  # ... and put it back
    with single_threaded_blas():
        np.testing.assert_allclose(np.ones((64, 3)) @ np.ones((3, 5)), 3.0)
        if fn is not None:
            assert fn(1) == 1
    if fn is not None:
        assert fn(before) == before
