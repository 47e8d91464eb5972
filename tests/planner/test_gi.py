"""planner.gi: path-traced diffuse indirect light against closed forms, and its determinism.

Inside a closed diffuse sphere of radius R and albedo a, lit by a point light of intensity I at
its centre, the direct irradiance is I / R^2 everywhere and every point sees every other with the
same form factor (dA / (4 pi R^2) of the sphere's area: the sphere is the uniform enclosure), so
after k bounces the irradiance is a^k I / R^2 at every point: the radiance of N bounces is
``a / pi I / R^2 (a + a^2 + ... + a^N)`` beside the direct ``a / pi I / R^2``.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner.gi import GiSettings, path_radiance
from planner.ldi import render_ldi
from planner.raytrace import RayScene
from tests.helpers import look_down_z, mesh_item, point_light, snapshot

R = 2.0
I = 40.0


def uv_sphere(radius: float, n_lon: int = 96, n_lat: int = 48):
    """(V, 3) vertices and (F, 3) faces of a closed UV sphere about the origin."""
    lat = np.linspace(0.0, np.pi, n_lat + 1)[1:-1]
    lon = np.linspace(0.0, 2.0 * np.pi, n_lon, endpoint=False)
    ring = np.stack([np.sin(lat)[:, None] * np.cos(lon), np.sin(lat)[:, None] * np.sin(lon),
                     np.broadcast_to(np.cos(lat)[:, None], (lat.size, lon.size))], axis=-1).reshape(-1, 3)
    v = np.vstack([[0.0, 0.0, 1.0], ring, [0.0, 0.0, -1.0]]) * radius
    faces = []
    idx = lambda i, j: 1 + i * n_lon + (j % n_lon)  # noqa: E731
    for j in range(n_lon):
        faces.append((0, idx(0, j), idx(0, j + 1)))
        faces.append((len(v) - 1, idx(lat.size - 1, j + 1), idx(lat.size - 1, j)))
        for i in range(lat.size - 1):
            faces += [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i, j + 1))]
    return v, np.asarray(faces)


def _sphere_room(albedo: float):
    v, f = uv_sphere(R)
    cam = look_down_z(0.0, focal=5.0, aperture=8.0)  # from the centre; the light sits 1e-3 beside it
    return snapshot([mesh_item(v, f, 0, color=(albedo,) * 3)], cam, [point_light((0.0, 1e-3, 0.0), I)])


@pytest.mark.parametrize("albedo, bounces", [(0.5, 1), (0.5, 3), (0.8, 2)])
def test_indirect_light_in_a_closed_sphere_matches_the_closed_form(albedo, bounces):
    snap = _sphere_room(albedo)
    lit = render_ldi(snap, 12, 12, 1, "lit")
    gi = render_ldi(snap, 12, 12, 1, "gi", gi=GiSettings(bounces, 64))
    direct = albedo / np.pi * I / R**2
    assert np.allclose(lit.color[0], direct, rtol=0.02)  # the tessellation's flat faces: < 0.5 %
    ratio = (gi.color[0] - lit.color[0]) / direct
    expected = sum(albedo**k for k in range(1, bounces + 1))
    assert abs(ratio.mean() - expected) < 0.02 * expected  # measured within 0.4 %
    assert np.abs(ratio - expected).max() < 0.15 * expected  # per texel: 64 paths of noise
    assert np.array_equal(gi.visibility, lit.visibility) and np.array_equal(gi.irradiance, lit.irradiance)


def test_energy_is_conserved_with_many_bounces():
    """The series stays below its limit a / (1 - a) of the direct light (albedo 0.9, 12 bounces:
    limit 9, twelve terms 6.3): a path estimator that gained energy would exceed it."""
    snap = _sphere_room(0.9)
    rs = RayScene(snap)
    m = 4000
    rng = np.random.default_rng(3)
    d = rng.normal(size=(m, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    p = d * R * 0.999
    ind = path_radiance(rs, p, d, d, np.full((m, 3), 0.9), snap.lights, rng.random((m, 12, 6)))
    direct = 0.9 / np.pi * I / R**2
    ratio = ind.mean() / direct
    assert abs(ratio - sum(0.9**k for k in range(1, 13))) < 0.05 * ratio
    assert ratio < 0.9 / 0.1


def test_zero_bounces_is_lit_and_gi_is_deterministic_per_seed():
    snap = _sphere_room(0.5)
    lit = render_ldi(snap, 8, 8, 1, "lit")
    zero = render_ldi(snap, 8, 8, 1, "gi", gi=GiSettings(0, 4))
    assert np.array_equal(zero.color, lit.color)
    a = render_ldi(snap, 8, 8, 1, "gi", seed=5, gi=GiSettings(2, 4))
    b = render_ldi(snap, 8, 8, 1, "gi", seed=5, gi=GiSettings(2, 4))
    c = render_ldi(snap, 8, 8, 1, "gi", seed=6, gi=GiSettings(2, 4))
    assert np.array_equal(a.color, b.color)
    assert not np.array_equal(a.color, c.color)
    assert a.shading == "gi" and a.extra["gi_bounces"] == 2 and a.extra["gi_spp"] == 4


def test_an_open_scene_without_interreflection_has_no_indirect_light():
    """A single floor under a light sees nothing to bounce off: gi = lit."""
    v = np.array([[-5.0, -5.0, 0.0], [5.0, -5.0, 0.0], [5.0, 5.0, 0.0], [-5.0, 5.0, 0.0]])
    snap = snapshot([mesh_item(v, [[0, 1, 2], [0, 2, 3]], 0)], look_down_z(10.0), [point_light((0, 0, 3.0))])
    lit = render_ldi(snap, 8, 8, 1, "lit")
    gi = render_ldi(snap, 8, 8, 1, "gi", gi=GiSettings(3, 4))
    assert np.array_equal(gi.color, lit.color)


@pytest.mark.parametrize("bad", [GiSettings(-1, 4), GiSettings(3, 0)])
def test_bad_settings_name_the_flag(bad):
    from usd_plugin.errors import MinwarpError

    with pytest.raises(MinwarpError, match="--bounces|--shading-spp"):
        render_ldi(_sphere_room(0.5), 4, 4, 1, "gi", gi=bad)
