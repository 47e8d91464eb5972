"""The guard band end to end: an object that enters the frame within the shutter renders as a
streak, the band is as wide as the sources that reach the frame (and capped), and a shot
without effects renders as it did without a band."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from flowschema.images import read_rgba
from tools.cli import main
from tools.quality import ssim_psnr

#: camera at z = 20, focal length 3.5, horizontal aperture 3.6 (scene units): the plane z = 0
#: spans x in +-20 * 1.8 / 3.5 = +-10.29 units across the frame
HALF_WIDTH = 20.0 * 1.8 / 3.5


def crossing_stage(path, start_x=-17.0, end_x=-9.0, fstop=0.0, focus=20.0):
    """A 6 x 6 quad at z = 0 (local x in [0, 6]) translated from ``start_x`` at shutter open to
    ``end_x`` at shutter close (frame 1, shutter [0, 1]) over a dark backdrop at z = -4.

    With the defaults it is outside the frame at shutter open (x in [-17, -11]), half outside at
    the root (shutter centre, x in [-13, -7]: 2.7 units = 4.2 px at 32 px beyond the left
    border) and inside at shutter close (x in [-9, -3])."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(2)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateFStopAttr(fstop)
    cam.CreateFocusDistanceAttr(focus)
    cam.CreateShutterOpenAttr(0.0)
    cam.CreateShutterCloseAttr(1.0)
    for name, pts, color in (("Back", [(-30, -30, -4), (30, -30, -4), (30, 30, -4), (-30, 30, -4)], (0.1, 0.1, 0.1)),
                             ("Mover", [(0, -3, 0), (6, -3, 0), (6, 3, 0), (0, 3, 0)], (0.9, 0.7, 0.2))):
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mesh.CreateDisplayColorAttr([Gf.Vec3f(*color)])
    op = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Mover")).AddTranslateOp()
    if start_x != end_x:
        op.Set(Gf.Vec3d(start_x, 0, 0), 1.0)
        op.Set(Gf.Vec3d(end_x, 0, 0), 2.0)
    else:
        op.Set(Gf.Vec3d(start_x, 0, 0))
    stage.GetRootLayer().Save()
    return path


def _guard(path, res=(32, 32), **shot_kw):
    """The guard band build_flow chooses, and its LDI."""
    from tools.bake import BakeSettings, build_flow

    lines = []
    *_, ldi, _, seconds = build_flow(path, BakeSettings(res=res, shading="albedo", **shot_kw), log=lines.append)
    return ldi, next(m for m in lines if m.startswith("guard band:")), seconds


def test_an_object_entering_the_frame_in_the_shutter_renders_as_a_streak(tmp_path, capsys):
    """Before the guard band the LDI had no texels of the quad's left part (outside the frame at
    the root), and the streak missed them: 32.9 dB at --p 0.5 (30.6 dB at --p 1). Now 38.9 dB
    (31.4 dB at --p 1, where skipped cluster updates shorten the streak's leading edge)."""
    from flowschema import usd_io

    scene = crossing_stage(tmp_path / "cross.usda")
    common = [str(scene), "--res", "32x32", "--shading", "albedo"]
    assert main(["render", *common, "--p", "0.5", "--backend", "cpu", "-o", str(tmp_path / "r.exr")]) == 0
    assert main(["reference", *common, "--spp", "64", "-o", str(tmp_path / "ref.exr")]) == 0
    out = capsys.readouterr().out
    assert "guard band: 5 px" in out, out
    img, ref = read_rgba(tmp_path / "r.exr"), read_rgba(tmp_path / "ref.exr")
    assert img.shape == ref.shape == (32, 32, 4)  # the output is the frame
    ssim, psnr = ssim_psnr(img, ref)
    assert psnr >= 37.0 and ssim >= 0.98, (ssim, psnr)  # measured 38.9 dB, .991 (before: 32.9, .988)
    # the quad's part outside at the root is in the streak: full coverage at shutter close's left edge
    assert img[16, 2, 0] > 0.6 and abs(img[16, 2, 0] - ref[16, 2, 0]) < 0.08, (img[16, :8, 0], ref[16, :8, 0])
    ldi, _, _, _ = usd_io.read_plan(tmp_path / "r.plan.usdc")
    assert ldi.guard_band == 5 and (ldi.width, ldi.height) == (42, 42) and ldi.frame_size == (32, 32)
    import OpenImageIO as oiio

    assert oiio.ImageInput.open(str(tmp_path / "r.exr")).spec().getattribute("minwarp:guard_band") == "5"


