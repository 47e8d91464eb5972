"""``minwarp view`` (issue 15): the viewport is the render's image, the modes show what the plan
holds, a click refocuses without re-shading, and the window's screenshot (Xvfb) equals the
render."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from pxr import Gf, Usd, UsdGeom

from tools.bake import BakeSettings
from tools.cli import main
from tools.quality import ssim_psnr
from tools.view import window
from tools.view.session import open_session
from usd_plugin.errors import MinwarpError

REPO = Path(__file__).resolve().parents[2]
RES = (48, 40)


def _scene(path, fstop=2.0):
    """A near ball (camera depth 10) before a far wall (camera depth 40), focused on the wall."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(30.0)
    cam.CreateFStopAttr(fstop)
    cam.CreateFocusDistanceAttr(40.0)
    wall = UsdGeom.Mesh.Define(stage, "/World/Wall")
    wall.CreatePointsAttr([(-60, -60, -20), (60, -60, -20), (60, 60, -20), (-60, 60, -20)])
    wall.CreateFaceVertexCountsAttr([4])
    wall.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    wall.CreateDisplayColorAttr([Gf.Vec3f(0.2, 0.3, 0.8)])
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 11.0))
    ball.CreateRadiusAttr(1.0)
    ball.CreateDisplayColorAttr([Gf.Vec3f(1.0, 0.9, 0.1)])
    stage.GetRootLayer().Save()
    return path


def _settings(**kw):
    return BakeSettings(res=RES, shading="albedo", **kw)


def _png(path):
    return np.asarray(Image.open(path).convert("RGB"))


def test_the_viewport_is_the_render(tmp_path):
    scene = _scene(tmp_path / "s.usda")
    assert main(["render", str(scene), "--res", "48x40", "--shading", "albedo", "--backend", "cpu", "-q",
                 "-o", str(tmp_path / "r.exr")]) == 0
    session = open_session(scene, _settings(), backend="cpu")
    updates = []
    session.start_replay(lambda: updates.append(session.status.done))
    session.wait()
    assert updates[0] < session.plan.n_samples and updates[-1] == session.plan.n_samples  # progressive
    assert updates == sorted(updates)
    # baked in memory the flow weights stay float32 (the plan file stores half): nearly the render
    assert ssim_psnr(session.viewport() / 255.0, _png(tmp_path / "r.png") / 255.0)[0] >= 0.98
    on_plan = open_session(tmp_path / "r.plan.usdc", _settings(), backend="cpu")  # the render's own plan
    on_plan.start_replay()
    on_plan.wait()
    np.testing.assert_array_equal(on_plan.viewport(), _png(tmp_path / "r.png"))
    on_plan.exposure = 1.0  # one stop brighter
    assert on_plan.viewport().astype(int).sum() > _png(tmp_path / "r.png").astype(int).sum()


def test_the_status_line_shows_the_stop_rules_estimate(tmp_path):
    """The estimated error the viewer shows is the one `minwarp render` writes in its header for
    the same plan; a plan without nested levels shows none."""
    import OpenImageIO as oiio

    scene = _scene(tmp_path / "s.usda")
    out = tmp_path / "r.exr"
    assert main(["render", str(scene), "--res", "48x40", "--shading", "albedo", "--backend", "cpu", "-q",
                 "--tolerance", "0.005", "-o", str(out)]) == 0
    header = oiio.ImageInput.open(str(out))
    written = float(header.spec().get_string_attribute("minwarp:estimatedError"))
    header.close()
    session = open_session(tmp_path / "r.plan.usdc", _settings(), backend="cpu")
    session.start_replay()
    session.wait()
    assert session.status.tolerance == 0.005
    assert session.status.estimated_error == pytest.approx(written, rel=1e-5)
    assert f"est. error {written:.4f}" in window.status_lines(session)[0]
    fixed = open_session(scene, _settings(tolerance=0.0), backend="cpu")
    fixed.start_replay()
    fixed.wait()
    assert not np.isfinite(fixed.status.estimated_error)
    assert "est. error" not in window.status_lines(fixed)[0]


