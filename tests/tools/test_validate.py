"""``minwarp validate`` and ``minwarp package`` (issue 14 item 6): plan layers carry the scene's
stage metadata, pass USD's own validators and minwarp's, and a broken plan is one line per
problem with exit 2."""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from flowschema.images import read_rgba
from tools.cli import main

FLAGS = ["--res", "20x20", "--shading", "albedo", "-q"]


def _scene(path):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(30.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateFStopAttr(2.0)
    cam.CreateFocusDistanceAttr(20.0)
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(3.0)
    ball.CreateDisplayColorAttr([Gf.Vec3f(0.9, 0.2, 0.1)])
    stage.GetRootLayer().Save()
    return path


def test_a_baked_plan_carries_the_scene_metadata_and_validates(tmp_path, capsys):
    scene = _scene(tmp_path / "shot.usda")
    plan = tmp_path / "plan.usdc"
    assert main(["bake", str(scene), "--frame", "7", *FLAGS, "-o", str(plan)]) == 0
    stage = Usd.Stage.Open(str(plan))
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 30.0
    assert stage.GetStartTimeCode() == stage.GetEndTimeCode() == 7.0
    assert "minwarp:version" in stage.GetRootLayer().customLayerData
    capsys.readouterr()
    assert main(["validate", str(plan)]) == 0
    assert capsys.readouterr().out.strip() == f"{plan}: valid"
    assert main(["validate", str(scene)]) == 0  # a scene is checked with USD's validators alone


def test_problems_are_one_line_each_and_exit_2(tmp_path, capsys):
    scene = _scene(tmp_path / "shot.usda")
    plan = tmp_path / "plan.usdc"
    assert main(["bake", str(scene), "--frame", "1", *FLAGS, "-o", str(plan)]) == 0
    layer = Sdf.Layer.FindOrOpen(str(plan))   # a plan written before the metadata existed
    layer.pseudoRoot.ClearInfo("upAxis")
    layer.Save()
    (tmp_path / "plan.flow.exr").unlink()     # ... with a lost side-car
    capsys.readouterr()
    assert main(["validate", str(plan)]) == 2
    captured = capsys.readouterr()
    lines = captured.out.strip().splitlines()
    assert any("upAxis" in line and "usdGeomValidators:StageMetadataChecker" in line for line in lines), lines
    assert any("plan.flow.exr" in line for line in lines), lines
    assert all(line.startswith(("error: ", "warning: ")) for line in lines)
    assert captured.err.strip().startswith(f"minwarp: {plan}: ")
    assert main(["validate", str(tmp_path / "nothing.usdc")]) == 2


def test_package_replays_like_the_layer(tmp_path, capsys):
    scene = _scene(tmp_path / "shot.usda")
    plan = tmp_path / "plan.usdc"
    assert main(["bake", str(scene), "--frame", "1", *FLAGS, "-o", str(plan)]) == 0
    assert main(["package", str(plan), "-o", str(tmp_path / "plan.usdz")]) == 0
    assert main(["validate", str(tmp_path / "plan.usdz")]) == 0
    assert main(["replay", str(tmp_path / "plan.usdz"), "-q", "-o", str(tmp_path / "z.exr")]) == 0
    assert main(["replay", str(plan), "-q", "-o", str(tmp_path / "c.exr")]) == 0
    np.testing.assert_array_equal(read_rgba(tmp_path / "z.exr"), read_rgba(tmp_path / "c.exr"))
    assert main(["package", str(plan), "-o", str(tmp_path / "plan.zip")]) == 2
