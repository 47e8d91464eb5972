"""The ``minwarp ldi`` / ``minwarp reference`` commands: outputs, and bad input → one line, exit 2, no file."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from flowschema.images import read_rgba
from flowschema.ldi import Ldi
from tools.cli import main


def _stage(path, *, cameras=("/World/Camera",), points=None, fstop=0.0, shutter=(0.0, 0.0), geometry=True):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    for cam_path in cameras:
        cam = UsdGeom.Camera.Define(stage, cam_path)
        cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
        cam.CreateFocalLengthAttr(35.0)
        cam.CreateHorizontalApertureAttr(36.0)
        cam.CreateVerticalApertureAttr(36.0)
        cam.CreateFStopAttr(fstop)
        cam.CreateFocusDistanceAttr(20.0)
        cam.CreateShutterOpenAttr(shutter[0])
        cam.CreateShutterCloseAttr(shutter[1])
    if geometry:
        mesh = UsdGeom.Mesh.Define(stage, "/World/Quad")
        pts = points if points is not None else [(-20, -20, 0), (20, -20, 0), (20, 20, 0), (-20, 20, 0)]
        mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in pts])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mesh.CreateDisplayColorAttr([Gf.Vec3f(0.2, 0.6, 0.9)])
        UsdGeom.Xform.Define(stage, "/World/NotACamera")
    stage.GetRootLayer().Save()
    return path


def _fails(capsys, argv, *needles):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("minwarp: "), err
    for n in needles:
        assert n in err[0], (n, err[0])
    return err[0]


def test_ldi_and_reference_write_their_files(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda", fstop=2.0)
    assert main(["ldi", str(scene), "--res", "32x24", "-o", str(tmp_path / "ldi.exr")]) == 0
    ldi = Ldi.read_exr(tmp_path / "ldi.exr")
    assert (ldi.width, ldi.height) == (32, 24)
    assert ldi.coverage[0].all()  # the quad fills the view
    rc = main(["reference", str(scene), "--res", "32x24", "--spp", "4", "--shading", "albedo", "-o", str(tmp_path / "r.exr")])
    assert rc == 0
    rgba = read_rgba(tmp_path / "r.exr")
    assert rgba.shape == (24, 32, 4)
    np.testing.assert_allclose(rgba[..., :3], np.broadcast_to([0.2, 0.6, 0.9], (24, 32, 3)), atol=1e-6)
    np.testing.assert_allclose(rgba[..., 3], 1.0)
    assert (tmp_path / "r.png").is_file()
    assert "dof" in capsys.readouterr().out


@pytest.mark.parametrize("verb", ["ldi", "reference"])
def test_missing_file(tmp_path, capsys, verb):
    out = tmp_path / "o.exr"
    _fails(capsys, [verb, str(tmp_path / "nope.usda"), "-o", str(out)], "nope.usda")
    assert not out.exists()


def test_no_geometry(tmp_path, capsys):
    scene = _stage(tmp_path / "empty.usda", geometry=False)
    _fails(capsys, ["ldi", str(scene), "-o", str(tmp_path / "o.exr")], "empty.usda", "geometry")
    assert list(tmp_path.glob("*.exr")) == []


def test_camera_that_is_not_a_camera(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    _fails(capsys, ["ldi", str(scene), "--camera", "/World/NotACamera", "-o", str(tmp_path / "o.exr")], "/World/NotACamera")
    assert not (tmp_path / "o.exr").exists()


def test_several_cameras_need_a_choice(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda", cameras=("/World/A", "/World/B"))
    _fails(capsys, ["reference", str(scene), "--spp", "1", "-o", str(tmp_path / "o.exr")], "/World/A", "/World/B")
    assert main(["ldi", str(scene), "--camera", "/World/B", "--res", "8x8", "-o", str(tmp_path / "o.exr")]) == 0


def test_nan_points(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda", points=[(-5, -5, 0), (5, float("nan"), 0), (5, 5, 0), (-5, 5, 0)])
    _fails(capsys, ["ldi", str(scene), "-o", str(tmp_path / "o.exr")], "/World/Quad", "points")
    assert not (tmp_path / "o.exr").exists()


def test_negative_fstop(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    _fails(capsys, ["reference", str(scene), "--fstop", "-1", "-o", str(tmp_path / "o.exr")], "--fstop")
    authored = _stage(tmp_path / "neg.usda", fstop=-2.0)
    _fails(capsys, ["reference", str(authored), "-o", str(tmp_path / "o.exr")], "/World/Camera", "fStop")
    assert not (tmp_path / "o.exr").exists()


def test_motion_blur_with_an_empty_shutter(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda", shutter=(0.0, 0.0))
    _fails(capsys, ["reference", str(scene), "--effects", "mb", "-o", str(tmp_path / "o.exr")], "mb", "shutter")
    assert not (tmp_path / "o.exr").exists()


def test_bad_effects_and_output_names(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    _fails(capsys, ["reference", str(scene), "--effects", "bokeh", "-o", str(tmp_path / "o.exr")], "bokeh")
    _fails(capsys, ["reference", str(scene), "-o", str(tmp_path / "o.jpg")], "o.jpg")
    _fails(capsys, ["reference", str(scene), "--effects", "dof", "-o", str(tmp_path / "o.exr")], "fStop")


@pytest.mark.parametrize("verb", ["ldi", "flow", "bake", "render"])
def test_a_frame_too_large_for_memory_is_refused_before_any_work(tmp_path, capsys, verb, monkeypatch):
    """--res 8192x8192 used to pass the pixel cap and die of MemoryError after 19 s."""
    import tools.cli as cli

    monkeypatch.setattr(cli, "_available_memory", lambda: 24 << 30)  # this machine kind: 24 GiB
    scene = _stage(tmp_path / "s.usda")
    out = tmp_path / ("o.exr" if verb in ("ldi", "render") else "o.usdc")
    line = _fails(capsys, [verb, str(scene), "--res", "8192x8192", "-o", str(out)], "--res 8192x8192", "GiB")
    assert "24.0 GiB are available" in line
    assert not out.exists()
    # a 4K frame's LDI still passes the check (the executor's memory is the fast-replay work)
    cli._check_memory((4096, 2160), 4)
