"""Time evaluation: xform and point samples, UsdGeom velocity rules, has_motion, stable topology."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, Vt

from tests.usd_plugin.stages import add_camera, add_mesh, add_quad, item_by_path, new_stage, scene_of
from usd_plugin.errors import SceneError

RTOL = 1e-12  # float64 maths on float32 inputs

# awkward float32 values so float32 interpolation would be visibly off at 1e-12
P1 = np.array([(0.1, 0.2, 0.3), (1.7, -0.3, 0.9), (0.33, 1.41, -2.2), (-0.6, 0.7, 0.123)], np.float32)
P2 = np.array([(0.4, -0.2, 0.8), (2.1, 0.35, 1.9), (0.13, 1.01, -1.2), (-0.1, 0.9, 0.777)], np.float32)
QUADS = dict(counts=[4], indices=[0, 1, 2, 3])


def _vec3f(a):
    return Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in a])


def _stage_with(points=P1):
    stage = new_stage()
    add_camera(stage)
    mesh = add_mesh(stage, "/World/M", points, QUADS["counts"], QUADS["indices"])
    return stage, mesh


def test_rigid_translate_samples_interpolate_linearly_in_float64():
    stage, mesh = _stage_with()
    op = mesh.AddTranslateOp()
    op.Set(Gf.Vec3d(0.0, 0.0, 0.0), 1.0)
    op.Set(Gf.Vec3d(1.1, 2.3, -3.7), 2.0)
    item = item_by_path(scene_of(stage).snapshot(1.25), "/World/M")
    expected = P1.astype(np.float64) + 0.25 * np.array([1.1, 2.3, -3.7])
    assert np.allclose(item.points, expected, rtol=RTOL, atol=0)


def test_deforming_points_samples_interpolate_linearly_in_float64():
    stage, mesh = _stage_with()
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.GetPointsAttr().Set(_vec3f(P2), 2.0)
    item = item_by_path(scene_of(stage).snapshot(1.25), "/World/M")
    expected = 0.75 * P1.astype(np.float64) + 0.25 * P2.astype(np.float64)
    assert np.allclose(item.points, expected, rtol=RTOL, atol=0)


@pytest.mark.parametrize("tcps", [24.0, 48.0])
def test_velocities_extrapolate_from_the_base_sample_in_seconds(tcps):
    stage, mesh = _stage_with()
    stage.SetTimeCodesPerSecond(tcps)
    v = np.array([(1.0, 2.0, 3.0), (-4.0, 0.5, 0.0), (0.0, 0.0, 9.0), (0.25, -1.0, 2.0)], np.float32)
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.CreateVelocitiesAttr().Set(_vec3f(v), 1.0)
    scene = scene_of(stage)
    item = item_by_path(scene.snapshot(1.5, base_time=1.0), "/World/M")
    dt = 0.5 / tcps  # seconds
    expected = P1.astype(np.float64) + v.astype(np.float64) * dt
    assert np.allclose(item.points, expected, rtol=RTOL, atol=0)
    # and USD's own float32 evaluation agrees to float32 precision
    usd = np.asarray(mesh.ComputePointsAtTime(Usd.TimeCode(1.5), Usd.TimeCode(1.0)), np.float64)
    assert np.allclose(item.points, usd, rtol=1e-6, atol=1e-6)


def test_accelerations_add_half_a_dt_squared():
    stage, mesh = _stage_with()
    v = np.full((4, 3), 2.0, np.float32)
    a = np.array([(0.0, -9.8, 0.0)] * 4, np.float32)
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.CreateVelocitiesAttr().Set(_vec3f(v), 1.0)
    mesh.CreateAccelerationsAttr().Set(_vec3f(a), 1.0)
    item = item_by_path(scene_of(stage).snapshot(13.0, base_time=1.0), "/World/M")
    dt = 12.0 / 24.0
    expected = P1.astype(np.float64) + v.astype(np.float64) * dt + 0.5 * a.astype(np.float64) * dt**2
    assert np.allclose(item.points, expected, rtol=RTOL, atol=1e-15)


def test_misaligned_velocities_are_ignored_as_usd_does():
    stage, mesh = _stage_with()
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.GetPointsAttr().Set(_vec3f(P2), 2.0)
    mesh.CreateVelocitiesAttr().Set(_vec3f(np.ones((4, 3))), 1.0)  # no sample at 2
    item = item_by_path(scene_of(stage).snapshot(1.5, base_time=1.0), "/World/M")
    assert np.allclose(item.points, 0.5 * (P1.astype(np.float64) + P2), rtol=RTOL)


def test_has_motion_sees_xforms_points_velocities_and_not_static_meshes():
    stage, mesh = _stage_with()
    scene = scene_of(stage)
    assert scene.has_motion(1.0, 2.0) is False

    stage, mesh = _stage_with()
    op = mesh.AddTranslateOp()
    op.Set(Gf.Vec3d(0, 0, 0), 1.0)
    op.Set(Gf.Vec3d(0, 0, 0), 2.0)
    op.Set(Gf.Vec3d(0, 1, 0), 3.0)
    assert scene_of(stage).has_motion(1.0, 2.0) is False  # constant over [1, 2]
    assert scene_of(stage).has_motion(1.0, 2.5) is True

    stage, mesh = _stage_with()
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.CreateVelocitiesAttr().Set(_vec3f(np.ones((4, 3))), 1.0)  # one sample: velocities count
    assert scene_of(stage).has_motion(1.0, 1.4) is True


def test_has_motion_sees_a_sample_strictly_inside_the_interval():
    stage, mesh = _stage_with()
    attr = mesh.GetPointsAttr()
    attr.Set(_vec3f(P1), 1.0)
    attr.Set(_vec3f(P2), 1.5)
    attr.Set(_vec3f(P1), 2.0)  # same at both ends, different in between
    assert scene_of(stage).has_motion(1.0, 2.0) is True


def test_has_motion_sees_the_camera_moving():
    stage, _ = _stage_with()
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Cam"))
    op = cam.GetOrderedXformOps()[0]
    op.Set(Gf.Vec3d(0, 0, 10), 1.0)
    op.Set(Gf.Vec3d(0, 1, 10), 2.0)
    scene = scene_of(stage)
    assert scene.has_motion(1.0, 2.0) is True
    assert not np.array_equal(scene.camera_at(1.0).world_from_camera,
                              scene.camera_at(2.0).world_from_camera)


def test_object_ids_and_triangles_are_stable_and_static_items_are_reused():
    stage, mesh = _stage_with()
    add_quad(stage, "/World/Static")
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.GetPointsAttr().Set(_vec3f(P2), 2.0)
    scene = scene_of(stage)
    a, b = scene.snapshot(1.0), scene.snapshot(1.7)
    assert [m.object_id for m in a.meshes] == [m.object_id for m in b.meshes] == [0, 1]
    for ma, mb in zip(a.meshes, b.meshes):
        assert np.array_equal(ma.triangles, mb.triangles)
        assert np.array_equal(ma.face_index, mb.face_index)
    sa, sb = item_by_path(a, "/World/Static"), item_by_path(b, "/World/Static")
    assert sa is sb  # evaluated once, reused
    assert not sa.points.flags.writeable


def test_changing_topology_raises_naming_face_vertex_counts():
    stage, mesh = _stage_with()
    mesh.GetFaceVertexCountsAttr().Set([4], 1.0)
    mesh.GetFaceVertexIndicesAttr().Set([0, 1, 2, 3], 1.0)
    mesh.GetFaceVertexCountsAttr().Set([3], 2.0)
    mesh.GetFaceVertexIndicesAttr().Set([0, 1, 2], 2.0)
    scene = scene_of(stage)
    scene.snapshot(1.0)
    with pytest.raises(SceneError, match=r"/World/M\.faceVertexCounts"):
        scene.snapshot(2.0)


def test_changing_point_count_raises_naming_points():
    stage, mesh = _stage_with()
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.GetPointsAttr().Set(_vec3f(np.vstack([P2, P2[:1]])), 2.0)
    with pytest.raises(SceneError, match=r"/World/M\.points"):
        scene_of(stage).snapshot(2.0)


def test_non_finite_points_raise_naming_prim_attribute_count_and_time():
    stage, mesh = _stage_with()
    bad = P2.copy()
    bad[0] = np.nan
    mesh.GetPointsAttr().Set(_vec3f(P1), 1.0)
    mesh.GetPointsAttr().Set(_vec3f(bad), 2.0)
    scene = scene_of(stage)
    scene.snapshot(1.0)
    with pytest.raises(SceneError, match=r"^/World/M\.points has 3 non-finite values at time 1\.5$"):
        scene.snapshot(1.5)
