"""The camera model and depth of field agree with an independent renderer (Mitsuba 3).

An unlit (albedo) USD scene with thin-lens depth of field is rendered by ``minwarp reference``
and by Mitsuba 3 (:mod:`tools.mitsuba`: its ``thinlens`` sensor, every shape an area emitter of
radiance = albedo, so both images are the albedo seen through the same lens). Both use a box
pixel filter.
"""

from __future__ import annotations

import pytest
from pxr import Gf, Usd, UsdGeom

from planner.effects import resolve_effects
from tools.quality import ssim_psnr
from tools.reference import render_reference
from tools.shot import Shot

pytest.importorskip("mitsuba")
from tools.mitsuba import render_mitsuba  # noqa: E402
RES = 64
SPP = 64


def _author(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(1.0, 2.0, 30.0))
    cam.AddRotateXOp().Set(-4.0)
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 1000.0))
    cam.CreateFStopAttr(1.4)
    cam.CreateFocusDistanceAttr(30.0)
    shapes = [
        ("Near", UsdGeom.Sphere, (-3.0, 0.5, 18.0), (0.9, 0.2, 0.1), 1.5),
        ("Mid", UsdGeom.Cube, (1.5, 0.0, 0.0), (0.1, 0.7, 0.2), 5.0),
        ("Far", UsdGeom.Sphere, (6.0, 3.0, -25.0), (0.2, 0.3, 0.9), 6.0),
    ]
    for name, kind, pos, color, size in shapes:
        g = kind.Define(stage, f"/World/{name}")
        g.AddTranslateOp().Set(Gf.Vec3d(*pos))
        (g.CreateRadiusAttr if kind is UsdGeom.Sphere else g.CreateSizeAttr)(size)
        g.CreateDisplayColorAttr([Gf.Vec3f(*color)])
    wall = UsdGeom.Mesh.Define(stage, "/World/Wall")
    wall.CreatePointsAttr([(-60, -40, -60), (60, -40, -60), (60, 50, -60), (-60, 50, -60)])
    wall.CreateFaceVertexCountsAttr([4])
    wall.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    wall.CreateDisplayColorAttr([Gf.Vec3f(0.8, 0.8, 0.6)])
    stage.GetRootLayer().Save()
    return path


def _ssim(a, b):
    return ssim_psnr(a, b)[0]


def test_thin_lens_depth_of_field_matches_mitsuba(tmp_path):
    shot = Shot.open(_author(tmp_path / "dof.usda"))
    effects = resolve_effects(shot, shot.camera, shot.frame, "dof", "albedo")
    ours = render_reference(shot, shot.camera, shot.frame, RES, RES, SPP, effects, "albedo", seed=1).rgba[..., :3]
    theirs = render_mitsuba(shot.snapshot(effects.root_time), RES, RES, SPP, "albedo", seed=1).rgba[..., :3]
    pinhole = render_reference(
        shot, shot.camera, shot.frame, RES, RES, SPP, resolve_effects(shot, shot.camera, shot.frame, "none", "albedo"),
        "albedo", seed=1,
    ).rgba[..., :3]
    s = _ssim(ours, theirs)
    # the comparison can fail: without the lens our image must score clearly lower
    s_pinhole = _ssim(pinhole, theirs)
    assert s >= 0.95, s
    assert s_pinhole < s - 0.02, (s_pinhole, s)
