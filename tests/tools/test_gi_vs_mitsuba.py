"""``--shading gi`` against Mitsuba 3's ``path`` integrator (an independent path tracer).

A Cornell-like box (red and green side walls, white floor, ceiling and back, two blocks) lit by a
rect light under its ceiling (with a black housing, the back Mitsuba's emitter shape has), pinhole: colour bleeding is a large part of the image, so the
comparison can fail: our lit image scores clearly lower against Mitsuba's GI one, and so does a
GI image with one bounce where Mitsuba traces three. Both images at ``SPP`` samples per pixel,
compared after one global gain (least squares), as issue 13 asks. Slow (Mitsuba's scalar variant).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from planner.effects import Effects
from planner.gi import GiSettings
from tests.helpers import StaticScene, look_down_z, mesh_item, snapshot
from tools.quality import ssim_psnr
from tools.reference import render_reference
from usd_plugin.snapshot import Light

pytest.importorskip("mitsuba")
from tools.mitsuba import render_mitsuba  # noqa: E402

PINHOLE = Effects(False, False, False, (1.0, 1.0))
RES = 32
SPP = 512


def _quad(corners, object_id, color):
    return mesh_item(np.asarray(corners, float), [[0, 1, 2], [0, 2, 3]], object_id, color)


def cornell_box():
    """The box [-1, 1]^3 open towards +Z, the camera at z = 3.4 looking down -Z (Y up)."""
    white, red, green = (0.75, 0.75, 0.75), (0.75, 0.15, 0.12), (0.15, 0.7, 0.15)
    items = [
        _quad([[-1, -1, 1], [1, -1, 1], [1, -1, -1], [-1, -1, -1]], 0, white),  # floor
        _quad([[-1, 1, -1], [1, 1, -1], [1, 1, 1], [-1, 1, 1]], 1, white),  # ceiling
        _quad([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1]], 2, white),  # back
        _quad([[-1, -1, 1], [-1, -1, -1], [-1, 1, -1], [-1, 1, 1]], 3, red),  # left
        _quad([[1, -1, -1], [1, -1, 1], [1, 1, 1], [1, 1, -1]], 4, green),  # right
    ]
    for k, (size, pos, angle) in enumerate((((0.6, 1.2, 0.6), (-0.4, -0.4, -0.4), 20.0),
                                            ((0.55, 0.55, 0.55), (0.45, -0.725, 0.2), -15.0))):
        b = trimesh.creation.box(size)
        b.apply_transform(trimesh.transformations.rotation_matrix(np.radians(angle), (0, 1, 0)))
        b.apply_translation(pos)
        items.append(mesh_item(b.vertices, b.faces, 5 + k, white))
    # the light's black back, which Mitsuba's rect emitter has and ours (no geometry) has not
    items.append(_quad([[-0.3, 0.975, -0.3], [0.3, 0.975, -0.3], [0.3, 0.975, 0.3], [-0.3, 0.975, 0.3]], 7, (0, 0, 0)))
    m = np.eye(4)
    m[:3, :3] = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]  # local -Z is world -Y: down
    m[:3, 3] = (0.0, 0.97, 0.0)
    light = Light("/World/Light", "rect", np.full(3, 12.0), m, width=0.6, height=0.6)
    return snapshot(items, look_down_z(3.4, focal=5.0, aperture=5.4), [light])


def _gained(theirs, ours):
    a, b = ours[..., :3].astype(np.float64), theirs[..., :3].astype(np.float64)
    gain = float((a * b).sum() / (b * b).sum())
    return np.concatenate([theirs[..., :3] * gain, theirs[..., 3:]], axis=-1), gain


@pytest.mark.slow
def test_gi_matches_mitsubas_path_tracer_in_a_cornell_box():
    snap = cornell_box()
    scene = StaticScene(snap)
    gi = render_reference(scene, None, 1.0, RES, RES, SPP, PINHOLE, "gi", seed=1, gi=GiSettings(3)).rgba
    one = render_reference(scene, None, 1.0, RES, RES, SPP // 4, PINHOLE, "gi", seed=1, gi=GiSettings(1)).rgba
    lit = render_reference(scene, None, 1.0, RES, RES, SPP // 4, PINHOLE, "lit", seed=1).rgba
    theirs, gain = _gained(render_mitsuba(snap, RES, RES, 2 * SPP, "gi", seed=1, bounces=3).rgba, gi)
    ssim, psnr = ssim_psnr(theirs, gi)
    # measured: gain 1.003, SSIM .996, PSNR 42.5 dB
    assert abs(gain - 1.0) < 0.05, gain  # the energy of three bounces agrees without the gain, too
    assert ssim >= 0.97, (ssim, psnr)
    assert ssim_psnr(_gained(theirs, lit)[0], lit)[1] < psnr - 3.0
    assert ssim_psnr(_gained(theirs, one)[0], one)[1] < psnr - 1.0


SHADER_BALL = "usd/usd-wg-assets/full_assets/StandardShaderBall/standard_shader_ball_scene.usda"


@pytest.mark.slow
def test_gi_matches_mitsuba_on_the_standard_shader_ball():
    """The shared asset with its five RectLights and UsdPreviewSurface albedos, pinhole, 48²."""
    from pathlib import Path

    from planner.effects import resolve_effects
    from tools.shot import Shot

    path = Path(__file__).resolve().parents[2].parent / "shared" / "assets" / SHADER_BALL
    if not path.exists():
        pytest.skip(f"{path} is not here")
    shot = Shot.open(path)
    effects = resolve_effects(shot, shot.camera, shot.frame, "none", "gi")
    snap = shot.snapshot(effects.root_time)
    assert [l.kind for l in snap.lights] == ["rect"] * 5
    ours = render_reference(shot, shot.camera, shot.frame, 48, 48, 256, effects, "gi", seed=1).rgba
    theirs, gain = _gained(render_mitsuba(snap, 48, 48, 512, "gi", seed=1, bounces=3).rgba, ours)
    ssim, psnr = ssim_psnr(theirs, ours)
    # measured at 64², 128 / 256 spp: gain 1.007, SSIM .957, PSNR 35.9 dB (lit against Mitsuba's lit: .949);
    # short of .97: the scene's 15 surfaces per ray and its small lights keep both images noisy
    assert abs(gain - 1.0) < 0.05, gain
    assert ssim >= 0.94 and psnr >= 33.0, (ssim, psnr)
