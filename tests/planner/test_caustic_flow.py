"""Caustic layers and caustic flow (paper §4.2.3) on the Prism shot: the flow model moves the root
caustic to where the photons re-traced at a non-pilot light sample and wavelength land."""

from __future__ import annotations

import numpy as np
import pytest

from examples import prism
from flowschema.domain import SampleDomain
from planner.caustic_layers import CAUSTIC_KIND, add_caustic_lights, caustic_layers_needed, deposit
from planner.caustics import photon_numbers, trace_photons
from planner.effects import resolve_effects
from planner.flow.compose import FlowContext
from planner.flowmodel import build_flow_model, flow_layer_sources
from planner.ldi import render_ldi
from planner.raytrace import RayScene
from tools.shot import Shot
from usd_plugin.errors import MinwarpError

RES = 48
PHOTONS = 1 << 16


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    return Shot.open(prism.author(tmp_path_factory.mktemp("prism") / "prism.usda"))


@pytest.fixture(scope="module")
def caustic_ldi(shot):
    snap = shot.snapshot(shot.frame)
    ldi = render_ldi(snap, RES, RES, 2, "lit", shot.frame)
    return snap, ldi, add_caustic_lights(ldi, snap, PHOTONS, seed=1)


def _centroid(weights: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.array([(weights * x).sum(), (weights * y).sum()]) / weights.sum()


def test_auto_turns_caustics_on_with_the_wavelength_dimension(shot):
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto")
    assert effects.caustics and not effects.aberration
    assert effects.dimensions == ("light_u", "light_v", "wavelength")
    assert not resolve_effects(shot, shot.camera, shot.frame, "shadows").caustics


def test_caustics_without_a_dielectric_are_a_clear_error(tmp_path):
    from tests.usd_plugin.stages import add_camera, add_quad, new_stage

    stage = new_stage()
    add_camera(stage)
    add_quad(stage)
    path = tmp_path / "plain.usda"
    stage.GetRootLayer().Export(str(path))
    plain = Shot.open(path)
    with pytest.raises(MinwarpError, match=r"--effects caustics is impossible: no dielectric"):
        resolve_effects(plain, plain.camera, plain.frame, "caustics")
    effects = resolve_effects(plain, plain.camera, plain.frame, "auto")
    assert not effects.caustics and "wavelength" not in effects.dimensions


def test_caustic_light_holds_the_root_caustic_within_visibility_range(caustic_ldi):
    snap, plain, ldi = caustic_ldi
    assert ldi.light_kinds == plain.light_kinds + (CAUSTIC_KIND,)
    assert ldi.light_paths[-1] == "/World/Lights/Key:caustic"
    v = ldi.visibility[..., -1]
    assert v.max() == pytest.approx(1.0) and v.min() >= 0.0 and np.count_nonzero(v) > 50
    floor = ldi.object_id == 0
    assert np.all(v[~floor] == 0.0)  # only the diffuse floor receives the caustic here
    # the colour gains albedo / pi x E x V, and E x V is the deposited irradiance
    e = deposit(plain, snap, trace_photons(RayScene(snap), snap.lights[0], 0.0, 0.0, 0.0, photon_numbers(PHOTONS, 1)))
    radiance = snap.lights[0].radiance
    got = ldi.irradiance[..., -1, :] * v[..., None]
    assert np.allclose(got, e[..., None] * radiance, rtol=1e-5, atol=1e-6)
    added = ldi.color.astype(np.float64) - plain.color
    assert np.allclose(added, plain.albedo / np.pi * got, rtol=1e-4, atol=1e-6)
    assert caustic_layers_needed(ldi) == [(0, len(ldi.light_kinds) - 1)]
    assert caustic_layers_needed(ldi, SampleDomain(("time",))) == []


def test_caustic_flow_moves_the_caustic_where_the_retraced_photons_land(shot, caustic_ldi):
    snap, _, ldi = caustic_ldi
    domain = SampleDomain(("light_u", "light_v", "wavelength"))
    ctx = FlowContext(shot, (shot.frame, shot.frame), aberration=False)
    li = len(ldi.light_kinds) - 1
    model = build_flow_model(ldi, domain, ctx, 12, shadow_layers=caustic_layers_needed(ldi, domain)).model
    assert model.layer_sources == flow_layer_sources(ldi, [(0, li)])
    rs = RayScene(snap)
    xi = photon_numbers(PHOTONS, 1)
    v = ldi.visibility[0, ..., li].astype(np.float64)
    ys, xs = np.mgrid[0:RES, 0:RES] + 0.5
    root = _centroid(v, xs, ys)
    for s in ([0.55, -0.35, -0.85], [-0.6, 0.7, -0.55]):  # not pilots: towards the blue end and light corners
        f = model.evaluate(np.array(s), np.float64)[model.layer_sources.index(f"shadow:0:{li}")]
        moved = _centroid(v, f[..., 0], f[..., 1])
        e = deposit(ldi, snap, trace_photons(rs, snap.lights[0], *s, xi))[0]
        truth = _centroid(e, xs, ys)
        assert np.linalg.norm(truth - root) > 1.0  # the caustic moves at s ...
        assert np.linalg.norm(moved - truth) < 0.5, (s, moved, truth)  # ... and the flow follows it
        assert np.linalg.norm(moved - truth) < 0.35 * np.linalg.norm(truth - root)
