"""An external root (``--root BEAUTY.exr``, :mod:`planner.external_root`) on hand-made scenes.

Depths are checked against closed forms: a plane ``z = 0`` seen from ``(0, 0, D)`` looking down
-Z is at view depth D in every pixel, and at ray distance ``D / cos theta`` with theta computed
here from the film geometry (not through :class:`planner.camera.ThinLensCamera`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from planner.effects import Effects
from planner.external_root import (RootReport, chromaticity_matrix, effects_for_root, place_root,
                                   read_root)
from planner.ldi import render_ldi
from tests.helpers import look_down_z, mesh_item, point_light, snapshot
from tools.root_check import write_beauty
from usd_plugin.errors import MinwarpError

W, H, D = 24, 16, 10.0
#: ACEScg (AP1) primaries and its ACES white, CIE xy, OpenEXR chromaticities order
AP1 = (0.713, 0.293, 0.165, 0.830, 0.128, 0.044, 0.32168, 0.33767)
#: pure ACEScg red in linear Rec.709 (the AP1 → Rec.709 matrix's first column, ACES CTL with
#: Bradford adaptation: 1.70505, -0.13026, -0.02400)
AP1_RED_IN_REC709 = (1.70505, -0.13026, -0.02400)


def _cos_theta(cam, width, height, overscan=0):
    """(h, w) cosine of each pixel ray with the view axis, from the film geometry."""
    ys, xs = np.mgrid[-overscan:height + overscan, -overscan:width + overscan]
    fx = (2.0 * (xs + 0.5) / width - 1.0) * 0.5 * cam.horizontal_aperture
    fy = (1.0 - 2.0 * (ys + 0.5) / height) * 0.5 * cam.horizontal_aperture * height / width
    return cam.focal_length / np.sqrt(fx**2 + fy**2 + cam.focal_length**2)


def _plane_scene(lights=()):
    """A 40 x 40 plane at z = 0 (fills the view) and a small box in front of it."""
    plane = mesh_item([[-20, -20, 0], [20, -20, 0], [20, 20, 0], [-20, 20, 0]], [[0, 1, 2], [0, 2, 3]], 0, (0.8, 0.8, 0.8))
    box = trimesh.creation.box((1.5, 1.5, 1.5))
    box.apply_translation((0.0, 0.0, 2.0))
    return snapshot([plane, mesh_item(box.vertices, box.faces, 1, (0.2, 0.4, 0.9))], look_down_z(D), lights)


def _beauty_of(ldi, color=(0.3, 0.5, 0.7)):
    """(H, W, 4) RGBA and (H, W) view depth of an LDI's front layer, ``color`` times 1 + x / W."""
    h, w = ldi.depth.shape[1:]
    rgb = np.asarray(color, np.float32) * (1.0 + np.arange(w, dtype=np.float32) / w)[None, :, None]
    rgba = np.concatenate([np.broadcast_to(rgb, (h, w, 3)), np.ones((h, w, 1), np.float32)], axis=-1)
    return rgba.astype(np.float32), ldi.depth[0].astype(np.float64)


def test_ray_distance_becomes_view_depth_and_z_is_kept(tmp_path):
    cam = look_down_z(D)
    cos = _cos_theta(cam, W, H)
    rgba = np.ones((H, W, 4), np.float32)
    write_beauty(tmp_path / "ray.exr", rgba, D / cos, "depth")
    write_beauty(tmp_path / "z.exr", rgba, np.full((H, W), D), "Z")
    ray, z = read_root(tmp_path / "ray.exr"), read_root(tmp_path / "z.exr")
    assert (ray.depth_kind, ray.channel, z.depth_kind, z.channel) == ("ray", "depth", "view", "Z")
    for root in (ray, z):
        np.testing.assert_allclose(place_root(root, cam, W, H).depth, D, rtol=1e-6)  # float32 storage
    # the corners' rays are ~22 deg off axis: read as Z the distances would be 8 % too deep
    assert read_root(tmp_path / "ray.exr").depth.max() > 1.08 * D


