"""Triangulation of authored faces and tessellation of implicit prims."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, UsdGeom

from tests.usd_plugin.stages import add_camera, add_mesh, add_quad, areas, item_by_path, new_stage, normals, scene_of
from usd_plugin import implicit
from usd_plugin.geometry import triangulate

# L-shaped hexagon, counter-clockwise seen from +Z: [0,2]x[0,1] united with [0,1]x[0,2], area 3.
L_SHAPE = [(0, 0, 0), (2, 0, 0), (2, 1, 0), (1, 1, 0), (1, 2, 0), (0, 2, 0)]


def _inside_l(xy: np.ndarray) -> np.ndarray:
    x, y = xy[:, 0], xy[:, 1]
    return ((x > 0) & (x < 2) & (y > 0) & (y < 1)) | ((x > 0) & (x < 1) & (y > 0) & (y < 2))


def _snap_one(stage, path):
    add_camera(stage)
    return item_by_path(scene_of(stage).snapshot(1.0), path)


def test_concave_l_hexagon_gives_four_triangles_covering_its_area():
    stage = new_stage()
    add_mesh(stage, "/World/L", L_SHAPE, [6], range(6))
    item = _snap_one(stage, "/World/L")
    assert item.triangle_count == 4
    assert np.allclose(areas(item).sum(), 3.0, rtol=1e-12)
    n = normals(item)
    assert np.all(n[:, 2] > 0)  # consistent counter-clockwise winding, facing +Z
    assert np.allclose(n[:, :2], 0.0)
    centroids = item.points[item.triangles].mean(axis=1)[:, :2]
    assert np.all(_inside_l(centroids))  # no triangle in the notch
    assert np.array_equal(item.face_index, np.zeros(4, np.int32))


def test_rotated_concave_face_is_ear_clipped_in_its_own_plane():
    rot = Gf.Rotation(Gf.Vec3d(1, 1, 0), 63.0)
    pts = [tuple(rot.TransformDir(Gf.Vec3d(*p))) for p in L_SHAPE]
    tri = triangulate(np.array([6]), np.arange(6), np.array(pts))
    p = np.array(pts)[tri.triangles]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    expected = np.array(rot.TransformDir(Gf.Vec3d(0, 0, 1)))
    assert tri.count == 4
    assert np.allclose(0.5 * np.linalg.norm(n, axis=1).sum(), 3.0, rtol=1e-9)
    assert np.all(n @ expected > 0)


def test_convex_quad_is_fanned_from_its_first_vertex():
    tri = triangulate(np.array([4]), np.arange(4), np.array(L_SHAPE[:3] + [(0, 1, 0)], float))
    assert tri.triangles.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert tri.corner_fv.tolist() == [[0, 1, 2], [0, 2, 3]]


def test_degenerate_faces_and_holes_are_skipped_and_face_index_kept():
    pts = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0)], float)
    counts = np.array([2, 3, 3, 4, 3])
    indices = np.array([0, 1, 0, 1, 2, 0, 0, 0, 0, 1, 2, 3, 1, 4, 2])
    tri = triangulate(counts, indices, pts, holes=[3])
    # face 0 has 2 vertices, face 2 repeats one vertex, face 3 is a hole
    assert tri.face_index.tolist() == [1, 4]
    assert tri.triangles.tolist() == [[0, 1, 2], [1, 4, 2]]


def test_left_handed_orientation_flips_the_winding():
    stage = new_stage()
    add_quad(stage, "/World/R")
    add_quad(stage, "/World/L").CreateOrientationAttr(UsdGeom.Tokens.leftHanded)
    add_camera(stage)
    snap = scene_of(stage).snapshot(1.0)
    assert np.all(normals(item_by_path(snap, "/World/R"))[:, 2] > 0)
    assert np.all(normals(item_by_path(snap, "/World/L"))[:, 2] < 0)


def test_mirroring_transform_keeps_the_outward_normal():
    stage = new_stage()
    quad = add_quad(stage, "/World/M")
    quad.AddScaleOp().Set(Gf.Vec3f(-1, 1, 1))
    item = _snap_one(stage, "/World/M")
    # mirrored in X, the quad still faces +Z: the winding was flipped back
    assert np.all(normals(item)[:, 2] > 0)
    assert np.allclose(item.points[:, 0].min(), -1.0)


def _closed(tris: np.ndarray) -> bool:
    """Every undirected edge used exactly twice, once in each direction (a closed oriented mesh)."""
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    directed = {tuple(x) for x in e.tolist()}
    return len(directed) == len(e) and all((b, a) in directed for a, b in directed)


IMPLICIT_CASES = [
    # type, attributes, analytic volume, axis extent check (axis index, length)
    ("Cube", {"size": 2.0}, 8.0, (0, 2.0)),
    ("Sphere", {"radius": 1.5}, 4 / 3 * np.pi * 1.5**3, (2, 3.0)),
    ("Cylinder", {"radius": 0.5, "height": 2.0, "axis": "X"}, np.pi * 0.25 * 2.0, (0, 2.0)),
    ("Cone", {"radius": 1.0, "height": 2.0, "axis": "Y"}, np.pi * 2.0 / 3.0, (1, 2.0)),
    ("Capsule", {"radius": 0.5, "height": 1.0, "axis": "Z"},
     np.pi * 0.25 * 1.0 + 4 / 3 * np.pi * 0.125, (2, 2.0)),
    ("Cylinder_1", {"radiusBottom": 0.5, "radiusTop": 1.0, "height": 2.0, "axis": "Z"},
     np.pi * 2.0 / 3.0 * (0.25 + 0.5 + 1.0), (2, 2.0)),
    ("Capsule_1", {"radiusBottom": 0.5, "radiusTop": 0.5, "height": 1.0, "axis": "Y"},
     np.pi * 0.25 * 1.0 + 4 / 3 * np.pi * 0.125, (1, 2.0)),
]


@pytest.mark.parametrize("type_name, attrs, volume, extent", IMPLICIT_CASES,
                         ids=[c[0] for c in IMPLICIT_CASES])
def test_implicit_prims_are_closed_outward_and_close_to_analytic(type_name, attrs, volume, extent):
    if not hasattr(UsdGeom, type_name):
        pytest.skip(f"UsdGeom.{type_name} not in this USD")
    stage = new_stage()
    prim = stage.DefinePrim("/World/S", type_name)
    for name, value in attrs.items():
        prim.GetAttribute(name).Set(value)
    item = _snap_one(stage, "/World/S")
    assert _closed(item.triangles)
    vol = implicit.closed_volume(item.points, item.triangles)
    assert vol == pytest.approx(volume, rel=0.02)
    centroids = item.points[item.triangles].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", normals(item), centroids) > 0)  # outward (star-shaped)
    axis, length = extent
    assert np.ptp(item.points[:, axis]) == pytest.approx(length, rel=1e-9)


def test_sphere_tessellation_density_is_the_documented_constant():
    pts, tris, faces = implicit.sphere(1.0)
    assert len(tris) == 2 * implicit.SPHERE_SEGMENTS * (implicit.SPHERE_RINGS - 1)
    assert len(pts) == implicit.SPHERE_SEGMENTS * (implicit.SPHERE_RINGS - 1) + 2


@pytest.mark.parametrize("axis, normal", [("X", 0), ("Y", 1), ("Z", 2)])
def test_plane_faces_its_axis_with_width_times_length_area(axis, normal):
    stage = new_stage()
    plane = stage.DefinePrim("/World/P", "Plane")
    plane.GetAttribute("width").Set(3.0)
    plane.GetAttribute("length").Set(5.0)
    plane.GetAttribute("axis").Set(axis)
    item = _snap_one(stage, "/World/P")
    n = normals(item)
    assert np.all(n[:, normal] > 0)
    assert areas(item).sum() == pytest.approx(15.0)
    width_axis = {"X": 2, "Y": 0, "Z": 0}[axis]
    assert np.ptp(item.points[:, width_axis]) == pytest.approx(3.0)


def test_animated_radius_keeps_the_topology_and_scales_points():
    stage = new_stage()
    sphere = UsdGeom.Sphere.Define(stage, "/World/S")
    sphere.GetRadiusAttr().Set(1.0, 1.0)
    sphere.GetRadiusAttr().Set(2.0, 2.0)
    add_camera(stage)
    scene = scene_of(stage)
    a = item_by_path(scene.snapshot(1.0), "/World/S")
    b = item_by_path(scene.snapshot(1.5), "/World/S")
    assert np.array_equal(a.triangles, b.triangles)
    assert np.allclose(b.points, 1.5 * a.points)