def test_depth_of_field_has_no_seam_at_the_border(tmp_path):
    """A uniform backdrop out of focus: the lens rim looks past the frame's border, where an LDI
    of the frame alone had nothing (the border band blended towards black: 24.6 dB). With the
    band the border is the backdrop's colour, as in the reference."""
    scene = crossing_stage(tmp_path / "dof.usda", start_x=-3.0, end_x=-3.0, fstop=2.0, focus=5.0)
    common = [str(scene), "--res", "32x32", "--shading", "albedo"]
    # the fixed plan (--tolerance 0): its border is exact; the default tolerance (2 % relative
    # error) leaves 0.011 there by design (issue 12)
    assert main(["render", *common, "--tolerance", "0", "--backend", "cpu", "-o", str(tmp_path / "r.exr")]) == 0
    assert main(["reference", *common, "--spp", "32", "-o", str(tmp_path / "ref.exr")]) == 0
    img, ref = read_rgba(tmp_path / "r.exr"), read_rgba(tmp_path / "ref.exr")
    border = np.ones((32, 32), bool)
    border[3:-3, 3:-3] = False
    err = np.abs(img[..., :3] - ref[..., :3])[border]
    assert err.max() < 0.01, err.max()  # measured 0 (before: 0.066)
    assert ssim_psnr(img, ref)[1] >= 31.0  # measured 33.9 dB (before: 28.0)


def test_the_band_reaches_as_far_as_the_sources_that_enter_the_frame(tmp_path):
    scene = crossing_stage(tmp_path / "cross.usda")
    ldi, line, _ = _guard(scene)
    # the quad's left edge at the root: x = -13 units = 16 - 13 * 16 / 10.29 = -4.22 px; the
    # farthest pixel centre on it is 3.5 px outside, + 1.5 px margin -> 5 px
    left_edge = 16.0 - 13.0 * 16.0 / HALF_WIDTH
    assert f"sources up to {np.floor(-left_edge - 0.5) + 0.5:.1f} px outside" in line, line
    assert ldi.guard_band == 5 >= -left_edge + 0.5
    # the widened LDI holds the quad's texels outside the frame: columns g - 4 .. g - 1
    mover = ldi.object_paths.index("/World/Mover")
    row = ldi.object_id[0, 21]
    assert np.all(row[1:5] == mover) and row[0] != mover, row[:8]


def test_depth_of_field_reaches_as_far_as_the_blur_at_the_border(tmp_path):
    # a static quad at depth 20 focused at 5: the lens rim moves it by f R (1/d_f - 1/z) on film
    scene = crossing_stage(tmp_path / "dof.usda", start_x=-3.0, end_x=-3.0, fstop=2.0, focus=5.0)
    _, line, _ = _guard(scene)
    f, r = 3.5, 3.5 / (2.0 * 2.0)
    blur_px = f * r * (1.0 / 5.0 - 1.0 / 24.0) / (3.6 / 32)  # the backdrop at the border, depth 24: 4.3 px
    reach = float(line.split("sources up to ")[1].split(" px")[0])
    assert blur_px - 1.0 <= reach <= blur_px, (reach, blur_px, line)  # pixel centres outside by <= the blur
    assert "lens_u" in line


