"""The ground-truth ray tracer: consistent with the LDI, deterministic, blurs what it should."""

from __future__ import annotations

import numpy as np
import trimesh

from planner.effects import Effects
from planner.ldi import render_ldi
from tests.helpers import StaticScene, look_down_z, mesh_item, point_light, snapshot
from tools.reference import render_reference

PINHOLE = Effects(False, False, False, (1.0, 1.0))
DOF = Effects(True, False, False, (1.0, 1.0))


def _scene(f_stop=0.0, focus=0.0):
    box = trimesh.creation.box((2.0, 2.0, 2.0))
    floor = np.array([[-6, -6, -3], [6, -6, -3], [6, 6, -3], [-6, 6, -3]], float)
    cam = look_down_z(10.0, focal=5.0, aperture=4.0, f_stop=f_stop, focus=focus)
    items = [mesh_item(box.vertices, box.faces, 0, (0.9, 0.3, 0.1)), mesh_item(floor, [[0, 1, 2], [0, 2, 3]], 1)]
    return snapshot(items, cam, [point_light((2.0, 3.0, 6.0), 80.0)])


def test_one_centred_sample_without_effects_equals_ldi_front_layer():
    snap = _scene()
    ldi = render_ldi(snap, 32, 32, max_layers=2, shading="lit")
    ref = render_reference(StaticScene(snap), None, 1.0, 32, 32, 1, PINHOLE, "lit", pixel_filter="none")
    np.testing.assert_allclose(ref.rgba[..., :3], ldi.color[0], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(ref.rgba[..., 3], ldi.coverage[0].astype(np.float32))


def test_reference_is_deterministic_for_a_seed_and_changes_with_it():
    scene = StaticScene(_scene(f_stop=1.0, focus=5.0))
    a = render_reference(scene, None, 1.0, 24, 24, 8, DOF, "albedo", seed=3).rgba
    b = render_reference(scene, None, 1.0, 24, 24, 8, DOF, "albedo", seed=3).rgba
    c = render_reference(scene, None, 1.0, 24, 24, 8, DOF, "albedo", seed=4).rgba
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3


def _edge_width(img_row: np.ndarray, floor=0.5, box=0.9) -> int:
    """Pixels of a row strictly between the floor's and the box's albedo (the blurred edges)."""
    margin = 0.05 * (box - floor)
    return int(((img_row > floor + margin) & (img_row < box - margin)).sum())


def test_depth_of_field_blurs_off_focus_and_keeps_the_focal_plane_sharp():
    # the box's front face is at depth 9: focused there its edges stay sharp (box-filter
    # antialiasing only); focused at 5 they spread over the circle of confusion, on the film
    # CoC = 2R (z - z_f) / z * f / (z_f - f)... in pixels: 2R |z - z_f| / z * W / (2 tan) ≈ 14 px
    sharp = render_reference(StaticScene(_scene(1.0, 9.0)), None, 1.0, 64, 64, 64, DOF, "albedo").rgba
    blurred = render_reference(StaticScene(_scene(1.0, 7.0)), None, 1.0, 64, 64, 64, DOF, "albedo").rgba
    row = 32
    w_sharp = _edge_width(sharp[row, :, 0])
    w_blur = _edge_width(blurred[row, :, 0])
    assert w_sharp <= 6  # two edges, pixel-filter antialiasing only
    assert w_blur >= 10


def _moving_box_stage(path, shift=4.0):
    """A box translating +shift along x between frames 0 and 1 in front of a wall (albedo)."""
    from pxr import Gf, Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    cam = UsdGeom.Camera.Define(stage, "/Cam")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateShutterOpenAttr(-0.5)
    cam.CreateShutterCloseAttr(0.5)
    box = UsdGeom.Cube.Define(stage, "/Box")
    op = box.AddTranslateOp()
    op.Set(Gf.Vec3d(-shift / 2, 0, 0), 0.0)
    op.Set(Gf.Vec3d(shift / 2, 0, 0), 1.0)
    box.CreateSizeAttr(6.0)
    box.CreateDisplayColorAttr([Gf.Vec3f(0.9, 0.9, 0.9)])
    wall = UsdGeom.Mesh.Define(stage, "/Wall")
    wall.CreatePointsAttr([(-50, -50, -10), (50, -50, -10), (50, 50, -10), (-50, 50, -10)])
    wall.CreateFaceVertexCountsAttr([4])
    wall.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    wall.CreateDisplayColorAttr([Gf.Vec3f(0.1, 0.1, 0.1)])
    stage.GetRootLayer().Save()
    return path


def test_motion_blur_spreads_an_edge_over_the_motion_length(tmp_path):
    from planner.effects import resolve_effects
    from tools.shot import Shot

    shot = Shot.open(_moving_box_stage(tmp_path / "mb.usda"), frame=0.5)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "albedo")
    assert effects.mb and not effects.dof
    img = render_reference(shot, shot.camera, shot.frame, 96, 32, 64, effects, "albedo").rgba[..., 0]
    # shutter [0, 1]: the box's front face (depth 17) moves 4 units → 4 * (5 / 17) / 3.6 * 96 ≈ 31 px;
    # the thresholds below cut 5 % off each end of the linear ramp
    expected = 0.9 * 4.0 * (5.0 / 17.0) / 3.6 * 96
    row = img[16]
    ramp = int(((row > 0.1 + 0.04) & (row < 0.9 - 0.04)).sum()) / 2.0  # two edges
    assert abs(ramp - expected) <= 3.0, (ramp, expected)
    # inside the ramp the coverage of the box grows linearly: mid-ramp is half grey
    static = render_reference(shot, shot.camera, shot.frame, 96, 32, 8, resolve_effects(shot, None, 0.5, "none", "albedo"), "albedo").rgba[..., 0]
    assert int(((static[16] > 0.14) & (static[16] < 0.86)).sum()) <= 2
