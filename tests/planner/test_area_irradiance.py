"""planner.lights.area_irradiance: the whole area light's unshadowed irradiance, per surface point."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner import lights as lightlib
from usd_plugin.snapshot import Light

CENTRE = np.zeros(3)


def _light(kind: str) -> Light:
    m = np.eye(4)
    m[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]  # local -Z is world -Y: down
    m[:3, 3] = (0.3, 3.0, -0.2)
    base = Light(f"/World/{kind}", kind, np.array([10.0, 8.0, 6.0]), m)
    return dataclasses.replace(base, **{"rect": dict(width=2.0, height=1.5), "disk": dict(radius=1.2),
                                        "sphere": dict(radius=1.0), "distant": dict(angle=40.0)}[kind])


def _brute(light: Light, p: np.ndarray, n: np.ndarray, k: int = 64) -> np.ndarray:
    """(m, 3): the mean over a k x k midpoint grid of sample irradiance times sampling weight."""
    grid = (np.arange(k) + 0.5) / k * 2.0 - 1.0
    out = np.zeros(p.shape)
    for u in grid:
        for v in grid:
            s = lightlib.sample_light(light, u, v, CENTRE)
            e, _, _ = lightlib.irradiance(s, p, n)
            out += e * np.asarray(s.weight, np.float64).reshape(-1)[0] / (k * k)
    return out


@pytest.mark.parametrize("kind", ["rect", "disk", "sphere", "distant"])
def test_matches_the_mean_over_light_samples_also_where_the_horizon_cuts_the_light(kind):
    rng = np.random.default_rng(1)
    m = 400
    p = np.c_[rng.uniform(-3, 3, m), rng.uniform(-1, 1.5, m), rng.uniform(-3, 3, m)]
    n = rng.normal(size=(m, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    light = _light(kind)
    e, centroid = lightlib.area_irradiance(light, p, n, CENTRE)
    expected = _brute(light, p, n)
    centre = lightlib.sample_light(light, 0.0, 0.0, CENTRE)
    e0, _, _ = lightlib.irradiance(centre, p, n)
    cut = (e0[:, 0] == 0.0) & (expected[:, 0] > 0.0)
    assert cut.sum() >= 10  # points the centre misses and part of the light reaches
    scale = expected.max()
    assert np.abs(e - expected).max() < 0.01 * scale  # measured 1.4e-3 - 4.4e-3 (the centre sample: .08 - .35)
    # the centroid of the light reaching a point lies on the part of the light that reaches it
    towards, _, _ = lightlib.irradiance(centroid, p, n)
    lit = expected[:, 0] > 1e-3 * scale
    assert np.all(towards[lit, 0] > 0.0)


def test_far_from_the_origin_it_is_the_same():
    light = _light("rect")
    rng = np.random.default_rng(2)
    p = np.c_[rng.uniform(-3, 3, 50), np.zeros(50), rng.uniform(-3, 3, 50)]
    n = np.tile([0.0, 1.0, 0.0], (50, 1))
    far = dataclasses.replace(light, world_from_light=light.world_from_light.copy())
    far.world_from_light[:3, 3] += 1.0e6
    e, _ = lightlib.area_irradiance(light, p, n, CENTRE)
    e_far, _ = lightlib.area_irradiance(far, p + 1.0e6, n, CENTRE + 1.0e6)
    np.testing.assert_allclose(e_far, e, rtol=1e-6)
