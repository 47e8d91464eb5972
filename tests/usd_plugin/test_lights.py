"""UsdLux lights: radiance arithmetic, normalisation by world area, kinds, visibility, motion."""

from __future__ import annotations

import types

import numpy as np
import pytest
from pxr import Gf, UsdGeom, UsdLux

import usd_plugin.lights as lights_module
from tests.usd_plugin.stages import add_camera, add_quad, new_stage, scene_of


def _stage():
    stage = new_stage()
    add_quad(stage)
    add_camera(stage)
    return stage


def _light(stage, cls, path, intensity=3.0, exposure=2.0, color=(1.0, 0.5, 0.25), **extra):
    light = cls.Define(stage, path)
    api = UsdLux.LightAPI(light.GetPrim())
    api.CreateIntensityAttr(intensity)
    api.CreateExposureAttr(exposure)
    api.CreateColorAttr(Gf.Vec3f(*color))
    for name, value in extra.items():
        light.GetPrim().GetAttribute(name).Set(value)
    return light


def _lights(stage, time=1.0):
    scene = scene_of(stage)
    return {l.prim_path: l for l in scene.snapshot(time).lights}, scene


C = np.array([1.0, 0.5, 0.25])


def test_radiance_is_intensity_times_two_to_the_exposure_times_color():
    stage = _stage()
    _light(stage, UsdLux.RectLight, "/World/Rect", **{"inputs:width": 2.0, "inputs:height": 3.0})
    got, _ = _lights(stage)
    light = got["/World/Rect"]
    assert light.kind == "rect" and light.is_area
    assert np.allclose(light.radiance, 3.0 * 4.0 * C, rtol=1e-12)
    assert (light.width, light.height, light.normalize) == (2.0, 3.0, False)


def test_normalize_divides_by_the_world_space_area():
    stage = _stage()
    rect = _light(stage, UsdLux.RectLight, "/World/Rect", **{
        "inputs:width": 2.0, "inputs:height": 3.0, "inputs:normalize": True})
    rect.AddScaleOp().Set(Gf.Vec3f(2.0, 0.5, 7.0))  # area 2 * 3 * |2 * 0.5| = 6
    disk = _light(stage, UsdLux.DiskLight, "/World/Disk", **{
        "inputs:radius": 0.5, "inputs:normalize": True})
    disk.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))  # area pi 0.25 * 4 = pi
    sphere = _light(stage, UsdLux.SphereLight, "/World/Sphere", **{
        "inputs:radius": 1.0, "inputs:normalize": True})
    sphere.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))  # area 4 pi * 4 = 16 pi
    got, _ = _lights(stage)
    assert np.allclose(got["/World/Rect"].radiance, 12.0 * C / 6.0, rtol=1e-12)
    assert np.allclose(got["/World/Disk"].radiance, 12.0 * C / np.pi, rtol=1e-7)
    assert np.allclose(got["/World/Sphere"].radiance, 12.0 * C / (16.0 * np.pi), rtol=1e-12)
    assert np.allclose(np.linalg.norm(got["/World/Rect"].world_from_light[:3, :3], axis=0),
                       (2.0, 0.5, 7.0))  # scale kept in world_from_light


def test_treat_as_point_sphere_is_not_an_area_light_and_is_not_normalised():
    stage = _stage()
    _light(stage, UsdLux.SphereLight, "/World/P", **{
        "inputs:radius": 0.5, "treatAsPoint": True, "inputs:normalize": True})
    _light(stage, UsdLux.SphereLight, "/World/S", **{"inputs:radius": 0.5})
    got, _ = _lights(stage)
    assert got["/World/P"].treat_as_point and not got["/World/P"].is_area
    assert np.allclose(got["/World/P"].radiance, 12.0 * C)
    assert got["/World/S"].is_area


def test_distant_light_keeps_its_angle_and_default_intensity():
    stage = _stage()
    UsdLux.DistantLight.Define(stage, "/World/Sun").CreateAngleAttr(1.0)
    got, _ = _lights(stage)
    sun = got["/World/Sun"]
    assert sun.kind == "distant" and sun.angle == pytest.approx(1.0) and sun.is_area
    assert np.allclose(sun.radiance, 50000.0)  # UsdLux DistantLight intensity fallback


def test_color_temperature_multiplies_the_blackbody_tint():
    stage = _stage()
    _light(stage, UsdLux.DiskLight, "/World/Warm", **{
        "inputs:enableColorTemperature": True, "inputs:colorTemperature": 3000.0})
    got, _ = _lights(stage)
    tint = np.asarray(UsdLux.BlackbodyTemperatureAsRgb(3000.0), np.float64)
    assert np.allclose(got["/World/Warm"].radiance, 12.0 * C * tint, rtol=1e-6)


def test_blackbody_fallback_matches_usd_within_two_percent(monkeypatch):
    usd = {k: np.asarray(UsdLux.BlackbodyTemperatureAsRgb(k)) for k in (3000.0, 6500.0, 10000.0)}
    monkeypatch.setattr(lights_module, "UsdLux", types.SimpleNamespace())
    for k, ref in usd.items():
        assert np.allclose(lights_module.blackbody_rgb(k), ref, rtol=0.02), k


def test_invisible_lights_are_dropped_and_unsupported_ones_warned():
    stage = _stage()
    _light(stage, UsdLux.RectLight, "/World/Hidden").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    UsdLux.CylinderLight.Define(stage, "/World/Tube")
    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateTextureFileAttr("sky.exr")
    got, scene = _lights(stage)
    assert set(got) == {"/World/Sky"}
    assert got["/World/Sky"].kind == "dome" and not got["/World/Sky"].is_area
    assert any("/World/Tube" in w and "CylinderLight" in w for w in scene.warnings)
    assert any("/World/Sky" in w and "sky.exr" in w for w in scene.warnings)


def test_lights_are_read_at_the_snapshot_time():
    stage = _stage()
    light = _light(stage, UsdLux.SphereLight, "/World/Moving")
    op = light.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1.0)
    op.Set(Gf.Vec3d(4, 0, 0), 2.0)
    UsdLux.LightAPI(light.GetPrim()).GetIntensityAttr().Set(1.0, 1.0)
    UsdLux.LightAPI(light.GetPrim()).GetIntensityAttr().Set(3.0, 2.0)
    scene = scene_of(stage)
    at = scene.snapshot(1.5).lights[0]
    assert np.allclose(at.world_from_light[:3, 3], (2, 0, 0))
    assert np.allclose(at.radiance, 2.0 * 4.0 * C)