def test_an_ocio_display_transforms_the_viewport(tmp_path, capsys):
    """OCIO's sRGB display without tone mapping is the previews' sRGB encoding (an independent
    implementation of the same curve: within one code value); its ACES 2.0 view tone-maps (a
    different picture); 'o' switches back; unknown names are one line naming the choices."""
    from tools.view.display import ocio_display

    scene = _scene(tmp_path / "s.usda")
    plain = open_session(scene, _settings(), backend="cpu")
    plain.start_replay()
    plain.wait()
    srgb = plain.viewport().astype(int)
    untoned = dataclasses.replace(plain, display=ocio_display("sRGB - Display", "Un-tone-mapped"))
    assert np.abs(untoned.viewport().astype(int) - srgb).max() <= 1
    aces = dataclasses.replace(plain, display=ocio_display("sRGB - Display", None))  # the config's default view
    assert aces.display.view.startswith("ACES")
    toned = aces.viewport().astype(int)
    assert np.abs(toned - srgb).mean() > 5.0
    assert "OCIO sRGB - Display / ACES" in window.status_lines(aces)[0]
    aces.use_display = False  # the 'o' key
    np.testing.assert_array_equal(aces.viewport(), srgb)
    aces.use_display = True
    aces.set_mode("depth")  # a picture, not radiance: not transformed
    np.testing.assert_array_equal(aces.viewport(), dataclasses.replace(aces, display=None).viewport())
    with pytest.raises(MinwarpError, match="--ocio-view 'Nope'.*Un-tone-mapped"):
        ocio_display("sRGB - Display", "Nope")
    assert main(["view", str(scene), "--res", "48x40", "--ocio-display", "Nope", "--screenshot",
                 str(tmp_path / "x.png")]) == 2
    assert "--ocio-display 'Nope'" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "x.png").exists()


def test_a_screenshot_of_each_mode(tmp_path, capsys, monkeypatch):
    """`--mode` / `--index` open the viewer (and its `--screenshot`) in a mode: the depth mode's and
    LDI layer 2's screenshots are those modes' viewports; a mode the plan lacks is one line."""
    monkeypatch.delenv("DISPLAY", raising=False)  # the headless path: the same pixels as the window
    scene = _scene(tmp_path / "s.usda")
    common = ["view", str(scene), "--res", "48x40", "--shading", "albedo", "--backend", "cpu", "-q"]
    assert main([*common, "--mode", "depth", "--screenshot", str(tmp_path / "d.png")]) == 0
    assert main([*common, "--mode", "layer", "--index", "1", "--screenshot", str(tmp_path / "l.png")]) == 0
    session = open_session(scene, _settings(), backend="cpu")
    session.set_mode("depth")
    np.testing.assert_array_equal(_png(tmp_path / "d.png"), session.viewport())
    session.set_mode("layer")
    session.scrub(1)
    np.testing.assert_array_equal(_png(tmp_path / "l.png"), session.viewport())
    assert not np.array_equal(_png(tmp_path / "d.png"), _png(tmp_path / "l.png"))
    assert main([*common, "--mode", "anaglyph", "--screenshot", str(tmp_path / "a.png")]) == 2
    assert "--mode anaglyph: this plan's outputs offer beauty" in capsys.readouterr().err.strip().splitlines()[-1]
    assert not (tmp_path / "a.png").exists()


def test_a_click_refocuses_without_reshading(tmp_path):
    scene = _scene(tmp_path / "s.usda")
    session = open_session(scene, _settings(), backend="cpu")
    session.start_replay()
    session.wait()
    blurred = session.current_image().copy()
    ldi = session.ldi
    w, h = ldi.frame_size
    x, y = w // 2, h // 2  # the ball
    seconds = window.click(session, x, y)  # what a mouse press does
    assert seconds is not None and seconds > 0.0
    session.wait()
    assert session.ldi is ldi or "re-shaded" in session.status.message
    focus = session.shot.camera_at(session.shot.frame).focus_distance
    assert abs(focus - 8.0) < 0.2  # the ball's front, 9 - 1 in front of the camera at 20 - 11
    ref = tmp_path / "ref.exr"
    assert main(["reference", str(scene), "--res", "48x40", "--shading", "albedo", "--spp", "64", "-q",
                 "--focus-distance", str(focus), "-o", str(ref)]) == 0
    from flowschema.images import read_rgba

    truth = read_rgba(ref)
    before, after = ssim_psnr(blurred, truth), ssim_psnr(session.current_image(), truth)
    assert after[0] > before[0] + 0.02 and after[1] > before[1], (before, after)
    print(f"refocus {seconds:.2f} s ({session.status.message or 'no re-shading'}); SSIM/PSNR against the "
          f"reference at the new focus: before {before[0]:.3f}/{before[1]:.1f} dB, after {after[0]:.3f}/{after[1]:.1f} dB")
    shaded = session.ldi
    assert window.click(session, 2, 2) is not None  # back onto the wall: its guard band suffices
    session.wait()
    assert session.ldi is shaded and session.status.message == ""  # nothing re-shaded
    assert abs(session.shot.camera_at(session.shot.frame).focus_distance - 40.0) < 0.5
    assert window.click(session, w + 5, 0) is None  # outside the viewport: nothing
    assert "ball" not in session.status.message


