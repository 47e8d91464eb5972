"""The Prism shot (issue 17, paper Table 1 "Prism"): the warped spectral caustic against the
light-traced reference: SSIM, PSNR and the caustic's centroid per wavelength bin."""

from __future__ import annotations

import numpy as np
import pytest

from examples import prism
from tools.caustic_check import measure


@pytest.fixture(scope="module")
def prism_path(tmp_path_factory):
    return prism.author(tmp_path_factory.mktemp("prism") / "prism.usda")


def _check(r, bins: int):
    assert r["effects"] == ("shadows", "caustics")
    assert r["domain"] == ("light_u", "light_v", "wavelength")
    assert r["lights"] == ("rect", "caustic") and "shadow:0:1" in r["layer_sources"]
    assert r["ssim"] >= 0.9, r["ssim"]
    assert r["centroid_error_px"].shape == (bins,)
    # the rainbow is real: its centroid moves more than a pixel from the blue to the red bin
    # (a caustic that does not move with the wavelength would be off by half of that) ...
    span = np.linalg.norm(r["centroid_reference"][-1] - r["centroid_reference"][0])
    assert span > 1.5, span
    # ... and the warp follows it to within a pixel in every bin
    assert np.all(r["centroid_error_px"] < 1.0), r["centroid_error_px"]


def test_prism_warp_matches_the_light_traced_reference_at_40px(prism_path):
    r = measure(prism_path, res=40, photons=1 << 16, p=2.0, spp=16, bins=4, reference_photons=1 << 19)
    _check(r, 4)


@pytest.mark.slow
def test_prism_warp_matches_the_light_traced_reference_at_64px_in_eight_bins(prism_path):
    # measured on 2 busy cores: SSIM .972, PSNR 37.0, centroid errors 0.04-0.28 px
    r = measure(prism_path, res=64, photons=1 << 18, p=2.0, spp=256, bins=8, reference_photons=1 << 22)
    _check(r, 8)
    assert r["psnr"] > 33.0


@pytest.mark.slow
def test_non_dispersive_caustic_matches_mitsuba_light_tracing(prism_path):
    """Mitsuba 3's ``ptracer`` with a ``dielectric`` BSDF at n_d against the reference's light-traced
    caustic through the same glass without dispersion, on the floor pixels (Mitsuba also follows
    the Fresnel-reflected light, which the reference leaves out: a few per cent more light)."""
    import dataclasses

    pytest.importorskip("mitsuba")
    from planner.effects import resolve_effects
    from planner.ldi import render_ldi
    from tests.helpers import StaticScene
    from tools.caustic_check import centroid, mitsuba_caustic
    from tools.reference import render_reference
    from tools.shot import Shot

    shot = Shot.open(prism_path)
    snap = shot.snapshot(shot.frame)
    snap = dataclasses.replace(snap, meshes=tuple(
        dataclasses.replace(m, dielectric=dataclasses.replace(m.dielectric, abbe=0.0)) if m.dielectric else m
        for m in snap.meshes))
    res = 48
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto")
    ours = render_reference(StaticScene(snap), shot.camera, shot.frame, res, res, 64, effects,
                            photons=1 << 21).rgba[..., :3]
    theirs = mitsuba_caustic(snap, res, res, 1024)[..., :3]
    floor = render_ldi(snap, res, res, 1, "albedo", shot.frame).object_id[0] == 0
    ours, theirs = np.where(floor[..., None], ours, 0.0), np.where(floor[..., None], theirs, 0.0)
    assert np.allclose(ours.mean(axis=(0, 1)), ours.mean(), rtol=0.02)  # no dispersion: white
    ratio = ours.sum() / theirs.sum()
    assert 0.85 < ratio < 1.0, ratio
    assert np.linalg.norm(centroid(ours) - centroid(theirs)) < 1.0