def test_the_band_is_capped_at_a_quarter_of_the_frame(tmp_path):
    scene = crossing_stage(tmp_path / "fast.usda", start_x=-40.0, end_x=0.0)  # 62 px of motion at 32 px
    ldi, line, _ = _guard(scene)
    assert ldi.guard_band == 8 and "capped at 0.25 x the frame's longer side = 8 px" in line, line


def test_a_shot_without_effects_has_no_band_and_the_same_ldi(tmp_path):
    from planner.effects import resolve_effects
    from planner.ldi import render_ldi
    from tools.shot import Shot

    scene = crossing_stage(tmp_path / "still.usda", start_x=-13.0, end_x=-13.0)
    ldi, line, seconds = _guard(scene)
    assert ldi.guard_band == 0 and (ldi.width, ldi.height) == (32, 32)
    assert "guard band: 0 px, no sample dimension" in line and seconds["guard"] < 0.5
    shot = Shot.open(scene)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    plain = render_ldi(shot.snapshot(effects.root_time), 32, 32, 4, "albedo", shot.frame)
    for name in ("color", "depth", "position", "normal", "object_id", "bary"):  # the layers the shot keeps
        np.testing.assert_array_equal(getattr(ldi, name), getattr(plain, name)[:ldi.layer_count])
    assert ldi.camera.horizontal_aperture == plain.camera.horizontal_aperture  # the camera itself


@pytest.mark.parametrize("guard", [0, 4])
def test_the_flow_of_a_widened_ldi_is_the_frame_flow_shifted(tmp_path, guard):
    """The guarded shot's flow at any sample equals the frame's, g pixels over (same depth)."""
    from planner.domain import build_domain
    from planner.effects import resolve_effects
    from planner.flow.compose import FlowContext, exact_flow
    from planner.ldi import render_ldi
    from tools.shot import Shot

    scene = crossing_stage(tmp_path / "both.usda", fstop=2.0, focus=12.0)
    shot = Shot.open(scene)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    domain = build_domain(effects)
    wide = shot.guarded(24, 16, guard)
    frame_ldi = render_ldi(shot.snapshot(effects.root_time), 24, 16, 2, "albedo", shot.frame)
    wide_ldi = render_ldi(wide.snapshot(effects.root_time), 24 + 2 * guard, 16 + 2 * guard, 2, "albedo", shot.frame)
    samples = np.array([[0.0, 0.0, 0.0], [-1.0, 0.6, 0.0], [0.7, -0.3, 0.5]])
    f = exact_flow(frame_ldi, domain, samples, FlowContext(shot, effects.shutter))
    g = exact_flow(wide_ldi, domain, samples, FlowContext(wide, effects.shutter))
    inner = g[:, :, guard:guard + 16, guard:guard + 24]
    both = np.all(np.isfinite(f), -1) & np.all(np.isfinite(inner), -1)
    assert both[:, 0].mean() > 0.9
    np.testing.assert_allclose(inner[both][:, :2] - guard, f[both][:, :2], atol=1e-4)  # pixels
    np.testing.assert_allclose(inner[both][:, 2], f[both][:, 2], rtol=1e-6)  # depth, scene units


def test_info_reports_the_guard_band_and_the_output_frame(tmp_path, capsys):
    """``minwarp info`` reads g from the LDI side-car's header: the layer's resolution is W + 2g."""
    import json

    import examples

    scene = examples.SHOTS["garden"].author(tmp_path / "garden" / "garden.usda")  # depth of field: g > 0
    plan = tmp_path / "p.usdc"
    assert main(["bake", str(scene), "--res", "32x24", "--shading", "albedo", "-o", str(plan)]) == 0
    capsys.readouterr()
    assert main(["info", "--json", str(plan)]) == 0
    data = json.loads(capsys.readouterr().out)
    g = data["guard_band"]
    assert g > 0
    assert data["output_resolution"] == [32, 24]
    assert data["resolution"] == [32 + 2 * g, 24 + 2 * g]
