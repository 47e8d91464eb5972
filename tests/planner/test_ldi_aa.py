"""Anti-aliased root LDI (planner.ldi_aa): sub-pixel coverage of an analytic edge."""

from __future__ import annotations

import numpy as np
import pytest

from flowschema.ldi import Ldi
from planner.ldi import render_ldi
from tests.helpers import look_down_z, mesh_item, snapshot

W = H = 32
#: pixel width at depth 5 for look_down_z(10): aperture 3.6 / focal 5 * depth 5 / W scene units
PIXEL = 3.6 / 5.0 * 5.0 / W


def _quad(x0, x1, y0, y1, z):
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float64)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def _edge_scene(edge_px: float):
    """A red quad (depth 5) whose right edge lies at screen x = ``edge_px`` over a grey plane (depth 10)."""
    x_edge = -1.8 + edge_px * PIXEL
    fg = mesh_item(*_quad(-3.0, x_edge, -3.0, 3.0, 5.0), 0, (1.0, 0.0, 0.0))
    bg = mesh_item(*_quad(-9.0, 9.0, -9.0, 9.0, 0.0), 1, (0.2, 0.2, 0.2))
    return snapshot([fg, bg], look_down_z(10.0))


@pytest.mark.parametrize("spp", [4, 16])
def test_a_half_covered_edge_pixel_has_coverage_one_half_and_the_background_behind(spp):
    ldi = render_ldi(_edge_scene(16.5), W, H, max_layers=4, shading="albedo", spp=spp)
    row = H // 2
    # column 16 is cut in half by the edge: the quad covers half of it, the plane is behind
    assert ldi.object_id[0, row, 16] == 0 and ldi.object_id[1, row, 16] == 1
    assert ldi.alpha[0, row, 16] == pytest.approx(0.5, abs=1.0 / spp)
    assert ldi.alpha[1, row, 16] == 1.0
    np.testing.assert_allclose(ldi.color[0, row, 16], (1.0, 0.0, 0.0), atol=1e-6)  # box filter over its rays
    # fully inside / outside: coverage 1, the quad over the plane, the plane alone
    assert ldi.alpha[0, row, 10] == 1.0 and ldi.object_id[0, row, 10] == 0
    assert ldi.object_id[0, row, 20] == 1 and ldi.alpha[0, row, 20] == 1.0 and ldi.object_id[1, row, 20] == -1
    # geometry is on the pixel-centre ray: depth of the planes exactly
    assert ldi.depth[0, row, 16] == pytest.approx(5.0, rel=1e-6)
    assert ldi.depth[1, row, 16] == pytest.approx(10.0, rel=1e-6)


def test_coverage_of_an_edge_follows_its_sub_pixel_position():
    """The coverage of the cut column is the covered fraction of the pixel (a Latin hypercube of
    16 rays stratifies x exactly, so it is exact to 1/16)."""
    for frac in (0.25, 0.5, 0.75):
        ldi = render_ldi(_edge_scene(16.0 + frac), W, H, max_layers=2, shading="albedo", spp=16)
        assert ldi.alpha[0, H // 2, 16] == pytest.approx(frac, abs=1.0 / 16)


def test_one_ray_per_pixel_is_the_paper_ldi_with_coverage_one():
    ldi = render_ldi(_edge_scene(16.5), W, H, max_layers=4, shading="albedo")
    assert set(np.unique(ldi.alpha[ldi.coverage])) == {1.0}
    assert ldi.extra["ldi_spp"] == 1


def test_coverage_round_trips_through_the_exr(tmp_path):
    ldi = render_ldi(_edge_scene(16.25), W, H, max_layers=4, shading="albedo", spp=4)
    back = Ldi.read_exr(ldi.write_exr(tmp_path / "ldi.exr"))
    np.testing.assert_array_equal(back.alpha, ldi.alpha)
    assert np.any((back.alpha > 0) & (back.alpha < 1))


def test_the_same_seed_gives_the_same_ldi():
    a = render_ldi(_edge_scene(16.3), W, H, shading="albedo", spp=4, seed=3)
    b = render_ldi(_edge_scene(16.3), W, H, shading="albedo", spp=4, seed=3)
    np.testing.assert_array_equal(a.alpha, b.alpha)
    np.testing.assert_array_equal(a.color, b.color)


def test_the_back_of_a_closed_object_at_its_silhouette_is_not_composited_twice():
    """A box (depth 5..7) whose right side halves column 16 over a plane: the sub-rays that hit
    its front also hit its back, so the back face there is hidden and the plane is next, with
    the remaining half of the pixel (conditional coverage 1)."""
    x_edge = -1.8 + 16.5 * PIXEL
    lo = np.array([-3.0, -3.0, 3.0])
    hi = np.array([x_edge, 3.0, 5.0])
    corners = np.array([[(hi if (i >> a) & 1 else lo)[a] for a in range(3)] for i in range(8)])
    faces = [[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],
             [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]]
    box = mesh_item(corners, faces, 0, (1.0, 0.0, 0.0))
    bg = mesh_item(*_quad(-9.0, 9.0, -9.0, 9.0, 0.0), 1, (0.2, 0.2, 0.2))
    ldi = render_ldi(snapshot([box, bg], look_down_z(10.0)), W, H, max_layers=4, shading="albedo", spp=16)
    row = H // 2
    assert ldi.layer_count == 3 and list(ldi.object_id[:, row, 16]) == [0, 1, -1]
    assert ldi.alpha[0, row, 16] == pytest.approx(0.5, abs=1.0 / 16) and ldi.alpha[1, row, 16] == 1.0
    assert list(ldi.object_id[:3, row, 10]) == [0, 0, 1]  # inside: the back face is kept (hidden, revealable)


@pytest.mark.parametrize("spp", [1, 2, 3, 4, 8, 16])
def test_subpixel_pattern_is_centred_and_stratified(spp):
    """One pattern for every pixel (no per-pixel noise in the root), centred on the pixel centre,
    and for a power of two one ray in every row and every column stratum of 1/spp (N-rooks)."""
    from planner.ldi_aa import subpixel_offsets

    off = subpixel_offsets(spp)
    assert off.shape == (spp, 2) and np.all((off >= 0.0) & (off < 1.0))
    np.testing.assert_allclose(off.mean(axis=0), 0.5, atol=1e-12)
    if spp & (spp - 1) == 0:
        for axis in (0, 1):
            assert sorted(np.floor(off[:, axis] * spp).astype(int)) == list(range(spp))
