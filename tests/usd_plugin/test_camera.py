"""UsdGeom.Camera -> CameraState, camera selection errors, and the auto-framing camera."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, UsdGeom

from tests.usd_plugin.stages import add_camera, add_quad, new_stage, scene_of
from usd_plugin.errors import SceneError


def _stage_with_camera():
    stage = new_stage()
    add_quad(stage)
    cam = add_camera(stage)
    return stage, cam


def test_lens_values_are_converted_from_tenths_to_scene_units():
    stage, cam = _stage_with_camera()
    cam.CreateHorizontalApertureOffsetAttr(2.0)
    cam.CreateVerticalApertureOffsetAttr(-1.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.5, 500.0))
    cam.CreateFStopAttr(2.8)
    cam.CreateFocusDistanceAttr(12.5)
    cam.CreateShutterOpenAttr(-0.25)
    cam.CreateShutterCloseAttr(0.5)
    state = scene_of(stage).camera_at(1.0)
    assert state.prim_path == "/World/Cam"
    assert state.focal_length == pytest.approx(5.0)
    assert state.horizontal_aperture == pytest.approx(3.6)
    assert state.vertical_aperture == pytest.approx(2.4)
    assert state.horizontal_aperture_offset == pytest.approx(0.2)
    assert state.vertical_aperture_offset == pytest.approx(-0.1)
    assert state.clipping_range == pytest.approx((0.5, 500.0))
    assert state.f_stop == pytest.approx(2.8)
    assert state.focus_distance == pytest.approx(12.5)
    assert (state.shutter_open, state.shutter_close) == (-0.25, 0.5)
    assert state.lens_radius == pytest.approx(5.0 / (2 * 2.8))
    assert np.allclose(state.world_from_camera[:3, 3], (0, 0, 10))


def test_camera_transform_is_column_vector_and_follows_rotation():
    stage, cam = _stage_with_camera()
    cam.AddRotateYOp().Set(90.0)  # after the translate: camera -Z turns to world -X
    state = scene_of(stage).camera_at(1.0)
    forward = state.world_from_camera[:3, :3] @ np.array([0.0, 0.0, -1.0])
    assert np.allclose(forward, (-1, 0, 0), atol=1e-12)
    assert np.allclose(state.camera_from_world @ state.world_from_camera, np.eye(4))


def test_scaled_camera_has_its_scale_removed_with_a_warning():
    stage, cam = _stage_with_camera()
    cam.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))
    scene = scene_of(stage)
    state = scene.camera_at(1.0)
    assert np.allclose(state.world_from_camera[:3, :3], np.eye(3))
    assert any("/World/Cam" in w and "scale" in w for w in scene.warnings)


def test_one_camera_is_picked_by_default():
    stage, _ = _stage_with_camera()
    assert scene_of(stage).resolve_camera(None) == "/World/Cam"


def test_several_cameras_without_a_choice_raise_listing_them():
    stage, _ = _stage_with_camera()
    add_camera(stage, "/World/B")
    add_camera(stage, "/World/C")
    scene = scene_of(stage)
    with pytest.raises(SceneError, match=r"has 3 cameras \(/World/Cam, /World/B, /World/C\): "
                                         r"pick one with --camera"):
        scene.snapshot(1.0)
    assert scene.resolve_camera("/World/B") == "/World/B"


def test_a_non_camera_or_missing_path_raises_naming_the_prim_and_type():
    stage, _ = _stage_with_camera()
    scene = scene_of(stage)
    with pytest.raises(SceneError, match=r"/World/Quad is a Mesh, not a UsdGeom\.Camera"):
        scene.resolve_camera("/World/Quad")
    with pytest.raises(SceneError, match=r"camera /World/Nope does not exist"):
        scene.camera_at(1.0, "/World/Nope")
    for bad in ("not a path", "/World/Cam/", "", "/World/Cam.focalLength"):
        with pytest.raises(SceneError, match=r"does not exist"):
            scene.camera_at(1.0, bad)
    assert scene.resolve_camera("World/Cam") == "/World/Cam"


@pytest.mark.parametrize("attr, value, pattern", [
    ("fStop", -1.0, r"/World/Cam\.fStop = -1"),
    ("focalLength", 0.0, r"/World/Cam\.focalLength = 0"),
    ("horizontalAperture", -3.0, r"/World/Cam\.horizontalAperture = -3"),
    ("projection", "orthographic", r"/World/Cam\.projection is 'orthographic'"),
])
def test_invalid_lens_values_raise_naming_prim_and_attribute(attr, value, pattern):
    stage, cam = _stage_with_camera()
    cam.GetPrim().GetAttribute(attr).Set(value)
    with pytest.raises(SceneError, match=pattern):
        scene_of(stage).snapshot(1.0)


def _corners(lo, hi):
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])], float)


@pytest.mark.parametrize("up, forward", [("Y", (0, 0, -1)), ("Z", (0, 1, 0))])
def test_auto_camera_frames_the_bounds_from_the_front_and_never_moves(up, forward):
    stage = new_stage(up=up)
    box = UsdGeom.Cube.Define(stage, "/World/Box")
    op = box.AddTranslateOp()
    op.Set(Gf.Vec3d(3, 4, 5), 1.0)
    op.Set(Gf.Vec3d(30, 4, 5), 2.0)
    scene = scene_of(stage)
    a, b = scene.camera_at(1.0), scene.camera_at(2.0)
    assert a.prim_path == "<auto>" and a is b
    assert any("no camera" in w for w in scene.warnings)
    assert a.focal_length == pytest.approx(5.0) and a.horizontal_aperture == pytest.approx(3.6)
    assert a.f_stop == 0.0
    m = a.world_from_camera
    assert np.allclose(m[:3, :3] @ (0, 0, -1), forward)
    # looks at the centre of the box at the start time
    to_centre = np.array([3, 4, 5]) - m[:3, 3]
    assert np.allclose(np.cross(to_centre, m[:3, :3] @ (0, 0, -1)), 0, atol=1e-9)
    # every corner projects inside the frame, with margin, and the fit is tight-ish (>= 50 %)
    p = (a.camera_from_world @ np.c_[_corners((2, 3, 4), (4, 5, 6)), np.ones(8)].T)[:3].T
    x = p[:, 0] / -p[:, 2] * a.focal_length / (0.5 * a.horizontal_aperture)
    y = p[:, 1] / -p[:, 2] * a.focal_length / (0.5 * a.vertical_aperture)
    assert np.all(p[:, 2] < -a.clipping_range[0])
    assert np.all(np.abs(x) < 0.95) and np.all(np.abs(y) < 0.95)
    assert max(np.abs(x).max(), np.abs(y).max()) > 0.5
