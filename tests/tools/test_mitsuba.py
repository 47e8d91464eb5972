"""tools.mitsuba maps a SceneSnapshot to Mitsuba 3 as minwarp means it: known scenes rendered by
Mitsuba and by ``minwarp reference`` (embree) agree, and break when a mapping is wrong."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from planner.effects import Effects
from tests.helpers import StaticScene, look_down_z, mesh_item, snapshot
from tools.quality import ssim_psnr
from tools.reference import render_reference
from usd_plugin.snapshot import Light, Texture

pytest.importorskip("mitsuba")
from tools.mitsuba import render_mitsuba  # noqa: E402

PINHOLE = Effects(False, False, False, (1.0, 1.0))
SHADOWS = Effects(False, False, True, (1.0, 1.0))


def _texture_scene():
    """A textured quad (an asymmetric 4 x 4 texture, scale and bias), a triangle with per-corner
    colours, and a quad wound away from the camera, seen through a 48 x 32 pinhole."""
    image = np.zeros((4, 4, 3), np.float32)
    image[..., 0] = np.linspace(0.1, 0.9, 4)[None, :]  # red grows along u
    image[:2, :, 2] = 0.8  # the top half (v > 0.5) is blue
    tex = Texture("mem://grid", image, "clamp", "clamp", np.full(3, 0.9, np.float32), np.full(3, 0.05, np.float32))
    quad = mesh_item([[-3, -1.5, 0], [0, -1.5, 0], [0, 1.5, 0], [-3, 1.5, 0]], [[0, 1, 2], [0, 2, 3]], 0)
    uv = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], np.float32)
    quad = dataclasses.replace(quad, corner_uvs=uv, texture=tex)
    tri = mesh_item([[0.5, -1.5, 0], [3, -1.5, 0], [1.5, 1.5, 0]], [[0, 1, 2]], 1)
    corners = np.array([[[1, 0, 0], [0, 1, 0], [0, 0, 1]]], np.float32)
    tri = dataclasses.replace(tri, corner_colors=corners)
    back = mesh_item([[-4, 2, -1], [-4, -2, -1], [4, -2, -1], [4, 2, -1]], [[0, 2, 1], [0, 3, 2]], 2, (0.3, 0.6, 0.3))
    return snapshot([quad, tri, back], look_down_z(10.0, focal=5.0, aperture=4.0))


def test_albedo_textures_corner_colours_and_back_faces_match_the_reference():
    snap = _texture_scene()
    ours = render_reference(StaticScene(snap), None, 1.0, 48, 32, 64, PINHOLE, "albedo", seed=1).rgba
    theirs = render_mitsuba(snap, 48, 32, 64, "albedo", seed=1).rgba
    assert theirs.shape == (32, 48, 4)
    ssim, psnr = ssim_psnr(theirs, ours)
    assert ssim >= 0.97 and psnr >= 35.0, (ssim, psnr)
    np.testing.assert_allclose(theirs[..., 3], ours[..., 3], atol=0.1)
    # the comparison can fail: the texture upside down is clearly worse
    tex = snap.meshes[0].texture
    flipped = dataclasses.replace(tex, image=np.ascontiguousarray(tex.image[::-1]))
    upside_down = dataclasses.replace(snap, meshes=(dataclasses.replace(snap.meshes[0], texture=flipped),) + snap.meshes[1:])
    assert ssim_psnr(render_mitsuba(upside_down, 48, 32, 64, "albedo", seed=1).rgba, ours)[1] < psnr - 8.0


def test_black_wrap_is_the_bias_outside_the_texture():
    snap = _texture_scene()
    tex = dataclasses.replace(snap.meshes[0].texture, wrap_s="black", wrap_t="black")
    uv = snap.meshes[0].corner_uvs * 2.0 - 0.5  # half of the quad looks outside [0, 1]^2
    quad = dataclasses.replace(snap.meshes[0], texture=tex, corner_uvs=uv)
    snap = dataclasses.replace(snap, meshes=(quad,) + snap.meshes[1:])
    ours = render_reference(StaticScene(snap), None, 1.0, 48, 32, 64, PINHOLE, "albedo", seed=1).rgba
    theirs = render_mitsuba(snap, 48, 32, 64, "albedo", seed=1).rgba
    assert ssim_psnr(theirs, ours)[1] >= 33.0


def _light(kind: str) -> Light:
    """One light of each UsdLux kind above a floor, its -Z (emitting side) pointing down."""
    m = np.eye(4)
    m[:3, 3] = (1.0, 0.5, 4.0)
    if kind == "rect":
        return Light("/L", "rect", np.full(3, 40.0), m, width=2.0, height=1.0)
    if kind == "disk":
        return Light("/L", "disk", np.full(3, 40.0), m, radius=0.8)
    if kind == "sphere":
        return Light("/L", "sphere", np.full(3, 100.0), m, radius=0.5)
    if kind == "point":
        return Light("/L", "sphere", np.full(3, 300.0), m, radius=0.0, treat_as_point=True)
    if kind == "distant":
        tilt = trimesh.transformations.rotation_matrix(np.radians(30.0), (1.0, 0.0, 0.0))
        return Light("/L", "distant", np.full(3, 2.0), tilt)
    return Light("/L", "dome", np.full(3, 0.5), np.eye(4))


@pytest.mark.parametrize("kind", ["rect", "disk", "sphere", "point", "distant", "dome"])
def test_lit_lights_match_the_reference(kind):
    box = trimesh.creation.box((1.5, 1.5, 1.5))
    box.apply_translation((0.0, 0.0, -1.5))
    floor = np.array([[-6, -6, -3], [6, -6, -3], [6, 6, -3], [-6, 6, -3]], float)
    items = [mesh_item(box.vertices, box.faces, 0, (0.9, 0.5, 0.2)), mesh_item(floor, [[0, 1, 2], [0, 2, 3]], 1)]
    snap = snapshot(items, look_down_z(10.0, focal=5.0, aperture=5.0), [_light(kind)])
    effects = SHADOWS if snap.lights[0].is_area else PINHOLE
    ours = render_reference(StaticScene(snap), None, 1.0, 32, 32, 128, effects, "lit", seed=1).rgba
    theirs = render_mitsuba(snap, 32, 32, 128, "lit", seed=1).rgba
    mean_ours, mean_theirs = ours[..., :3].mean(), theirs[..., :3].mean()
    assert mean_theirs == pytest.approx(mean_ours, rel=0.04)  # a wrong unit or side is off by far more
    ssim, psnr = ssim_psnr(theirs, ours)
    # the dome's occlusion is sampled in both (128 spp): its noise, not a bias, caps SSIM near .96
    assert ssim >= (0.94 if kind == "dome" else 0.97) and psnr >= 35.0, (ssim, psnr)


def test_a_plane_through_the_aperture_is_seen_from_both_sides():
    # a thin board edge-on to the lens centre: the upper half of the lens sees its top, the lower
    # half its bottom (albedo mode adds a second, back-side pass)
    cam = look_down_z(10.0, focal=5.0, aperture=4.0, f_stop=2.0, focus=6.0)  # lens radius 1.25
    board = mesh_item([[-2, 0, 6], [2, 0, 6], [2, 0, 2], [-2, 0, 2]], [[0, 1, 2], [0, 2, 3]], 0, (0.9, 0.4, 0.1))
    wall = mesh_item([[-9, -9, -4], [9, -9, -4], [9, 9, -4], [-9, 9, -4]], [[0, 1, 2], [0, 2, 3]], 1, (0.2, 0.3, 0.5))
    snap = snapshot([board, wall], cam)
    dof = Effects(True, False, False, (1.0, 1.0))
    ours = render_reference(StaticScene(snap), None, 1.0, 32, 32, 128, dof, "albedo", seed=1).rgba
    theirs = render_mitsuba(snap, 32, 32, 128, "albedo", seed=1).rgba
    ssim, psnr = ssim_psnr(theirs, ours)
    assert ssim >= 0.97 and psnr >= 35.0, (ssim, psnr)
