"""Output EXRs carry Software, the frame and the camera matrices a compositor reads (issue 14
item 7): ``worldToNDC`` maps a world point onto the pixel where the image shows it."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
from pxr import Gf, Usd, UsdGeom

from gpu.outputs import camera_matrices
from planner.camera import widen_camera
from tools.cli import main
from usd_plugin.snapshot import CameraState

BALL = (4.0, 2.0, 0.0)


def _scene(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(1.0, -0.5, 20))
    cam.AddRotateYOp().Set(4.0)
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.AddTranslateOp().Set(Gf.Vec3d(*BALL))
    ball.CreateRadiusAttr(1.0)
    ball.CreateDisplayColorAttr([Gf.Vec3f(1.0, 0.0, 0.0)])
    stage.GetRootLayer().Save()
    return path


def _ndc_to_pixel(m, point, width, height):
    p = np.append(point, 1.0) @ m  # row vector, as Imath
    x, y = p[0] / p[3], p[1] / p[3]
    return (x + 1.0) / 2.0 * width, (1.0 - y) / 2.0 * height  # pixel column, row (row 0 at the top)


def test_world_to_ndc_puts_the_ball_where_the_image_shows_it(tmp_path):
    scene = _scene(tmp_path / "s.usda")
    out = tmp_path / "r.exr"
    assert main(["render", str(scene), "--frame", "1", "--res", "48x32", "--shading", "albedo", "-q",
                 "-o", str(out)]) == 0
    inp = oiio.ImageInput.open(str(out))
    spec = inp.spec()
    img = inp.read_image(oiio.FLOAT)
    inp.close()
    assert spec.getattribute("Software").startswith("minwarp ")
    assert float(spec.getattribute("minwarp:frame")) == 1.0
    w2c = np.array(spec.getattribute("worldToCamera"), np.float64).reshape(4, 4)
    w2ndc = np.array(spec.getattribute("worldToNDC"), np.float64).reshape(4, 4)
    # the camera sits at its translation: worldToCamera maps it to the origin, the ball ahead (-Z)
    cam_pos = np.array([1.0, -0.5, 20.0, 1.0]) @ w2c
    np.testing.assert_allclose(cam_pos[:3], 0.0, atol=1e-4)
    assert (np.append(BALL, 1.0) @ w2c)[2] < 0.0
    red = (img[..., 0] > 0.5) & (img[..., 1] < 0.2)
    rows, cols = np.nonzero(red)
    col, row = _ndc_to_pixel(w2ndc, BALL, 48, 32)
    assert abs(col - (cols.mean() + 0.5)) < 0.6 and abs(row - (rows.mean() + 0.5)) < 0.6, (col, row, cols.mean(), rows.mean())


def test_a_guard_band_does_not_change_the_frame_matrices():
    """The LDI's camera is widened by g pixels a side (planner.guard); the frame's matrices are
    those of the unwidened camera."""
    cam = CameraState("/c", np.eye(4), 3.5, 3.6, 2.4, clipping_range=(0.1, 100.0))
    width, height, g = 40, 30, 5
    wide = widen_camera(cam, width, height, g)
    a = camera_matrices(cam, width, height)["worldToNDC"]
    b = camera_matrices(wide, width, height, guard=g)["worldToNDC"]
    np.testing.assert_allclose(a, b, rtol=1e-12)
    p = np.array([1.0, -0.5, -10.0, 1.0]) @ a
    assert abs(p[0] / p[3]) < 1.0 and abs(p[1] / p[3]) < 1.0
