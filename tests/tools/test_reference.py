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