def test_overscan_fills_the_guard_band_and_the_extended_frame_is_accepted(tmp_path):
    cam = look_down_z(D)
    over, guard = 5, 3
    rgba = np.random.default_rng(0).random((H + 2 * over, W + 2 * over, 4)).astype(np.float32) + 0.1
    write_beauty(tmp_path / "over.exr", rgba, D / _cos_theta(cam, W, H, over), "depth", overscan=over)
    root = read_root(tmp_path / "over.exr")
    assert root.origin == (-over, -over) and root.display == (W, H) and root.size == (W + 2 * over, H + 2 * over)
    from planner.camera import widen_camera

    wide = widen_camera(cam, W, H, guard)
    placed = place_root(root, wide, W, H, guard)
    assert placed.inside.all()
    sub = rgba[over - guard:over - guard + H + 2 * guard, over - guard:over - guard + W + 2 * guard]
    np.testing.assert_allclose(placed.color[:, :, 0], sub[..., :3] / sub[..., 3:], rtol=1e-6)
    np.testing.assert_allclose(placed.depth, D, rtol=1e-6)
    # a band wider than the overscan: the outer ring is not covered
    wider = place_root(root, widen_camera(cam, W, H, over + 2), W, H, over + 2)
    assert not wider.inside[:2].any() and not wider.inside[:, -2:].any() and wider.inside[2:-2, 2:-2].all()
    # a file of the extended frame itself (display = data = frame + band)
    write_beauty(tmp_path / "ext.exr", rgba[over - guard:-(over - guard), over - guard:-(over - guard)],
                 np.full((H + 2 * guard, W + 2 * guard), D), "Z")
    ext = place_root(read_root(tmp_path / "ext.exr"), wide, W, H, guard)
    np.testing.assert_allclose(ext.color, placed.color, rtol=1e-6)


def _error(path, match):
    with pytest.raises(MinwarpError, match=match) as err:
        place_root(read_root(path), look_down_z(D), W, H)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_bad_files_give_one_line_naming_the_file(tmp_path):
    cam = look_down_z(D)
    _error(tmp_path / "none.exr", "no such file")
    _error(tmp_path, "a folder, not an image")
    (tmp_path / "text.exr").write_text("not an image")
    _error(tmp_path / "text.exr", "not a readable image")
    rgba, depth = np.ones((H, W, 4), np.float32), np.full((H, W), D)
    write_beauty(tmp_path / "nodepth.exr", rgba, depth, "velocity")
    _error(tmp_path / "nodepth.exr", "no depth channel: expected Z")
    write_beauty(tmp_path / "small.exr", rgba[:-2], depth[:-2], "Z")
    _error(tmp_path / "small.exr", f"a {W}x{H - 2} image: expected the {W}x{H} frame")
    bad = rgba.copy()
    bad[3, 3, 1] = np.nan
    write_beauty(tmp_path / "nan.exr", bad, depth, "Z")
    _error(tmp_path / "nan.exr", "NaN")
    moved = np.linalg.inv(cam.world_from_camera).T.copy()  # row vectors, as OpenEXR
    write_beauty(tmp_path / "same.exr", rgba, depth, "Z", attributes={"worldToCamera": moved})
    place_root(read_root(tmp_path / "same.exr"), cam, W, H)  # the shot's own camera passes
    flipped = moved @ np.diag([1.0, 1.0, -1.0, 1.0])  # left-handed camera space (RenderMan): same camera
    write_beauty(tmp_path / "lh.exr", rgba, depth, "Z", attributes={"worldToCamera": flipped})
    place_root(read_root(tmp_path / "lh.exr"), cam, W, H)
    moved[3, 0] += 0.5  # the eye half a unit to the side
    write_beauty(tmp_path / "moved.exr", rgba, depth, "Z", attributes={"worldToCamera": moved})
    _error(tmp_path / "moved.exr", "worldToCamera does not match /World/Camera")


def test_a_missing_colour_channel_is_named(tmp_path):
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(W, H, 3, oiio.FLOAT)
    spec.channelnames = ("R", "G", "Z")
    out = oiio.ImageOutput.create(str(tmp_path / "rg.exr"))
    out.open(str(tmp_path / "rg.exr"), spec)
    out.write_image(np.ones((H, W, 3), np.float32))
    out.close()
    _error(tmp_path / "rg.exr", "no B channel")


