"""Root LDI against analytic cases: nested boxes (exact planes) and nested spheres."""

from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from flowschema.ldi import Ldi
from planner.camera import ThinLensCamera
from planner.ldi import render_ldi
from tests.helpers import look_down_z, mesh_item, point_light, snapshot

RTOL = 1e-5  # the bound on LDI depth error, relative


def _box(half: float):
    b = trimesh.creation.box((2 * half,) * 3)
    return b.vertices, b.faces


def _slab(o, d, half):
    """Entry / exit ray parameters of an axis-aligned cube [-half, half]^3 (float64)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / d
        t2 = (half - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return tmin, tmax, tmax > tmin


def test_nested_boxes_give_every_surface_front_to_back_at_analytic_depths():
    cam = look_down_z(10.0)
    snap = snapshot([mesh_item(*_box(1.0), 0), mesh_item(*_box(2.0), 1, (1, 0, 0))], cam)
    ldi = render_ldi(snap, 48, 48, max_layers=8, shading="albedo")
    tc = ThinLensCamera(cam, 48, 48)
    o, d = tc.world_rays(*tc.pixel_centres())
    in_lo, in_hi, in_hit = _slab(o, d, 1.0)
    out_lo, out_hi, out_hit = _slab(o, d, 2.0)
    expected = np.full((4, o.shape[0]), np.inf)
    expected[0] = np.where(out_hit, out_lo, np.inf)
    expected[1] = np.where(in_hit, in_lo, np.where(out_hit, out_hi, np.inf))
    expected[2] = np.where(in_hit, in_hi, np.inf)
    expected[3] = np.where(in_hit, out_hi, np.inf)
    expected_depth = expected * (-d[:, 2])  # camera looks down -Z: depth = t * cos
    count = np.where(in_hit, 4, np.where(out_hit, 2, 0))
    got_count = ldi.coverage.reshape(ldi.layer_count, -1).sum(axis=0)
    assert ldi.layer_count == 4
    np.testing.assert_array_equal(got_count, count)
    got = ldi.depth.reshape(4, -1)
    finite = np.isfinite(expected_depth)
    np.testing.assert_array_equal(np.isfinite(got), finite)
    np.testing.assert_allclose(got[finite], expected_depth[finite], rtol=RTOL)
    # object ids alternate outer / inner / inner / outer where the ray meets both
    centre = (24 * 48) + 24
    assert list(ldi.object_id[:, 24, 24]) == [1, 0, 0, 1]
    assert centre < 48 * 48


def test_nested_spheres_hit_count_and_depths():
    cam = look_down_z(10.0)
    inner = trimesh.creation.icosphere(subdivisions=7, radius=1.0)
    outer = trimesh.creation.icosphere(subdivisions=7, radius=2.0)  # chord error < 4e-5
    snap = snapshot([mesh_item(inner.vertices, inner.faces, 0), mesh_item(outer.vertices, outer.faces, 1)], cam)
    ldi = render_ldi(snap, 40, 40, max_layers=6, shading="albedo")
    tc = ThinLensCamera(cam, 40, 40)
    o, d = tc.world_rays(*tc.pixel_centres())
    # analytic ray-sphere: |o + t d|^2 = r^2
    b = np.einsum("ij,ij->i", o, d)
    c2 = np.einsum("ij,ij->i", o, o)
    impact = np.sqrt(np.maximum(c2 - b * b, 0.0))  # distance of the ray from the centre
    expected = []
    for r in (2.0, 1.0):
        disc = np.sqrt(np.maximum(r * r - impact**2, 0.0))
        expected.append((-b - disc, -b + disc))
    t = np.stack([expected[0][0], expected[1][0], expected[1][1], expected[0][1]])
    depth = t * (-d[:, 2])
    # away from silhouettes, where the tessellation decides the hit count
    both = impact < 0.9
    outer_only = (impact > 1.1) & (impact < 1.8)
    got_count = ldi.coverage.reshape(ldi.layer_count, -1).sum(axis=0)
    assert np.all(got_count[both] == 4)
    assert np.all(got_count[outer_only] == 2)
    got = ldi.depth.reshape(ldi.layer_count, -1)
    np.testing.assert_allclose(got[:4, both], depth[:, both], rtol=RTOL)
    np.testing.assert_allclose(got[0, outer_only], depth[0, outer_only], rtol=RTOL)
    np.testing.assert_allclose(got[1, outer_only], depth[3, outer_only], rtol=RTOL)


def test_no_fake_layers_far_from_origin_tiny_scale_or_through_shared_edges():
    # a unit quad split along its diagonal, pixel centres on the diagonal; tiny and huge scales
    for scale, offset in ((1e-3, 0.0), (1.0, 0.0), (1.0, 1e5), (1e3, 0.0)):
        v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float) * scale
        v[:, 2] += offset
        cam = look_down_z(offset + 4.0 * scale, focal=5.0, aperture=3.0)
        cam = dataclasses.replace(cam, clipping_range=(1e-2 * scale, 1e3 * scale))  # USD's (1, 1e6) clips 1e-3
        snap = snapshot([mesh_item(v, [[0, 1, 2], [0, 2, 3]], 0)], cam)
        ldi = render_ldi(snap, 32, 32, max_layers=4, shading="albedo")
        assert ldi.layer_count == 1, (scale, offset)
        hit = ldi.coverage[0]
        np.testing.assert_allclose(ldi.depth[0][hit], 4.0 * scale, rtol=RTOL)
        assert hit[16, 16] and hit.sum() > 100


def test_shading_separates_irradiance_and_visibility():
    floor = np.array([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], float)
    blocker = trimesh.creation.box((1.0, 1.0, 0.2))
    blocker.apply_translation((0, 0, 2.0))
    light_pos = np.array([0.0, 0.0, 6.0])
    cam = look_down_z(10.0, focal=5.0, aperture=6.0)
    snap = snapshot(
        [mesh_item(floor, [[0, 1, 2], [0, 2, 3]], 0, (0.8, 0.8, 0.8)), mesh_item(blocker.vertices, blocker.faces, 1)],
        cam,
        [point_light(light_pos, radiance=50.0)],
    )
    ldi = render_ldi(snap, 64, 64, max_layers=3, shading="lit")
    # layer 0 at a floor pixel far from the blocker: analytic E = I cos / d^2, V = 1
    sel = (ldi.object_id[0] == 0) & (np.abs(ldi.position[0, ..., 0]) > 2.5)
    p = ldi.position[0][sel].astype(np.float64)
    delta = light_pos - p
    dist2 = np.einsum("ij,ij->i", delta, delta)
    e = 50.0 * delta[:, 2] / np.sqrt(dist2) / dist2
    np.testing.assert_allclose(ldi.irradiance[0][sel][:, 0, 0], e, rtol=1e-5)
    assert np.all(ldi.visibility[0][sel][:, 0] == 1.0)
    np.testing.assert_allclose(ldi.color[0][sel][:, 0], 0.8 * e / np.pi, rtol=1e-5)
    # the floor right under the blocker (seen on a deeper layer) is in shadow, yet lit
    under = (ldi.object_id == 0) & (np.abs(ldi.position[..., 0]) < 0.3) & (np.abs(ldi.position[..., 1]) < 0.3)
    assert under.sum() > 10
    assert np.all(ldi.visibility[under][:, 0] == 0.0)
    assert np.all(ldi.irradiance[under][:, 0, 0] > 0.0)
    assert np.all(ldi.color[under] == 0.0)


def test_ldi_exr_round_trip_is_exact(tmp_path):
    cam = look_down_z(10.0)
    snap = snapshot([mesh_item(*_box(1.0), 0), mesh_item(*_box(2.0), 1, (1, 0, 0))], cam, [point_light((3, 3, 8))])
    ldi = render_ldi(snap, 24, 16, max_layers=8)
    path = ldi.write_exr(tmp_path / "ldi.exr")
    back = Ldi.read_exr(path)
    for name in ("color", "depth", "position", "normal", "albedo", "object_id", "prim_id", "bary", "irradiance", "visibility"):
        np.testing.assert_array_equal(getattr(back, name), getattr(ldi, name), err_msg=name)
    assert back.camera.focal_length == cam.focal_length
    np.testing.assert_array_equal(back.camera.world_from_camera, cam.world_from_camera)
    assert back.light_paths == ("/World/Light",)
    assert not list(tmp_path.glob(".*tmp*"))
