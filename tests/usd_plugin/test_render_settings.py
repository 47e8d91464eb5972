"""RenderSettings / RenderProduct give resolution and camera unless flags do (issue 14 item 7)."""

from __future__ import annotations

import pytest
from pxr import Gf, Usd, UsdGeom, UsdRender

from flowschema.ldi import Ldi
from tools.cli import main
from usd_plugin.errors import MinwarpError
from usd_plugin.render_settings import read_render_settings


def _stage(path, settings=(("/Render/Final", (40, 30), "/World/CamB"),), metadata=None, product=None, aspect=None):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    for name, x in (("CamA", -3.0), ("CamB", 3.0)):
        cam = UsdGeom.Camera.Define(stage, f"/World/{name}")
        cam.AddTranslateOp().Set(Gf.Vec3d(x, 0, 20))
        cam.CreateFocalLengthAttr(35.0)
        cam.CreateHorizontalApertureAttr(36.0)
        cam.CreateVerticalApertureAttr(27.0)
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(3.0)
    for path_, res, camera in settings:
        s = UsdRender.Settings.Define(stage, path_)
        s.CreateResolutionAttr(Gf.Vec2i(*res))
        if camera:
            s.CreateCameraRel().SetTargets([camera])
        if aspect is not None:
            s.CreatePixelAspectRatioAttr(aspect)
        if product:
            p = UsdRender.Product.Define(stage, path_ + "/Beauty")
            p.CreateResolutionAttr(Gf.Vec2i(*product))
            s.CreateProductsRel().SetTargets([p.GetPath()])
    if metadata:
        stage.SetMetadata("renderSettingsPrimPath", metadata)
    stage.GetRootLayer().Save()
    return path


def _ldi(tmp_path, scene, *flags):
    out = tmp_path / "l.exr"
    assert main(["ldi", str(scene), "--shading", "albedo", "-q", *flags, "-o", str(out)]) == 0
    return Ldi.read_exr(out)


def test_resolution_and_camera_come_from_the_render_settings(tmp_path):
    scene = _stage(tmp_path / "s.usda")
    ldi = _ldi(tmp_path, scene)
    assert (ldi.width, ldi.height) == (40, 30) and ldi.camera.prim_path == "/World/CamB"
    ldi = _ldi(tmp_path, scene, "--res", "16x12", "--camera", "/World/CamA")  # flags win
    assert (ldi.width, ldi.height) == (16, 12) and ldi.camera.prim_path == "/World/CamA"


def test_a_product_overrides_its_settings(tmp_path):
    scene = _stage(tmp_path / "s.usda", product=(24, 18))
    ldi = _ldi(tmp_path, scene)
    assert (ldi.width, ldi.height) == (24, 18) and ldi.camera.prim_path == "/World/CamB"


def test_several_settings_need_a_choice(tmp_path, capsys):
    two = (("/Render/A", (20, 10), "/World/CamA"), ("/Render/B", (30, 10), "/World/CamB"))
    scene = _stage(tmp_path / "s.usda", settings=two)
    assert main(["ldi", str(scene), "-o", str(tmp_path / "l.exr")]) == 2
    err = capsys.readouterr().err
    assert "2 RenderSettings prims" in err and "/Render/A" in err and "--render-settings" in err
    ldi = _ldi(tmp_path, scene, "--render-settings", "/Render/B")
    assert (ldi.width, ldi.height) == (30, 10) and ldi.camera.prim_path == "/World/CamB"
    scene = _stage(tmp_path / "m.usda", settings=two, metadata="/Render/A")
    ldi = _ldi(tmp_path, scene)
    assert (ldi.width, ldi.height) == (20, 10) and ldi.camera.prim_path == "/World/CamA"


def test_bad_settings_are_one_line(tmp_path):
    stage = Usd.Stage.Open(str(_stage(tmp_path / "a.usda", aspect=2.0)))
    with pytest.raises(MinwarpError, match="pixelAspectRatio = 2: only square pixels"):
        read_render_settings(stage)
    stage = Usd.Stage.Open(str(_stage(tmp_path / "b.usda")))
    with pytest.raises(MinwarpError, match="no RenderSettings prim there"):
        read_render_settings(stage, "/World/Ball")
    none = Usd.Stage.CreateInMemory()
    assert read_render_settings(none) is None