def test_colour_is_converted_from_the_files_space(tmp_path):
    rgba = np.zeros((H, W, 4), np.float32)
    rgba[..., 0], rgba[..., 3] = 1.0, 1.0
    depth = np.full((H, W), D)
    write_beauty(tmp_path / "tagged.exr", rgba, depth, "Z", attributes={"oiio:ColorSpace": "ACEScg"})
    write_beauty(tmp_path / "chroma.exr", rgba, depth, "Z")
    import OpenImageIO as oiio  # the chromaticities attribute (float[8]) as OpenEXR stores it

    buf = oiio.ImageBuf(str(tmp_path / "chroma.exr"))
    buf.specmod().attribute("chromaticities", oiio.TypeDesc("float[8]"), AP1)
    buf.write(str(tmp_path / "chroma2.exr"))
    write_beauty(tmp_path / "plain.exr", rgba, depth, "Z")
    tagged, chroma, plain = (read_root(tmp_path / n) for n in ("tagged.exr", "chroma2.exr", "plain.exr"))
    np.testing.assert_allclose(tagged.rgb[0, 0, 0], AP1_RED_IN_REC709, atol=2e-3)  # OCIO
    np.testing.assert_allclose(chroma.rgb[0, 0, 0], AP1_RED_IN_REC709, atol=2e-3)  # our Bradford matrix
    np.testing.assert_array_equal(plain.rgb[0, 0, 0], [1.0, 0.0, 0.0])
    assert "ap1" in tagged.color_space and "untagged" in plain.color_space  # OIIO writes ACEScg as lin_ap1_scene
    np.testing.assert_allclose(chromaticity_matrix((0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)), np.eye(3),
                               atol=1e-9)
    from planner.external_root import _to_scene_linear  # OpenImageIO writes no unknown space: the header as read

    with pytest.raises(MinwarpError, match="b.exr: colour space 'no_such_space' .* not in the OCIO config"):
        _to_scene_linear(tmp_path / "b.exr", rgba[..., :3], {"oiio:ColorSpace": "no_such_space"})


def test_matched_texels_take_the_beauty_and_the_rest_is_shaded_as_without_it(tmp_path):
    snap = _plane_scene([point_light((3.0, 4.0, 8.0))])
    plain = render_ldi(snap, W, H, 4, "lit")
    rgba, depth = _beauty_of(plain)
    rgba[..., :3] *= 0.5
    rgba[..., 3] = 0.5  # premultiplied by half coverage: the texel's colour is RGB / A
    wrong = np.zeros((H, W), bool)
    wrong[2, 3:9] = True  # six pixels 30 % too deep: no surface there
    write_beauty(tmp_path / "b.exr", rgba, np.where(wrong, depth * 1.3, depth), "Z")
    placed = place_root(read_root(tmp_path / "b.exr"), snap.camera, W, H)
    ldi = render_ldi(snap, W, H, 4, "lit", root=placed)
    report = RootReport(**ldi.extra["root"])
    assert (report.matched, report.unmatched, report.uncovered) == (W * H - 6, 6, 0)
    ok = ~wrong
    np.testing.assert_allclose(ldi.color[0][ok], rgba[..., :3][ok] / 0.5, rtol=1e-6)
    assert not ldi.irradiance[0][ok].any() and not ldi.visibility[0][ok].any()  # no light channels
    np.testing.assert_array_equal(ldi.color[0][wrong], plain.color[0][wrong])  # shaded by minwarp
    for name in ("depth", "position", "normal", "object_id", "prim_id", "bary", "albedo"):
        np.testing.assert_array_equal(getattr(ldi, name), getattr(plain, name), err_msg=name)
    np.testing.assert_array_equal(ldi.color[1:], plain.color[1:])  # back layers as --shading says
    assert "6 pixels' depth matches no surface within 2 %" in report.message()


