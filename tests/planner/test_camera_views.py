"""Stereo / light-field views of a camera without a focus distance (USD's focusDistance 0):
parallel cameras converging at infinity, in the camera model and end to end."""

from __future__ import annotations

import numpy as np
import pytest

from planner.camera import ThinLensCamera
from tests.helpers import look_down_z


def _points(n=50, seed=3):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), -rng.uniform(3.0, 40.0, n)], axis=-1)


def test_views_without_a_focus_distance_are_parallel_cameras():
    cam = ThinLensCamera(look_down_z(10.0, focus=0.0), 64, 48)
    assert np.isinf(cam.focus_distance)
    p = _points()
    offset = (0.7, -0.2)
    got = cam.project(p, view_offset=offset)
    moved = ThinLensCamera(look_down_z(10.0, focus=0.0), 64, 48).project(p - np.array([*offset, 0.0]))
    np.testing.assert_allclose(got, moved, rtol=0, atol=1e-9)  # a pinhole moved to the view point
    far = ThinLensCamera(look_down_z(10.0, focus=1e9), 64, 48).project(p, view_offset=offset)
    np.testing.assert_allclose(got[:, :2], far[:, :2], atol=1e-6)  # the limit of a far zero-parallax plane
    # rays and projection stay inverse
    o, d = cam.camera_rays(got[:, 0], got[:, 1], view_offset=offset)
    t = (p - o)[:, 2] / d[:, 2]
    np.testing.assert_allclose(o + d * t[:, None], p, atol=1e-9)
    assert np.all(np.isfinite(o)) and np.all(np.isfinite(d))


@pytest.mark.parametrize("focus", [0.0, 8.0])
def test_stereo_eyes_match_their_references(tmp_path, focus):
    """Each eye of `render --outputs stereo` is closer to `reference --view=+-1` of its own eye
    than of the other one, and covers the frame (it was black without a focus distance)."""
    import OpenImageIO as oiio
    from pxr import Usd, UsdGeom

    from flowschema.images import read_rgba
    from tests.tools.test_view import _scene
    from tools.cli import main
    from tools.quality import ssim_psnr

    path = _scene(tmp_path / "s.usda", fstop=0.0)  # a near ball before a far wall, pinhole
    stage = Usd.Stage.Open(str(path))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    if focus:
        cam.GetFocusDistanceAttr().Set(focus)
    else:
        cam.GetFocusDistanceAttr().Clear()  # unset: USD's 0
    stage.GetRootLayer().Save()
    common = [str(path), "--res", "32x32", "--shading", "albedo", "--baseline", "2", "-q"]
    assert main(["render", *common, "--outputs", "stereo", "--backend", "cpu", "-o", str(tmp_path / "st.exr")]) == 0
    inp = oiio.ImageInput.open(str(tmp_path / "st.exr"))
    eyes = {}
    for i in range(2):
        assert inp.seek_subimage(i, 0)
        eyes[inp.spec().getattribute("view")] = np.asarray(inp.read_image(oiio.FLOAT)).copy()
    inp.close()
    refs = {}
    for name, v in (("left", "-1"), ("right", "1")):
        assert main(["reference", *common, f"--view={v}", "--spp", "16", "-o", str(tmp_path / f"{name}.exr")]) == 0
        refs[name] = read_rgba(tmp_path / f"{name}.exr")
    for name, other in (("left", "right"), ("right", "left")):
        assert (eyes[name][..., 3] > 0.99).mean() > 0.99
        own, cross = ssim_psnr(eyes[name], refs[name]), ssim_psnr(eyes[name], refs[other])
        assert own[1] > cross[1] + 3.0 and own[0] > 0.85, (name, own, cross)
