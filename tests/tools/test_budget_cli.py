"""``bake`` / ``render`` budgets (issue 19): --max-samples below 1 is one line before any costly
stage, and ``--max-samples 0 --raise-p`` ends (it looped forever)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Gf, Usd, UsdGeom

from tools.cli import main

REPO = Path(__file__).resolve().parents[2]


def dof_stage(path: Path) -> Path:
    """A 40 x 40 quad 20 units in front of an f/2 camera focused at 10 (strong defocus)."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateFStopAttr(2.0)
    cam.CreateFocusDistanceAttr(10.0)
    mesh = UsdGeom.Mesh.Define(stage, "/World/Quad")
    mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in [(-20, -20, 0), (20, -20, 0), (20, 20, 0), (-20, 20, 0)]])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    mesh.CreateDisplayColorAttr([Gf.Vec3f(0.2, 0.6, 0.9)])
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("verb, extra", [("bake", ["--max-samples", "-5"]), ("bake", ["--max-samples", "0"]),
                                         ("render", ["--max-samples", "-5", "--raise-p"])])
def test_max_samples_below_one_is_one_line(tmp_path, capsys, verb, extra):
    scene = dof_stage(tmp_path / "s.usda")
    out = tmp_path / ("o.exr" if verb == "render" else "o.usdc")
    rc = main([verb, str(scene), "--res", "32x32", "--shading", "albedo", "-o", str(out)] + extra)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"minwarp: --max-samples {extra[1]}: must be >= 1"), err
    assert not list(tmp_path.glob("o.*"))


def test_render_max_samples_zero_raise_p_ends(tmp_path):
    scene = dof_stage(tmp_path / "s.usda")
    cmd = [sys.executable, "-m", "tools.cli", "render", str(scene), "--res", "32x32", "--shading", "albedo",
           "--max-samples", "0", "--raise-p", "-o", str(tmp_path / "o.exr")]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)  # it looped forever
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert lines[-1].startswith("minwarp: --max-samples 0: must be >= 1"), lines