def test_a_beauty_of_another_shot_is_refused_before_shading(tmp_path):
    snap = _plane_scene()
    rgba, depth = _beauty_of(render_ldi(snap, W, H, 1, "albedo"))
    write_beauty(tmp_path / "far.exr", rgba, depth * 1.5, "Z")  # another camera distance
    placed = place_root(read_root(tmp_path / "far.exr"), snap.camera, W, H)
    with pytest.raises(MinwarpError, match=r"far.exr: the depth of only 0 % of its 384 surface pixels matches"):
        render_ldi(snap, W, H, 4, "lit", root=placed)
    behind = mesh_item([[0, 0, 20], [1, 0, 20], [0, 1, 20]], [[0, 1, 2]], 0)  # behind the camera: nothing seen
    empty = dataclasses.replace(snap, meshes=(behind,))  # a stage that shows nothing where the beauty has surfaces
    with pytest.raises(MinwarpError, match="only 0 %"):
        render_ldi(empty, W, H, 4, "albedo", root=place_root(read_root(tmp_path / "far.exr"), snap.camera, W, H))
    write_beauty(tmp_path / "nothing.exr", np.zeros((H, W, 4), np.float32), np.full((H, W), np.inf), "Z")
    none = render_ldi(empty, W, H, 4, "albedo", root=place_root(read_root(tmp_path / "nothing.exr"), snap.camera, W, H))
    assert none.extra["root"]["matched"] == none.extra["root"]["surface"] == 0  # both empty: they agree
    with pytest.raises(MinwarpError, match="--ldi-spp 1"):
        render_ldi(snap, W, H, 4, "albedo", spp=4, root=placed)


def test_soft_shadows_are_off_with_an_external_root():
    on = Effects(True, False, True, (0.0, 0.0))
    off = effects_for_root(on, "auto")
    assert (off.dof, off.shadows) == (True, False) and off.skipped[-1][0] == "shadows"
    assert effects_for_root(Effects(True, False, False, (0.0, 0.0)), "dof") == Effects(True, False, False, (0.0, 0.0))
    with pytest.raises(MinwarpError, match="--effects shadows is impossible with --root"):
        effects_for_root(on, "dof,shadows")
    glass = Effects(True, False, True, (0.0, 0.0), caustics=True)  # the beauty holds its caustics too
    off = effects_for_root(glass, "auto")
    assert (off.dof, off.shadows, off.caustics) == (True, False, False)
    assert [name for name, _ in off.skipped] == ["shadows", "caustics"]
    with pytest.raises(MinwarpError, match="--effects caustics is impossible with --root"):
        effects_for_root(glass, "dof,caustics")


def _write_deep(path, samples):
    """A deep OpenEXR of ``samples[(y, x)] = [(r, g, b, a, z), ...]`` (in any depth order), H x W."""
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(W, H, 5, oiio.FLOAT)
    spec.channelnames, spec.deep = ("R", "G", "B", "A", "Z"), True
    dd = oiio.DeepData()
    dd.init(spec)
    for (y, x), values in samples.items():
        dd.set_samples(y * W + x, len(values))
        for k, v in enumerate(values):
            for c in range(5):
                dd.set_deep_value(y * W + x, c, k, float(v[c]))
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec) and out.write_deep_image(dd)
    out.close()


def test_a_deep_beauty_gives_every_layer_it_has_a_sample_of(tmp_path):
    snap = _plane_scene([point_light((3.0, 4.0, 8.0))])
    plain = render_ldi(snap, W, H, 4, "lit")
    tints = np.array([[0.9, 0.1, 0.1], [0.1, 0.9, 0.1], [0.1, 0.1, 0.9], [0.5, 0.5, 0.5]])
    samples = {}
    for y in range(H):
        for x in range(W):
            layers = [k for k in range(plain.layer_count) if np.isfinite(plain.depth[k, y, x])]
            a = 0.25 if (y, x) == (8, 12) else 1.0  # a partly covering front sample, premultiplied
            samples[(y, x)] = [(*(tints[k] * (a if k == 0 else 1.0)), a if k == 0 else 1.0, plain.depth[k, y, x])
                               for k in reversed(layers)]  # written back to front: the reader sorts
    _write_deep(tmp_path / "deep.exr", samples)
    root = read_root(tmp_path / "deep.exr")
    assert root.deep and root.depth.shape[-1] == max(len(v) for v in samples.values())
    ldi = render_ldi(snap, W, H, 4, "lit", root=place_root(root, snap.camera, W, H))
    report = RootReport(**ldi.extra["root"])
    cov = plain.coverage
    assert report.matched == W * H and report.back_matched == int(cov[1:].sum()) > 0, report
    for k in range(plain.layer_count):
        np.testing.assert_allclose(ldi.color[k][cov[k]], np.broadcast_to(tints[k], ldi.color[k][cov[k]].shape),
                                   rtol=1e-6, err_msg=f"layer {k}")
    assert "back-layer texels take its deep samples" in report.message()
