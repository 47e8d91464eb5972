"""Photon tracing through dielectrics (paper §4.2.3): Snell, Fresnel, Cauchy, flux conservation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from planner.caustics import fresnel_dielectric, photon_numbers, refract, trace_photons, footprint_density
from planner.camera import ThinLensCamera
from planner.raytrace import RayScene
from planner.spectral import LAMBDA_C, LAMBDA_D, LAMBDA_F, cauchy_ior, wavelength_rgb
from tests.helpers import look_down_z, mesh_item, snapshot
from usd_plugin.snapshot import Dielectric, Light


def test_cauchy_ior_matches_bk7_at_the_f_and_c_lines():
    # Schott N-BK7: n_d 1.5168, V_d 64.17, n_F 1.52238, n_C 1.51432 (Schott data sheet)
    n_f, n_c, n_d = cauchy_ior([LAMBDA_F, LAMBDA_C, LAMBDA_D], 1.5168, 64.17)
    assert n_d == pytest.approx(1.5168, abs=1e-12)
    assert n_f == pytest.approx(1.52238, abs=1e-3) and n_c == pytest.approx(1.51432, abs=1e-3)
    assert (n_d - 1.0) / (n_f - n_c) == pytest.approx(64.17, rel=1e-9)
    assert cauchy_ior(450.0, 1.5, 0.0) == 1.5  # no dispersion


def test_flat_spectrum_aggregates_to_white():
    w = (np.arange(4096) + 0.5) / 2048.0 - 1.0
    rgb = wavelength_rgb(w)
    assert np.all(rgb >= 0.0)
    assert np.allclose(rgb.mean(axis=0), 1.0, atol=1e-4)
    assert np.argmax(rgb[-800]) == 0 and np.argmax(rgb[800]) == 2  # red at 650 nm, blue at 450 nm


def test_normal_incidence_goes_straight_with_the_schlick_r0_reflectance():
    d = np.array([[0.0, 0.0, -1.0]])
    n = np.array([[0.0, 0.0, 1.0]])
    t, tir = refract(d, n, np.array([1.0 / 1.5]))
    assert not tir[0] and np.allclose(t, d)
    assert fresnel_dielectric(np.array([1.0]), np.array([1.0 / 1.5]))[0] == pytest.approx(0.04, abs=1e-12)


def test_snell_law_at_thirty_degrees_and_total_internal_reflection_past_the_critical_angle():
    theta = np.radians(30.0)
    d = np.array([[np.sin(theta), 0.0, -np.cos(theta)]])
    n = np.array([[0.0, 0.0, 1.0]])
    t, tir = refract(d, n, np.array([1.0 / 1.5]))
    assert not tir[0] and t[0, 0] == pytest.approx(np.sin(theta) / 1.5, abs=1e-12) and t[0, 2] < 0
    theta = np.radians(45.0)  # inside glass: critical angle asin(1 / 1.5) = 41.8 degrees
    d = np.array([[np.sin(theta), 0.0, -np.cos(theta)]])
    t, tir = refract(d, n, np.array([1.5]))
    assert tir[0] and np.allclose(t[0], [np.sin(theta), 0.0, np.cos(theta)])
    assert fresnel_dielectric(np.array([np.cos(theta)]), np.array([1.5]))[0] == 1.0
    # Fresnel grows to 1 at grazing incidence from outside
    f = fresnel_dielectric(np.cos(np.radians([0.0, 60.0, 89.9])), np.full(3, 1.0 / 1.5))
    assert np.all(np.diff(f) > 0) and f[-1] > 0.95


def _slab_scene(ior=1.5, abbe=0.0):
    slab = trimesh.creation.box(extents=(2.0, 2.0, 0.2))
    slab.apply_translation((0.0, 0.0, 1.1))
    glass = dataclasses.replace(mesh_item(slab.vertices, slab.faces, 1, path="/World/Slab"),
                                dielectric=Dielectric("/World/Looks/Glass", ior, abbe))
    floor = mesh_item([(-5, -5, 0), (5, -5, 0), (5, 5, 0), (-5, 5, 0)], [(0, 1, 2), (0, 2, 3)], 0, path="/World/Floor")
    sun = Light("/World/Sun", "distant", np.ones(3), np.eye(4), angle=0.0)
    return snapshot([floor, glass], look_down_z(6.0), [sun])


def test_photon_flux_is_conserved_through_a_slab_at_normal_incidence():
    snap = _slab_scene()
    rs = RayScene(snap)
    land = trace_photons(rs, snap.lights[0], 0.0, 0.0, 0.0, photon_numbers(1 << 16, 3))
    assert np.all(land.item[land.landed] == 0)
    assert np.allclose(land.position[land.landed, 2], 0.0)
    # the slab's top (2 x 2) times the transmittance of two interfaces (1 - 0.04)^2
    assert land.flux[land.landed].sum() == pytest.approx(4.0 * 0.96**2, rel=2e-3)
    # density estimate under the slab: irradiance per unit radiance (1 - 0.04)^2 in every pixel
    cam = ThinLensCamera(snap.camera, 32, 32)
    q, weight, ok = footprint_density(land, cam)
    px = np.floor(q[ok, :2]).astype(int)
    image = np.zeros((32, 32))
    np.add.at(image, (px[:, 1], px[:, 0]), weight[ok])
    inner = image[12:20, 12:20]
    assert inner.mean() == pytest.approx(0.96**2, rel=0.02)
    assert inner.std() < 0.1 * inner.mean()


def test_dispersion_bends_blue_further_than_red_through_an_inclined_face():
    snap = _slab_scene(1.6, 30.0)
    tilt = np.eye(4)
    tilt[:3, :3] = trimesh.transformations.rotation_matrix(np.radians(35.0), (0, 1, 0))[:3, :3]
    sun = dataclasses.replace(snap.lights[0], world_from_light=tilt)
    rs = RayScene(snap)
    xi = photon_numbers(1 << 12, 5)
    blue, red = (trace_photons(rs, sun, 0.0, 0.0, w, xi) for w in (-1.0, 1.0))
    both = blue.landed & red.landed
    shift = blue.position[both] - red.position[both]
    # a tilted slab displaces the beam sideways, more for the larger blue index
    assert np.all(np.abs(shift[:, 1]) < 1e-9) and np.median(np.abs(shift[:, 0])) > 1e-3
