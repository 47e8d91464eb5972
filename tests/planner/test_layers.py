"""The layers a shot needs (planner.layers): a scene of known depth complexity."""

from __future__ import annotations

import numpy as np

from planner.layers import choose_layers, keep_layers
from tests.gpu_builders import TIME, linear_flow, make_ldi

H = W = 48


def _three_surfaces(square_motion_px: float, far_motion_px: float):
    """Inside a 16 px square: [square (depth 5), plane (10), far plane (20)]; outside: [plane, far
    plane]. Over the shutter the square moves ``square_motion_px`` in x, the far plane
    ``far_motion_px``, the plane not at all."""
    inside = np.zeros((H, W), bool)
    inside[16:32, 16:32] = True
    depth = np.full((3, H, W), np.inf, np.float32)
    depth[0] = np.where(inside, 5.0, 10.0)
    depth[1] = np.where(inside, 10.0, 20.0)
    depth[2][inside] = 20.0
    color = np.ones((3, H, W, 3), np.float32)
    ldi = make_ldi(color, depth)
    ldi.object_id[0][inside] = 1
    ldi.object_id[1][~inside] = 2
    ldi.object_id[2][inside] = 2
    motion = np.zeros((3, H, W, 3), np.float32)
    motion[0, inside, 0] = square_motion_px
    motion[1, ~inside, 0] = far_motion_px
    motion[2, inside, 0] = far_motion_px
    return ldi, linear_flow(TIME, depth, [motion])


def test_a_layer_that_nothing_uncovers_is_dropped():
    ldi, flow = _three_surfaces(square_motion_px=4.0, far_motion_px=0.0)
    choice = choose_layers(ldi, flow, budget=8)
    assert choice.texels == [H * W, H * W, 16 * 16]  # the depth complexity: 3 surfaces inside, 2 outside
    assert choice.kept == 2  # the plane behind the moving square is revealed, the far plane never
    assert 0 < choice.revealable[1] < choice.texels[1] and choice.revealable[2] == 0
    assert abs(choice.motion_px[1] - 4.0) < 1e-6
    kept_ldi, kept_flow = keep_layers(ldi, flow, choice)
    assert kept_ldi.layer_count == 2 and kept_flow.n_layers == 2
    assert kept_ldi.max_layers == 2  # a pixel with 2 surfaces does not escape to the environment
    assert kept_ldi.extra["layer_choice"]["kept"] == 2
    assert any("layer2: dropped" in r for r in kept_ldi.extra["layer_choice"]["reasons"])


def test_a_static_shot_needs_one_layer_and_a_moving_far_plane_three():
    ldi, flow = _three_surfaces(square_motion_px=0.0, far_motion_px=0.0)
    assert choose_layers(ldi, flow, budget=8).kept == 1
    ldi, flow = _three_surfaces(square_motion_px=4.0, far_motion_px=3.0)
    choice = choose_layers(ldi, flow, budget=8)
    assert choice.kept == 3
    kept_ldi, kept_flow = keep_layers(ldi, flow, choice)
    assert kept_ldi is not ldi and kept_ldi.layer_count == 3 and kept_flow is flow


def test_what_shows_through_a_partly_covered_texel_is_kept():
    ldi, flow = _three_surfaces(square_motion_px=0.0, far_motion_px=0.0)
    ldi.alpha = ldi.coverage.astype(np.float32)
    ldi.alpha[0, 16:32, 31] = 0.5  # the square's right column is half covered: the plane shows through
    choice = choose_layers(ldi, flow, budget=8)
    assert choice.kept == 2 and choice.revealable[1] == 16
