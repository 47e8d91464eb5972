"""Precision does not depend on where the set sits (issue 19, item 3).

One USD shot (floor, floating box, RectLight soft shadow, camera) under an Xform translated
by 0 and by 1e7 units (xformOps are double, so the world points are exact in float64). The
LDI and the ground truth of the far copy must match the copy at the origin. Before the
camera-relative ray scene (planner/raytrace.py) the far copy lost its soft shadow: max error
0.32 (LDI colour) and 0.31 (reference) on a 0.38 peak, from float32 vertices and ray offsets
growing with the distance from the world origin.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, UsdGeom, UsdLux

from planner.effects import resolve_effects
from planner.ldi import render_ldi
from tests.usd_plugin.stages import add_mesh, new_stage, scene_of
from tools.reference import render_reference

RES = 32
FAR = 1.0e7
TOLERANCE = 1e-5  # colour (peak ~0.4): float64 maths, float32 output, camera-relative float32 embree


def far_stage(offset: float):
    """The shot with everything under /World/Set, translated by ``offset`` along x, y and z."""
    stage = new_stage(up="Z")
    root = UsdGeom.Xform.Define(stage, "/World/Set")
    root.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(offset, offset, offset))
    add_mesh(stage, "/World/Set/Floor", [(-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0)], [4], [0, 1, 2, 3])
    box = UsdGeom.Cube.Define(stage, "/World/Set/Box")
    box.CreateSizeAttr(1.2)
    box.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 0.8))
    box.AddScaleOp().Set(Gf.Vec3f(1.0, 1.0, 1.0 / 3.0))
    light = UsdLux.RectLight.Define(stage, "/World/Set/Light")
    light.CreateWidthAttr(1.5)
    light.CreateHeightAttr(1.5)
    light.CreateIntensityAttr(10.0)
    light.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 3.0))
    cam = UsdGeom.Camera.Define(stage, "/World/Set/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(7.0)
    cam.CreateVerticalApertureAttr(7.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, -20.0, 20.0))
    cam.AddRotateXOp().Set(45.0)
    return stage


def _render(offset: float):
    scene = scene_of(far_stage(offset))
    effects = resolve_effects(scene, None, 1.0, "auto", "lit")
    snap = scene.snapshot(effects.root_time)
    ldi = render_ldi(snap, RES, RES, 2, "lit", 1.0)
    ref = render_reference(scene, None, 1.0, RES, RES, 16, effects, "lit")
    return effects, ldi, ref.rgba


def test_a_set_1e7_from_the_origin_keeps_its_soft_shadow():
    effects, near_ldi, near_ref = _render(0.0)
    _, far_ldi, far_ref = _render(FAR)
    assert effects.shadows
    # the shot has a soft shadow to lose: the light samples darken some floor pixels only partly
    lit = near_ref[..., 0]
    assert np.sum((lit > 0.1 * lit.max()) & (lit < 0.9 * lit.max())) > 20
    np.testing.assert_array_equal(far_ldi.coverage, near_ldi.coverage)
    np.testing.assert_allclose(far_ldi.color, near_ldi.color, atol=TOLERANCE)
    np.testing.assert_allclose(far_ldi.visibility, near_ldi.visibility, atol=TOLERANCE)
    np.testing.assert_allclose(far_ldi.depth[far_ldi.coverage], near_ldi.depth[near_ldi.coverage], rtol=1e-6)
    np.testing.assert_allclose(far_ref, near_ref, atol=TOLERANCE)
