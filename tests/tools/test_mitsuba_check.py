"""tools.mitsuba_check: the lens it chooses blurs as much as it says, and (slow) every shared
scene with a camera renders and scores against Mitsuba 3."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planner.camera import ThinLensCamera
from tests.helpers import look_down_z
from tools import mitsuba_check
from tools.mitsuba_check import blur_px, choose_fstop

#: (SSIM, PSNR dB) against Mitsuba at 256 x 256, Mitsuba 256 spp, reference 64 spp, measured on
#: 2026-12-18 (render: .987 / 44.2, .965 / 29.1, 1.000 / 57.2, .987 / 43.4; reference: .9997 / 61.0,
#: .994 / 39.3, 1.000 / 72.3, .993 / 48.2), less 0.01 SSIM and 2 dB; issue 11's target is .97 / 36
REFERENCE_FLOOR = {name: (0.99, 36.0) for name in ("shaderball", "pyramids", "cube", "camera_moving")}
RENDER_FLOOR = {"shaderball": (0.976, 42.0), "pyramids": (0.955, 27.0), "cube": (0.99, 55.0),
                "camera_moving": (0.977, 41.0)}


def test_blur_formula_is_the_lens_displacement_of_the_camera_model():
    cam = look_down_z(0.0, focal=5.0, aperture=3.6, f_stop=2.0, focus=20.0)
    lens = ThinLensCamera(cam, 256, 256)
    depth = np.array([8.0, 15.0, 60.0])
    p = np.stack([np.full(3, 0.3), np.zeros(3), -depth], axis=-1)
    left = lens.project(p, -1.0, 0.0)[:, 0]
    right = lens.project(p, 1.0, 0.0)[:, 0]
    np.testing.assert_allclose(blur_px(cam, depth, 256), np.abs(right - left), rtol=1e-9)


def test_chosen_fstop_gives_the_target_blur():
    cam = look_down_z(0.0, focal=5.0, aperture=2.1)
    depth = np.array([14.0, 23.0, 80.0])
    fstop = choose_fstop(cam, depth, 256, 23.0, target_px=9.0)
    lensed = look_down_z(0.0, focal=5.0, aperture=2.1, f_stop=fstop, focus=23.0)
    assert blur_px(lensed, depth, 256).max() == pytest.approx(9.0)


def test_unknown_scene_is_a_one_line_error(capsys):
    assert mitsuba_check.main(["--scenes", "shaderball,nope", "--out", "/nonexistent"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope" in err


@pytest.mark.slow
@pytest.mark.skipif(not mitsuba_check.ASSETS.is_dir(), reason="no shared assets")
def test_every_shared_scene_with_a_camera_scores_against_mitsuba(tmp_path):
    pytest.importorskip("mitsuba")
    argv = ["--res", "256x256", "--spp", "256", "--reference-spp", "64", "--out", str(tmp_path)]
    assert mitsuba_check.main(argv) == 0
    rows = {r["scene"]: r for r in json.loads((tmp_path / "check.json").read_text())}
    assert set(rows) == {s.name for s in mitsuba_check.SCENES}
    for name, r in rows.items():
        assert all(math.isfinite(r[k]) for k in ("render_ssim", "render_psnr", "reference_ssim", "reference_psnr"))
        if r["lens"] == "chosen":
            assert r["blur_px"] == pytest.approx(mitsuba_check.TARGET_BLUR_PX)
        # the two independent ray tracers agree (Mitsuba's noise at 256 spp bounds the score)
        assert r["reference_ssim"] >= REFERENCE_FLOOR[name][0], (name, r)
        assert r["reference_psnr"] >= REFERENCE_FLOOR[name][1], (name, r)
        # minimal warping is not worse than measured (RENDER_FLOOR)
        assert r["render_ssim"] >= RENDER_FLOOR[name][0], (name, r)
        assert r["render_psnr"] >= RENDER_FLOOR[name][1], (name, r)
