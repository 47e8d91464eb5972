"""Odd scene values through the ``minwarp`` command (issue 19, items 3, 4, 6): each is one line
``minwarp: ...`` naming the prim / attribute or flag, exit 2, no output file; or, for a scaled
camera, the documented "scale removed" warning on stderr.

Before: a RectLight with NaN intensity was replaced by the default lights and one with a
negative width rendered black (both only said "no area light"); a camera scaled by 0 rendered;
the scale warning never printed; ``shutter:open = nan`` raised ValueError; ``--frame 1e300``
succeeded.
"""

from __future__ import annotations

import pytest
from pxr import Gf, UsdLux

from tests.usd_plugin.stages import add_camera, add_quad, new_stage
from tools.cli import main


def _shot(path, light=None, camera=None):
    """A quad under a RectLight, seen by /World/Cam; ``light(rect)`` / ``camera(cam)`` edit them."""
    stage = new_stage()
    add_quad(stage, size=4.0)
    cam = add_camera(stage)
    rect = UsdLux.RectLight.Define(stage, "/World/Rect")
    rect.CreateWidthAttr(1.0)
    rect.CreateHeightAttr(1.0)
    rect.CreateIntensityAttr(5.0)
    rect.AddTranslateOp().Set(Gf.Vec3d(2.0, 2.0, 3.0))
    if light is not None:
        light(rect)
    if camera is not None:
        camera(cam)
    stage.Export(str(path))
    return path


def _fails(capsys, argv, *needles):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and err[0].startswith("minwarp: "), err
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


@pytest.mark.parametrize("edit, needles", [
    (lambda r: r.GetIntensityAttr().Set(float("nan")), ("/World/Rect.inputs:intensity", "nan")),
    (lambda r: r.GetIntensityAttr().Set(-1.0), ("/World/Rect.inputs:intensity", ">= 0")),
    (lambda r: r.GetWidthAttr().Set(-1.0), ("/World/Rect.inputs:width", "> 0")),
    (lambda r: r.GetHeightAttr().Set(float("inf")), ("/World/Rect.inputs:height",)),
    (lambda r: r.CreateColorAttr(Gf.Vec3f(1.0, float("nan"), 1.0)), ("/World/Rect.inputs:color",)),
    (lambda r: r.CreateExposureAttr(float("nan")), ("/World/Rect.inputs:exposure",)),
])
@pytest.mark.parametrize("verb", ["ldi", "render"])
def test_bad_rect_light_is_one_line_naming_the_attribute(tmp_path, capsys, edit, needles, verb):
    scene = _shot(tmp_path / "s.usda", light=edit)
    out = tmp_path / "o.exr"
    _fails(capsys, [verb, str(scene), "--res", "16x16", "-o", str(out)], *needles)
    assert list(tmp_path.glob("o*")) == []


def test_good_rect_light_gives_soft_shadows(tmp_path, capsys):
    """The control: the same shot with sane values plans the light dimensions."""
    from planner.effects import resolve_effects
    from tools.shot import Shot

    shot = Shot.open(_shot(tmp_path / "s.usda"))
    assert resolve_effects(shot, shot.camera, shot.frame).shadows


def test_camera_scaled_by_zero_is_refused(tmp_path, capsys):
    scene = _shot(tmp_path / "s.usda", camera=lambda c: c.AddScaleOp().Set(Gf.Vec3f(1.0, 0.0, 1.0)))
    _fails(capsys, ["ldi", str(scene), "--res", "16x16", "-o", str(tmp_path / "o.exr")],
           "/World/Cam.xformOpOrder", "singular")
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.parametrize("verb", ["ldi", "reference", "render"])
def test_scaled_camera_warns_that_the_scale_is_removed(tmp_path, capsys, verb):
    scene = _shot(tmp_path / "s.usda", camera=lambda c: c.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0)))
    argv = [verb, str(scene), "--res", "8x8", "--shading", "albedo", "-o", str(tmp_path / "o.exr")]
    assert main(argv + (["--spp", "1"] if verb == "reference" else [])) == 0
    err = capsys.readouterr().err
    assert "minwarp: warning: camera /World/Cam has a scaled or mirrored transform: scale removed" in err


@pytest.mark.parametrize("attr", ["shutter:open", "shutter:close", "focusDistance"])
def test_nan_camera_value_is_one_line(tmp_path, capsys, attr):
    scene = _shot(tmp_path / "s.usda", camera=lambda c: c.GetPrim().GetAttribute(attr).Set(float("nan")))
    _fails(capsys, ["render", str(scene), "--res", "8x8", "-o", str(tmp_path / "o.exr")], f"/World/Cam.{attr}", "nan")
    assert list(tmp_path.glob("o*")) == []


def test_inverted_clipping_range_is_one_line(tmp_path, capsys):
    scene = _shot(tmp_path / "s.usda", camera=lambda c: c.CreateClippingRangeAttr(Gf.Vec2f(100.0, 1.0)))
    _fails(capsys, ["ldi", str(scene), "--res", "8x8", "-o", str(tmp_path / "o.exr")],
           "/World/Cam.clippingRange = (100, 1)")


@pytest.mark.parametrize("frame", ["1e300", "-2e9", "inf", "nan"])
def test_absurd_frame_is_one_line(tmp_path, capsys, frame):
    scene = _shot(tmp_path / "s.usda")
    _fails(capsys, ["ldi", str(scene), f"--frame={frame}", "--res", "8x8", "-o", str(tmp_path / "o.exr")], "--frame")
    assert not (tmp_path / "o.exr").exists()


def test_large_but_representable_frame_renders(tmp_path, capsys):
    scene = _shot(tmp_path / "s.usda")
    assert main(["ldi", str(scene), "--frame", "1e8", "--res", "8x8", "-o", str(tmp_path / "o.exr")]) == 0

