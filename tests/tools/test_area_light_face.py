"""A face that an area light's centre does not reach, but the rest of the light does (issue 11,
item 4: Bouncing Cubes' pink front face rendered black after the warp).

The scene: a 20 cm cube on a floor, seen from the front, under a 60 x 60 cm RectLight whose
centre lies 5 cm *behind* the plane of the cube's front face (as the softbox over Bouncing
Cubes' pink cube). The centre sample is below the face's horizon, so the centre's irradiance
there is 0, yet the front third of the light shines on it. The executors keep the LDI's
irradiance fixed and move only visibility over the light samples (paper §6.4), so an LDI that
stores the centre's irradiance renders the face black in every warped sample; the reference
(distribution ray tracing over the light) shows it lit.
"""

from __future__ import annotations

import numpy as np
import pytest

from examples import _common as c
from flowschema.images import read_rgba
from planner import lights as lightlib
from planner.effects import resolve_effects
from planner.ldi import render_ldi
from tools.cli import main
from tools.shot import Shot

RES = 32
SIZE = 20.0  # cm, cube edge; the front face is the plane z = SIZE / 2
LIGHT_Z = SIZE / 2.0 - 5.0  # cm: the light's centre 5 cm behind the front face's plane
LIGHT_SIZE = 60.0  # cm


def _author(path):
    stage = c.new_stage("a cube face lit only by the front part of a softbox")
    cam = c.camera(stage, 0.0, 100.0)
    c.camera_pose(cam).look((0.0, 30.0, 90.0), (0.0, 10.0, 0.0))
    c.rect_light(stage, "/World/Lights/Softbox", (0.0, 150.0, LIGHT_Z), (0.0, 0.0, LIGHT_Z), LIGHT_SIZE, LIGHT_SIZE,
                 50.0)
    pts, counts, indices = c.grid_plane(200.0, 200.0, 2, 2)
    c.display_color(c.mesh(stage, "/World/Floor", pts, counts, indices), (0.6, 0.6, 0.6))
    cube = c.cube(stage, "/World/Cube", SIZE, translate=(0.0, SIZE / 2.0, 0.0))
    c.display_color(cube, (0.55, 0.25, 0.7))
    return c.save(stage, path)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return _author(tmp_path_factory.mktemp("face") / "face.usda")


def _front_face(ldi) -> np.ndarray:
    """(H, W) bool: layer-0 pixels on the cube's front face, one pixel in from its outline."""
    cube = ldi.object_paths.index("/World/Cube")
    face = (ldi.object_id[0] == cube) & (ldi.normal[0, ..., 2] > 0.99)
    inner = face.copy()
    for axis in (0, 1):
        for step in (-1, 1):
            inner &= np.roll(face, step, axis=axis)
    return inner


def test_the_ldi_stores_the_whole_lights_irradiance_on_a_face_its_centre_misses(scene):
    shot = Shot.open(scene)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "lit")
    snap = shot.snapshot(effects.root_time)
    ldi = render_ldi(snap, RES, RES, 2, "lit", shot.frame)
    face = _front_face(ldi)
    assert face.sum() >= 20
    light = snap.lights[0]
    p = ldi.position[0][face].astype(np.float64)
    n = ldi.normal[0][face].astype(np.float64)
    centre = lightlib.sample_light(light, 0.0, 0.0, lightlib.scene_centre(snap))
    e0, _, _ = lightlib.irradiance(centre, p, n)
    assert np.all(e0 == 0.0)  # the premise: the centre is below the face's horizon
    # brute force: the mean of 64 x 64 light samples over the parameter square
    k = 64
    grid = (np.arange(k) + 0.5) / k * 2.0 - 1.0
    expected = np.zeros((p.shape[0], 3))
    for u in grid:
        for v in grid:
            e, _, _ = lightlib.irradiance(lightlib.sample_light(light, u, v, lightlib.scene_centre(snap)), p, n)
            expected += e / (k * k)
    assert np.all(expected[:, 0] > 0.05)  # the front part of the light reaches every pixel
    np.testing.assert_allclose(ldi.irradiance[0][face][:, 0], expected, rtol=0.03)
    np.testing.assert_array_equal(ldi.visibility[0][face][:, 0], 1.0)  # nothing occludes that part
    np.testing.assert_allclose(ldi.color[0][face], ldi.albedo[0][face] / np.pi * expected, rtol=0.03)


def test_the_warped_face_is_lit_like_the_reference(scene, tmp_path):
    common = [str(scene), "--res", f"{RES}x{RES}", "--shading", "lit"]
    assert main(["render", *common, "--backend", "cpu", "-o", str(tmp_path / "r.exr")]) == 0
    assert main(["reference", *common, "--spp", "64", "-o", str(tmp_path / "ref.exr")]) == 0
    shot = Shot.open(scene)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "lit")
    assert "light_u" in effects.dimensions  # soft shadows: the light is sampled
    face = _front_face(render_ldi(shot.snapshot(effects.root_time), RES, RES, 1, "albedo", shot.frame))
    render = read_rgba(tmp_path / "r.exr")[face][:, :3]
    ref = read_rgba(tmp_path / "ref.exr")[face][:, :3]
    assert ref.mean() > 0.02  # the reference shows the face lit (measured 0.052)
    # mean |error| within 10 % of the reference's face mean (measured 2.7 %: the reference's own
    # noise at 64 spp); with the centre's irradiance in the LDI the face was 0 everywhere
    assert np.abs(render - ref).mean() < 0.1 * ref.mean(), (render.mean(axis=0), ref.mean(axis=0))