def test_modes_follow_the_outputs(tmp_path):
    scene = _scene(tmp_path / "s.usda")
    session = open_session(scene, _settings(outputs="stereo"), backend="cpu")
    assert session.modes() == ["left", "right", "anaglyph", "layer", "depth", "flow"]
    session.start_replay()
    session.wait()
    session.set_mode("left")
    left = session.current_image()
    session.set_mode("right")
    right = session.current_image()
    assert not np.array_equal(left, right)
    session.set_mode("anaglyph")
    ana = session.current_image()
    np.testing.assert_array_equal(ana[..., 0], left[..., 0])
    np.testing.assert_array_equal(ana[..., 1:], right[..., 1:])
    for mode in ("layer", "depth", "flow"):
        session.set_mode(mode)
        assert session.viewport().shape == (RES[1], RES[0], 3)
    session.set_mode("flow")
    session.scrub(10 ** 6)
    assert session.index == session.plan.n_samples - 1
    flows = session.viewport()
    session.scrub(-(10 ** 6))
    assert session.index == 0 and not np.array_equal(flows, session.viewport())  # sample 0 is the root
    with pytest.raises(Exception, match="offers"):
        session.set_mode("beauty")


def test_a_reference_gives_ab_and_metrics(tmp_path, capsys):
    scene = _scene(tmp_path / "s.usda")
    ref = tmp_path / "ref.exr"
    assert main(["reference", str(scene), "--res", "48x40", "--shading", "albedo", "--spp", "16", "-q",
                 "-o", str(ref)]) == 0
    session = open_session(scene, _settings(), backend="cpu", reference=ref)
    session.start_replay()
    session.wait()
    ssim, psnr = session.metrics()
    assert 0.8 < ssim <= 1.0 and psnr > 20.0
    session.show_reference = True
    np.testing.assert_array_equal(session.viewport(), _png(tmp_path / "ref.png"))
    assert main(["view", str(scene), "--res", "32x32", "--reference", str(ref), "--screenshot",
                 str(tmp_path / "x.png")]) == 2
    assert "48x40, the shot is 32x32" in capsys.readouterr().err


def test_without_a_display_the_window_is_one_line(tmp_path, capsys, monkeypatch):
    scene = _scene(tmp_path / "s.usda")
    monkeypatch.delenv("DISPLAY", raising=False)
    assert main(["view", str(scene), "--res", "24x20", "--shading", "albedo", "--backend", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and err[-1].startswith("minwarp: cannot open a window")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("xvfb-run") is None, reason="xvfb-run (Debian xvfb) is not installed")
def test_the_window_screenshot_under_xvfb_is_the_render(tmp_path):
    scene = _scene(tmp_path / "s.usda")
    assert main(["render", str(scene), "--res", "48x40", "--shading", "albedo", "--backend", "cpu", "-q",
                 "-o", str(tmp_path / "r.exr")]) == 0
    shot = tmp_path / "window.png"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 800x600x24", sys.executable, "-m", "tools.cli", "view",
                           str(scene), "--res", "48x40", "--shading", "albedo", "--backend", "cpu",
                           "--screenshot", str(shot)], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    a, b = _png(shot), _png(tmp_path / "r.png")
    assert a.shape == b.shape
    assert ssim_psnr(a / 255.0, b / 255.0)[0] >= 0.98
    on_plan = tmp_path / "plan_window.png"  # on the render's own plan: the same pixels
    proc = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 800x600x24", sys.executable, "-m", "tools.cli", "view",
                           str(tmp_path / "r.plan.usdc"), "--backend", "cpu", "--screenshot", str(on_plan)],
                          capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    np.testing.assert_array_equal(_png(on_plan), b)
