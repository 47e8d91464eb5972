"""Every scene of ../shared/assets/MANIFEST.md gives a root LDI through ``minwarp ldi`` (warnings allowed)."""

from __future__ import annotations

import pytest

from flowschema.ldi import Ldi
from tools.cli import main

# (scene, resolution): the translating cube is 1 cm wide seen from 11 m, ~1 px at 160 px
SCENES = [
    ("usd/usd-wg-assets/full_assets/StandardShaderBall/standard_shader_ball_scene.usda", "48x32"),
    ("usd/usd-wg-assets/full_assets/SubdivisionSurfaces/Creases_SpinningPyramids.usda", "48x32"),
    ("usd/usd-wg-assets/test_assets/_common/animated_cube_translation.usda", "160x120"),
    ("usd/usd-wg-assets/test_assets/USDZ/BoxAnimated/BoxAnimated.usdz", "48x32"),
    ("usd/usd-wg-assets/full_assets/Teapot/Teapot.usd", "48x32"),
    ("usd/OpenUSD/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLAnimatedCamera/cameraMoving.usda", "48x32"),
]


@pytest.mark.parametrize("relpath,res", SCENES, ids=lambda p: p.rsplit("/", 1)[-1] if "/" in p else p)
def test_asset_scene_gives_an_ldi(assets, tmp_path, relpath, res, capsys):
    out = tmp_path / "ldi.exr"
    assert main(["ldi", str(assets / relpath), "--res", res, "--layers", "3", "-o", str(out)]) == 0
    ldi = Ldi.read_exr(out)
    assert f"{ldi.width}x{ldi.height}" == res
    assert ldi.coverage[0].sum() >= 1  # the camera (authored or automatic) sees the scene
    assert ldi.color[0][ldi.coverage[0]].max() > 0.0  # lit, not black
    assert "wrote" in capsys.readouterr().out
