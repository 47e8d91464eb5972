"""The guard band's geometry: a widened camera sees the frame's rays shifted by g pixels, the
extreme samples of the domain, the aberration of a widened image, the crop and the LDI record."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flowschema.domain import SampleDomain
from gpu.outputs import crop_guard_band
from planner.camera import ThinLensCamera, widen_camera
from planner.flow.aberration import aberrate
from planner.guard import LENS_DIRECTIONS, TIME_VALUES, extreme_samples
from tests.helpers import look_down_z
from usd_plugin.errors import MinwarpError


@pytest.mark.parametrize("guard", [0, 3, 7.5])
def test_a_widened_camera_sees_every_frame_pixel_shifted_by_the_guard(guard):
    w, h = 40, 24
    state = dataclasses.replace(look_down_z(10.0, f_stop=2.0, focus=6.0), horizontal_aperture_offset=0.21,
                                vertical_aperture_offset=-0.13)
    frame, wide = ThinLensCamera(state, w, h), ThinLensCamera(widen_camera(state, w, h, guard), w + 2 * guard, h + 2 * guard)
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-5, w + 5, 50), rng.uniform(-5, h + 5, 50)  # inside and outside the frame
    lens = rng.uniform(-0.7, 0.7, (2, 50))  # points of the unit disk
    o1, d1 = frame.camera_rays(x, y, *lens)
    o2, d2 = wide.camera_rays(x + guard, y + guard, *lens)
    np.testing.assert_allclose(o2, o1, atol=1e-12)
    np.testing.assert_allclose(d2, d1, atol=1e-12)
    points = rng.uniform(-3, 3, (50, 3)) - [0.0, 0.0, 8.0]
    p1, p2 = frame.project(points, 0.4, -0.2), wide.project(points, 0.4, -0.2)
    np.testing.assert_allclose(p2[:, :2] - p1[:, :2], guard, atol=1e-9)  # pixels, unchanged flow
    np.testing.assert_allclose(p2[:, 2], p1[:, 2])
    # the pitch is kept: one pixel is the same film length in both, along x and along y
    assert wide.vertical_aperture / (h + 2 * guard) == pytest.approx(frame.vertical_aperture / h, rel=1e-12)


def test_extreme_samples_cover_the_shutter_ends_and_the_lens_rim_together():
    domain = SampleDomain(("time", "lens_u", "lens_v", "light_u", "light_v"))
    s = extreme_samples(domain)
    assert s.shape == (1 + TIME_VALUES * LENS_DIRECTIONS, 5)
    np.testing.assert_array_equal(s[0], 0.0)
    np.testing.assert_allclose(np.hypot(s[1:, 1], s[1:, 2]), 1.0)  # on the rim of the unit disk
    assert set(np.round(s[1:, 0], 6)) == {-1.0, -0.5, 0.0, 0.5, 1.0}
    np.testing.assert_array_equal(s[:, 3:], 0.0)  # light samples move shadows, not surfaces
    # every shutter end meets every lens direction (a moving object out of focus)
    assert np.sum((s[:, 0] == 1.0) & np.isclose(s[:, 1], 1.0)) == 1
    assert extreme_samples(SampleDomain(())).shape == (1, 0)
    stereo = extreme_samples(SampleDomain(("view_u",), (-1.0,), (1.0,)))
    np.testing.assert_array_equal(stereo[:, 0], [0.0, -1.0, 1.0])


def test_a_widened_image_is_aberrated_as_its_frame():
    w, h, g = 48, 30, 6
    rng = np.random.default_rng(2)
    screen = np.concatenate([rng.uniform(0, [w, h], (40, 2)), np.ones((40, 1))], axis=1)
    shifted = screen + [g, g, 0.0]
    want = aberrate(screen, w, h, 0.8)
    got = aberrate(shifted, w + 2 * g, h + 2 * g, 0.8, frame=(w, h))
    np.testing.assert_allclose(got - [g, g, 0.0], want, atol=1e-10)
    # without the frame the wider half diagonal would give another (smaller) distortion
    assert np.abs(aberrate(shifted, w + 2 * g, h + 2 * g, 0.8) - got).max() > 1e-3


def test_crop_keeps_the_frame_and_refuses_an_image_without_one():
    img = np.arange(2 * 12 * 10 * 4, dtype=np.float32).reshape(2, 12, 10, 4)
    images = {"left": img[0], "right": img[1]}
    assert crop_guard_band(images, 0) is images
    out = crop_guard_band(images, 3)
    assert set(out) == {"left", "right"} and out["left"].shape == (6, 4, 4)
    np.testing.assert_array_equal(out["right"], img[1, 3:9, 3:7])
    with pytest.raises(MinwarpError, match="guard band"):
        crop_guard_band(images, 5)  # 10 - 2 * 5 = 0 columns left
    with pytest.raises(MinwarpError, match=">= 0"):
        crop_guard_band(images, -1)


def test_the_guard_band_travels_with_the_ldi_file_and_a_bad_one_is_refused(tmp_path):
    from tests.flowschema.test_usd_io import make_ldi

    ldi = make_ldi()
    assert ldi.guard_band == 0 and ldi.frame_size == (ldi.width, ldi.height)
    ldi.extra["guard_band"] = 3
    back = type(ldi).read_exr(ldi.write_exr(tmp_path / "g.exr"))
    assert back.guard_band == 3 and back.frame_size == (ldi.width - 6, ldi.height - 6)
    for bad in (-1, 2.5, "3", True, 6):  # 6: a 12-pixel-high LDI has no frame inside a 6 px band
        ldi.extra["guard_band"] = bad
        with pytest.raises(MinwarpError, match="guard_band"):
            type(ldi).read_exr(ldi.write_exr(tmp_path / "bad.exr"))
