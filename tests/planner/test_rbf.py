"""The RBF flow model's numerics (paper §4.3): exactness, conditioning and stress cases."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flowschema.flow import CardinalBasis, rbf_basis, system_matrix
from planner.pilots import halton_leaped, pilot_samples
from planner.rbf import MAX_CONDITION, factor_pilots, pilot_offsets
from usd_plugin.errors import MinwarpError


def _smooth_flow(s: np.ndarray, scale: float) -> np.ndarray:
    """(n, 1, 3) a smooth, non-polynomial 'flow' of n samples (pixels, pixels, depth units)."""
    x = scale * (s[:, 0] + 0.3 * np.sin(1.5 * s.sum(axis=1)))
    y = scale * 0.5 * (s[:, -1] ** 2 - 0.2 * s[:, 0])
    z = 0.01 * scale * s[:, 0]
    return np.stack([x, y, z], axis=-1)[:, None, :]


def _interpolate(basis: CardinalBasis, offsets: np.ndarray, s: np.ndarray, dtype=np.float64) -> np.ndarray:
    c = basis.coefficients(s).astype(dtype)
    return np.einsum("nk,pkc->npc", c, offsets.astype(dtype))


def test_pilots_are_deterministic_distinct_and_start_at_the_root():
    for n_d in range(1, 6):
        p = pilot_samples(n_d, 32)
        assert p.shape == (33, n_d)
        np.testing.assert_array_equal(p[0], 0.0)
        np.testing.assert_array_equal(p, pilot_samples(n_d, 32))
        assert np.all(np.abs(p) < 1.0)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1) + np.eye(33)
        assert d.min() > 1e-3  # no pilot repeats another (in 1-D Halton index 1 would be s = 0)
    # Halton base 2 is the van der Corput sequence: 409 = 0b110011001 → 0.100110011 reversed
    assert halton_leaped(1, 1)[0, 0] == pytest.approx(int("100110011", 2) / 512)


@pytest.mark.parametrize("n_d", [1, 2, 3, 5])
@pytest.mark.parametrize("k", [12, 32])
def test_cardinal_model_is_exact_at_pilots_and_conditioned(n_d, k):
    pilots = pilot_samples(n_d, k)
    basis = factor_pilots(pilots, poly_degree=1)
    assert basis.rank == system_matrix(pilots, basis.kernel_scale, 1).shape[0]
    assert basis.condition_number <= MAX_CONDITION
    np.testing.assert_allclose(basis.coefficients(pilots), np.eye(k + 1), atol=1e-6)
    # s = 0: the coefficients are the unit vector of pilot 0 (whose offset is 0) up to
    # cond x eps, i.e. a 1000 px motion leaves < 1e-4 px at the root
    c0 = basis.coefficients(np.zeros((1, n_d)))[0]
    assert abs(c0[0] - 1.0) < 1e-7 and np.abs(c0[1:]).max() < 1e-7


@pytest.mark.parametrize("n_d", [1, 3, 5])
def test_affine_motion_is_reproduced_exactly_and_float32_stays_close(n_d):
    rng = np.random.default_rng(n_d)
    pilots = pilot_samples(n_d, 12)
    basis = factor_pilots(pilots, poly_degree=1)
    a = rng.normal(size=(n_d, 3)) * 400.0  # up to ~1000 px of motion
    flows = (pilots @ a)[:, None, :]
    offsets = pilot_offsets(flows, flows[0])
    s = rng.uniform(-1, 1, (200, n_d))
    exact = (s @ a)[:, None, :]
    np.testing.assert_allclose(_interpolate(basis, offsets, s), exact, atol=1e-8 * 400 * n_d)
    err32 = np.abs(_interpolate(basis, offsets, s, np.float32) - exact).max()
    assert err32 < 1e-6 * np.abs(exact).max() * 16  # a few float32 ulps of the motion


def test_paper_basis_loses_float32_accuracy_that_the_cardinal_form_keeps():
    """Eq. 1 evaluated with its own weights W = M^-1 F in float32 vs the cardinal form."""
    n_d = 2
    pilots = pilot_samples(n_d, 12)
    a = 2.0 * n_d
    flows = _smooth_flow(pilots, 300.0)[:, 0, :]
    m = system_matrix(pilots, a, 0)
    w = np.linalg.solve(m, flows)
    s = np.random.default_rng(0).uniform(-1, 1, (500, n_d))
    phi = rbf_basis(s, pilots, a, 0)
    ref = phi @ w
    paper32 = phi.astype(np.float32) @ w.astype(np.float32)
    basis = CardinalBasis.factor(pilots, a, 0)
    offsets = pilot_offsets(flows[:, None, :], np.zeros((1, 3)))
    ours32 = _interpolate(basis, offsets, s, np.float32)[:, 0, :]
    err_paper = np.abs(paper32 - ref).max()
    err_ours = np.abs(ours32 - ref).max()
    assert err_paper > 20 * err_ours, (err_paper, err_ours)


def test_near_duplicate_pilots_do_not_blow_up():
    clean = pilot_samples(3, 12)
    s = np.random.default_rng(1).uniform(-1, 1, (300, 3))

    def error(pilots):
        basis = factor_pilots(pilots, poly_degree=1)
        c = basis.coefficients(s)
        assert np.all(np.isfinite(c))
        flows = _smooth_flow(pilots, 100.0)
        offsets = pilot_offsets(flows, flows[0])
        return np.abs(_interpolate(basis, offsets, s) - (_smooth_flow(s, 100.0) - flows[0])).max(), c

    err_clean, _ = error(clean)
    for gap in (1e-4, 1e-9, 1e-13):
        err_dup, c = error(np.concatenate([clean, clean[5:6] + gap]))  # a near-duplicate pilot
        assert np.abs(c).sum(axis=1).max() < 50.0  # bounded Lebesgue-type constant
        assert err_dup < 1.5 * err_clean, (gap, err_dup, err_clean)  # no worse than without it


@settings(max_examples=25, deadline=None)
@given(
    n_d=st.integers(1, 5),
    scale=st.sampled_from([0.0, 1e-3, 1.0, 1e3, 1e5]),
    depth=st.sampled_from([1e-3, 1.0, 1e5]),
)
def test_zero_and_huge_motion_and_depth_ranges(n_d, scale, depth):
    pilots = pilot_samples(n_d, 12)
    basis = factor_pilots(pilots, poly_degree=1)
    flows = _smooth_flow(pilots, scale)
    flows[..., 2] += depth  # camera depth, scene units
    root = flows[0]
    offsets = pilot_offsets(flows, root)
    s = np.random.default_rng(2).uniform(-1, 1, (64, n_d))
    model = root + _interpolate(basis, offsets, s)
    assert np.all(np.isfinite(model))
    if scale == 0.0:
        np.testing.assert_array_equal(model, np.broadcast_to(root, model.shape))
    # depth is never lost: relative depth error is within the motion's relative model error
    exact = _smooth_flow(s, scale)[..., 2] + depth
    assert np.abs(model[..., 2] - exact).max() <= 1e-9 * depth + 0.05 * max(scale, 1e-300)


def test_non_finite_input_is_a_clear_error():
    pilots = pilot_samples(2, 12)
    flows = _smooth_flow(pilots, 10.0)
    flows[3, 0, 1] = np.nan
    with pytest.raises(MinwarpError, match="non-finite"):
        pilot_offsets(flows, flows[0])
    bad = pilots.copy()
    bad[2, 0] = np.inf
    with pytest.raises(MinwarpError, match="NaN or inf"):
        CardinalBasis.factor(bad, 4.0, 1)


def test_hinge_terms_follow_a_kink_at_the_root():
    """Piecewise-linear motion (USD lerp between keyed frames) bent at s_time = 0."""
    pilots = pilot_samples(1, 12)
    kink = lambda s: (np.where(s[:, 0] < 0, 3.0, 17.0) * s[:, 0])[:, None, None] * np.ones(3)  # noqa: E731
    offsets = pilot_offsets(kink(pilots), kink(pilots[:1])[0])
    s = np.linspace(-1, 1, 401)[:, None]
    smooth = factor_pilots(pilots, 1)
    hinged = factor_pilots(pilots, 1, hinges=((0, 0.0),))
    err_smooth = np.abs(_interpolate(smooth, offsets, s) - kink(s)).max()
    err_hinged = np.abs(_interpolate(hinged, offsets, s) - kink(s)).max()
    assert err_smooth > 0.1
    assert err_hinged < 1e-6
