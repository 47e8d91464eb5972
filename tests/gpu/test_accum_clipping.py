"""The accumulation-buffer competitor honours the camera's clippingRange (issue 19, item 3)."""

from __future__ import annotations

import numpy as np
import pytest

from planner.effects import Effects
from planner.ldi import render_ldi
from tests.planner.test_clipping import RES, clipped_stage
from tests.usd_plugin.stages import scene_of


def test_clipped_depth_range_cuts_the_scene_range_to_the_clipping_range():
    from tools.accum import clipped_depth_range

    assert clipped_depth_range((7.0, 13.0), (1.0, 1e6)) == (7.0, 13.0)
    assert clipped_depth_range((7.0, 13.0), (9.0, 10.0)) == (9.0, 10.0)
    assert clipped_depth_range((7.0, 13.0), (20.0, 30.0)) == (20.0, 30.0)  # all outside: GL clips all


def _one_sample_plan():
    from flowschema.domain import SampleDomain
    from flowschema.plan import OutputSpec, Plan

    return Plan(domain=SampleDomain(("time",)), p=1.0, b=np.ones(1), samples=np.zeros((1, 1)),
                parent=np.array([-1], np.int32), stack_pops=np.zeros(1, np.int32),
                stack_pushes=np.zeros(1, np.uint8), tile_size=0, tile_clusters=np.zeros((0, 0), np.int32),
                cluster_bounds=np.zeros((0, 1)), cluster_updates=np.zeros((1, 0), np.uint8),
                aggregation=(np.array([0, 1]), np.zeros(1, np.int64), np.ones(1)),
                outputs=(OutputSpec("beauty", "single"),))


@pytest.mark.parametrize("clipping", [None, (9.0, 100.0), (1.0, 10.0), (8.5, 11.5)])
def test_accum_pass_is_the_clipped_ldi_front_layer(gl_ctx, clipping):
    from tools.accum import AccumRenderer

    scene = scene_of(clipped_stage(clipping))
    ldi = render_ldi(scene.snapshot(1.0), RES, RES, 1, "albedo")
    r = AccumRenderer(gl_ctx, shadow_size=64)
    try:
        img = r.render(scene, Effects(False, False, False, (1.0, 1.0)), _one_sample_plan(), RES, RES, "albedo")["beauty"]
    finally:
        r.release()
    np.testing.assert_array_equal(img[..., 3] > 0.5, ldi.coverage[0])
    np.testing.assert_allclose(img[..., :3][ldi.coverage[0]], ldi.color[0][ldi.coverage[0]], atol=2e-3)
