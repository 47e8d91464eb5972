"""The real scenes of ../shared/assets/MANIFEST.md open and give sane snapshots."""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.usd_plugin.stages import ASSETS, write_layer
from usd_plugin.scene import Scene

USD = ASSETS / "usd"
SHADER_BALL = "usd-wg-assets/full_assets/StandardShaderBall/standard_shader_ball_scene.usda"
PYRAMIDS = "usd-wg-assets/full_assets/SubdivisionSurfaces/Creases_SpinningPyramids.usda"
CUBE = "usd-wg-assets/test_assets/_common/animated_cube_translation.usda"
BOX = "usd-wg-assets/test_assets/USDZ/BoxAnimated/BoxAnimated.usdz"
TEAPOT = "usd-wg-assets/full_assets/Teapot/Teapot.usd"
CAMERA_MOVING = ("OpenUSD/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLAnimatedCamera/"
                 "cameraMoving.usda")

# scene -> (camera prim path, triangles at the start time code)
EXPECTED = {
    SHADER_BALL: ("/standard_shader_ball_scene/camera", 15980),
    PYRAMIDS: ("/World/Camera", 144),
    CUBE: ("/World/camera", 12),
    BOX: ("<auto>", 254),
    TEAPOT: ("<auto>", 2472),
    CAMERA_MOVING: ("/World/main_cam", 24),
}

pytestmark = pytest.mark.skipif(not USD.is_dir(), reason=f"shared assets not found at {ASSETS}")

_OPENED: dict[str, Scene] = {}


def scene(rel: str) -> Scene:
    """Each asset opened once per test session (the shader ball reads 2k EXR textures)."""
    if rel not in _OPENED:
        _OPENED[rel] = Scene.open(USD / rel)
    return _OPENED[rel]


@pytest.mark.parametrize("rel", list(EXPECTED), ids=lambda r: r.rsplit("/", 1)[-1])
def test_asset_opens_and_snapshots(rel):
    s = scene(rel)
    snap = s.snapshot(s.start_time_code)
    cam_path, triangles = EXPECTED[rel]
    assert snap.triangle_count == triangles
    assert snap.camera.prim_path == cam_path
    assert snap.camera.focal_length > 0 and snap.camera.horizontal_aperture > 0
    for m in snap.meshes:
        assert m.points.dtype == np.float64 and np.all(np.isfinite(m.points))
        assert m.triangles.dtype == np.int32 and m.triangles.max() < len(m.points)
        assert m.corner_colors.shape == (m.triangle_count, 3, 3)
        assert m.face_index.shape == (m.triangle_count,)
    assert len({m.object_id for m in snap.meshes}) == len(snap.meshes)
    if cam_path == "<auto>":
        # the whole object is in front of the auto camera
        lo, hi = snap.bounds()
        centre = snap.camera.camera_from_world @ np.r_[0.5 * (lo + hi), 1.0]
        assert centre[2] < 0 and np.allclose(centre[:2], 0, atol=1e-9 * np.abs(hi - lo).max())


def test_shader_ball_warns_about_missing_files_and_has_five_rect_lights():
    s = scene(SHADER_BALL)
    snap = s.snapshot(3.0)
    assert [w for w in s.warnings if "ground.ACEScg.exr" in w]
    assert [w for w in s.warnings if ".mtlx" in w]
    assert len(snap.lights) == 5 and all(l.kind == "rect" and l.is_area for l in snap.lights)
    assert snap.meters_per_unit == pytest.approx(0.01)
    walls = [m for m in snap.meshes if m.prim_path.startswith("/standard_shader_ball_scene/box/")]
    assert len(walls) == 5 and all(m.texture is not None for m in walls)
    assert all(m.corner_uvs.shape == (m.triangle_count, 3, 2) for m in walls)


def test_shader_ball_second_snapshot_is_cheap_and_reuses_static_items():
    s = scene(SHADER_BALL)
    first = s.snapshot(3.0)
    t = time.perf_counter()
    second = s.snapshot(3.5)
    elapsed = time.perf_counter() - t
    assert elapsed < 0.25, elapsed  # measured ~1 ms; generous for slow CI machines
    assert all(a is b for a, b in zip(first.meshes, second.meshes))


def test_spinning_pyramids_move_between_frames_1_and_2():
    s = scene(PYRAMIDS)
    assert s.has_motion(1, 2) is True
    a, b = s.snapshot(1.0), s.snapshot(2.0)
    assert not np.allclose(a.meshes[0].points, b.meshes[0].points)
    assert np.array_equal(a.meshes[0].triangles, b.meshes[0].triangles)


def test_camera_moving_camera_moves_one_unit_up_between_frames_1_and_2():
    s = scene(CAMERA_MOVING)
    a, b = s.camera_at(1.0), s.camera_at(2.0)
    assert np.allclose(b.world_from_camera[:3, 3] - a.world_from_camera[:3, 3], (0, 1, 0))
    assert s.has_motion(1, 2) is True
    assert a.f_stop == pytest.approx(5.6) and a.focus_distance == pytest.approx(5.0)


def test_animated_cube_translates_one_unit_per_frame_and_reads_the_lens():
    s = scene(CUBE)
    a, b = s.snapshot(10.0), s.snapshot(10.5)
    assert np.allclose(b.meshes[0].points - a.meshes[0].points, (0.5, 0, 0), atol=1e-12)
    assert a.camera.f_stop == pytest.approx(5.6)
    assert a.camera.focus_distance == pytest.approx(1129.0352, rel=1e-6)


def test_auto_cameras_are_the_same_at_every_time():
    s = scene(BOX)
    assert s.camera_at(0.0) is s.camera_at(45.0)
    assert [w for w in s.warnings if "no camera" in w]


def test_fancy_teapot_is_textured_from_its_jpg(tmp_path):
    shot = write_layer(tmp_path / "fancy.usda", f"""(
    defaultPrim = "Teapot"
)
def "Teapot" (
    prepend references = @{USD / TEAPOT}@
    variants = {{
        string modelVariant = "Fancy"
    }}
)
{{
}}
""")
    s = Scene.open(shot)
    item = s.snapshot(1.0).meshes[0]
    assert item.texture is not None and item.texture.path.endswith("tea_set_01_diff_2k.jpg")
    assert item.texture.image.shape == (2048, 2048, 3)
    assert np.all(item.corner_uvs >= -1e-6) and np.all(item.corner_uvs <= 1 + 1e-6)
    assert [w for w in s.warnings if "no camera" not in w] == []
