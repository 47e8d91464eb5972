"""Pull-push densification (Gortler et al. 1996): exactness, constants, ramps, odd sizes."""

from __future__ import annotations

import numpy as np
import pytest

from planner.pullpush import pull_push


def _sparse_mask(h, w, fraction, seed=0):
    mask = np.random.default_rng(seed).random((h, w)) < fraction
    mask[0, 0] = True
    return mask


@pytest.mark.parametrize("shape", [(64, 64), (63, 45), (1, 7), (5, 1), (1, 1)])
def test_constant_field_stays_constant_from_sparse_samples(shape):
    h, w = shape
    values = np.full((h, w, 3), np.nan)
    mask = _sparse_mask(h, w, 0.05)
    values[mask] = (2.5, -1.0, 7.0)
    out = pull_push(values, mask)
    assert out.shape == (h, w, 3)
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out, np.broadcast_to((2.5, -1.0, 7.0), out.shape), rtol=1e-12)


def test_known_pixels_are_unchanged_and_unknown_ones_filled():
    rng = np.random.default_rng(1)
    values = rng.normal(size=(37, 50, 2))
    mask = _sparse_mask(37, 50, 0.2, seed=2)
    out = pull_push(np.where(mask[..., None], values, np.nan), mask)
    np.testing.assert_array_equal(out[mask], values[mask])
    assert np.all(np.isfinite(out))
    # filled pixels are weighted means: inside the range of the known values
    assert out.min() >= values[mask].min() - 1e-12 and out.max() <= values[mask].max() + 1e-12


def test_sparse_linear_ramp_is_reconstructed_within_a_small_error():
    h, w = 96, 80
    y, x = np.mgrid[0:h, 0:w] + 0.5
    ramp = 0.1 * x + 0.05 * y  # 12.8 from corner to corner
    mask = _sparse_mask(h, w, 0.1, seed=3)
    err = np.abs(pull_push(ramp, mask) - ramp)
    assert err.shape == (h, w)
    # measured: mean 0.04, interior (8 px from the border) max 0.16, max 0.6 (extrapolated corner)
    assert err.mean() < 0.08
    assert err[8:-8, 8:-8].max() < 0.3
    assert err.max() < 1.0


def test_fractional_weights_blend_with_the_coarse_estimate():
    values = np.zeros((4, 4, 1))
    weights = np.zeros((4, 4))
    values[0, 0] = 1.0
    weights[0, 0] = 1.0
    values[3, 3] = 5.0
    weights[3, 3] = 0.5  # a half-trusted sample keeps half its own value
    out = pull_push(values, weights)
    assert out[0, 0, 0] == 1.0
    assert 1.0 < out[3, 3, 0] < 5.0


def test_non_finite_values_are_ignored():
    values = np.ones((8, 8, 1))
    values[2, 2] = np.nan
    values[5, 5] = np.inf
    out = pull_push(values, np.ones((8, 8)))
    np.testing.assert_array_equal(out, np.ones((8, 8, 1)))


def test_all_invalid_input_raises():
    with pytest.raises(ValueError, match="no pixel"):
        pull_push(np.ones((6, 5, 3)), np.zeros((6, 5), bool))
    with pytest.raises(ValueError, match="no pixel"):
        pull_push(np.full((6, 5, 3), np.nan), np.ones((6, 5)))


def test_mismatched_shapes_raise():
    with pytest.raises(ValueError):
        pull_push(np.ones((6, 5, 3)), np.ones((5, 6)))
