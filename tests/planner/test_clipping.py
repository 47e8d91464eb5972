"""The camera's clippingRange (issue 19, item 3): the LDI and the reference see only depths in
[near, far]; a range that is not finite ``0 < near < far`` is one line naming the attribute.

The stage: a camera at z = 10 looking down -Z, a small red quad at depth 8 in front of a large
grey one at depth 12. Before clippingRange was honoured, every range rendered like the default.
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf

from planner.effects import Effects
from planner.ldi import render_ldi
from tests.usd_plugin.stages import add_camera, add_mesh, new_stage, scene_of
from tools.reference import render_reference
from usd_plugin.errors import SceneError

RES = 32
PINHOLE = Effects(False, False, False, (1.0, 1.0))
RED, GREY = (0.9, 0.1, 0.1), (0.5, 0.5, 0.5)
FRONT_DEPTH, BACK_DEPTH = 8.0, 12.0


def clipped_stage(clipping=None):
    stage = new_stage()
    cam = add_camera(stage, z=10.0)
    if clipping is not None:
        cam.CreateClippingRangeAttr(Gf.Vec2f(*clipping))
    for path, z, half, color in (("/World/Front", 10.0 - FRONT_DEPTH, 1.0, RED),
                                 ("/World/Back", 10.0 - BACK_DEPTH, 20.0, GREY)):
        mesh = add_mesh(stage, path, [(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)],
                        [4], [0, 1, 2, 3])
        mesh.CreateDisplayColorAttr([Gf.Vec3f(*color)])
    return stage


def _ldi(clipping):
    snap = scene_of(clipped_stage(clipping)).snapshot(1.0)
    return render_ldi(snap, RES, RES, 4, "albedo")


def _reference(clipping):
    scene = scene_of(clipped_stage(clipping))
    return render_reference(scene, None, 1.0, RES, RES, 1, PINHOLE, "albedo", pixel_filter="none").rgba


def test_default_range_sees_both_quads():
    ldi = _ldi(None)
    assert ldi.layer_count == 2
    centre = ldi.depth[:, RES // 2, RES // 2]
    np.testing.assert_allclose(centre, (FRONT_DEPTH, BACK_DEPTH), rtol=1e-6)


def test_near_plane_behind_the_front_quad_reveals_the_back_one():
    ldi = _ldi((9.0, 100.0))
    assert ldi.layer_count == 1
    np.testing.assert_allclose(ldi.depth[0][ldi.coverage[0]], BACK_DEPTH, rtol=1e-3)
    assert ldi.coverage[0].all()
    np.testing.assert_allclose(ldi.color[0, RES // 2, RES // 2], GREY, rtol=1e-6)
    ref = _reference((9.0, 100.0))
    np.testing.assert_allclose(ref[..., :3], np.broadcast_to(GREY, (RES, RES, 3)), rtol=1e-6)


def test_far_plane_before_the_back_quad_drops_it():
    ldi = _ldi((1.0, 10.0))
    assert ldi.layer_count == 1
    assert 0 < ldi.coverage[0].sum() < RES * RES  # the red quad only, the background is empty
    np.testing.assert_allclose(ldi.depth[0][ldi.coverage[0]], FRONT_DEPTH, rtol=1e-6)
    ref = _reference((1.0, 10.0))
    np.testing.assert_array_equal(ref[..., 3] > 0.5, ldi.coverage[0])
    np.testing.assert_allclose(ref[ldi.coverage[0], :3], np.broadcast_to(RED, (ldi.coverage[0].sum(), 3)), rtol=1e-6)


def test_range_between_the_quads_sees_nothing():
    assert not _ldi((8.5, 11.5)).coverage.any()
    assert not _reference((8.5, 11.5))[..., 3].any()


def test_clipping_is_by_depth_not_by_distance():
    """A far plane just beyond the back quad keeps its corners, which are farther than 12
    along their rays but at depth 12."""
    ldi = _ldi((1.0, 12.01))
    back = np.any(np.abs(ldi.depth - BACK_DEPTH) < 1e-3, axis=0)
    assert back.all()  # in the image corners the ray distance is ~12.8


@pytest.mark.parametrize("clipping", [(10.0, 1.0), (0.0, 100.0), (-1.0, 100.0), (5.0, 5.0),
                                      (float("nan"), 100.0), (1.0, float("inf"))])
def test_bad_range_is_one_line_naming_the_attribute(clipping):
    scene = scene_of(clipped_stage(clipping))
    with pytest.raises(SceneError, match=r"^/World/Cam\.clippingRange = \(.*\): need finite 0 < near < far") as err:
        scene.snapshot(1.0)
    assert "\n" not in str(err.value)
