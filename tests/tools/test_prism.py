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
def test_prism_warp_matches_the_light_traced_reference_at_96px(prism_path):
    r = measure(prism_path, res=96, photons=1 << 19, p=2.0, spp=64, bins=8, reference_photons=1 << 23)
    _check(r, 8)
    assert r["psnr"] > 30.0
