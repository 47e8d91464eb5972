"""Dielectric materials (paper §4.2.3): UsdPreviewSurface opacity < 1 with ior, minwarp:abbeNumber."""

from __future__ import annotations

import pytest
from pxr import Sdf, UsdShade

from tests.usd_plugin.stages import add_camera, add_quad, item_by_path, new_stage, scene_of
from usd_plugin.errors import SceneError


def _glass_stage(opacity=0.0, ior=None, abbe=None):
    stage = new_stage()
    add_camera(stage)
    quad = add_quad(stage)
    material = UsdShade.Material.Define(stage, "/World/Looks/Glass")
    shader = UsdShade.Shader.Define(stage, "/World/Looks/Glass/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    if opacity is not None:
        shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(opacity)
    if ior is not None:
        shader.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(ior)
    if abbe is not None:
        material.GetPrim().CreateAttribute("minwarp:abbeNumber", Sdf.ValueTypeNames.Float).Set(abbe)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(quad.GetPrim()).Bind(material)
    return stage


def _item(stage):
    return item_by_path(scene_of(stage).snapshot(1.0), "/World/Quad")


def test_transparent_preview_surface_is_a_dielectric_with_its_ior_and_abbe_number():
    item = _item(_glass_stage(0.0, 1.5168, 64.17))
    assert item.dielectric is not None
    assert item.dielectric.material_path == "/World/Looks/Glass"
    assert item.dielectric.ior == pytest.approx(1.5168, abs=1e-6)
    assert item.dielectric.abbe == pytest.approx(64.17, abs=1e-4)


def test_unauthored_ior_is_the_preview_surface_fallback_and_no_abbe_means_no_dispersion():
    item = _item(_glass_stage(0.2))
    assert item.dielectric.ior == 1.5 and item.dielectric.abbe == 0.0


def test_opaque_surfaces_stay_diffuse():
    assert _item(_glass_stage(None, 1.5)).dielectric is None  # opacity fallback 1
    assert _item(_glass_stage(1.0, 1.5, 40.0)).dielectric is None
    assert _item(_glass_stage(0.0, 1.0)).dielectric is None  # ior 1 does not refract


@pytest.mark.parametrize("kwargs, match", [
    (dict(ior=0.5), r"/World/Looks/Glass/Surface\.inputs:ior = 0\.5: .*>= 1"),
    (dict(ior=float("nan")), r"/World/Looks/Glass/Surface\.inputs:ior = nan: must be finite"),
    (dict(opacity=1.5), r"/World/Looks/Glass/Surface\.inputs:opacity = 1\.5: must be in \[0, 1\]"),
    (dict(abbe=-3.0), r"/World/Looks/Glass\.minwarp:abbeNumber = -3: must be 0 .* or in \[5, 200\]"),
    (dict(abbe=1000.0), r"/World/Looks/Glass\.minwarp:abbeNumber = 1000"),
])
def test_bad_dielectric_values_name_the_prim_and_attribute(kwargs, match):
    args = dict(opacity=0.0, ior=1.5, abbe=None)
    args.update(kwargs)
    with pytest.raises(SceneError, match=match) as err:
        _item(_glass_stage(**args))
    assert "\n" not in str(err.value)
