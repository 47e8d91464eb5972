"""The replay's read of a plan (issue 10 item 3): the LDI channels no executor reads (positions,
normals, triangle ids, barycentrics) are not kept, yet the content id still covers them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from flowschema import exr_io, usd_io
from flowschema.domain import SampleDomain
from flowschema.ldi import UNREAD_FIELDS
from tests.flowschema.test_plan_io import _flow, _ldi, _plan
from tools.bench.scale import ldi_bytes
from usd_plugin.errors import MinwarpError


def _written(tmp_path):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    rng = np.random.default_rng(5)
    ldi = _ldi()
    ldi = dataclasses.replace(ldi, position=rng.random(ldi.position.shape, np.float32),
                              normal=rng.random(ldi.normal.shape, np.float32),
                              bary=rng.random(ldi.bary.shape, np.float32),
                              prim_id=rng.integers(0, 50, ldi.prim_id.shape).astype(np.int32))
    domain = SampleDomain(("lens_u", "lens_v"))
    return usd_io.write_plan(tmp_path / "plan.usdc", ldi, _flow(domain), _plan(domain), scene), ldi


def test_the_replay_read_keeps_only_the_channels_the_executors_read(tmp_path):
    path, ldi = _written(tmp_path)
    full = usd_io.read_plan(path)[0]
    lean = usd_io.read_plan(path, ldi_fields="replay")[0]
    assert set(UNREAD_FIELDS) == {"position", "normal", "prim_id", "bary"}
    for name in ("color", "depth", "albedo", "object_id", "irradiance", "visibility"):
        np.testing.assert_array_equal(getattr(lean, name), getattr(full, name), err_msg=name)
    np.testing.assert_array_equal(full.position, ldi.position)
    for name in UNREAD_FIELDS:
        arr = getattr(lean, name)
        assert arr.shape == getattr(full, name).shape and arr.dtype == getattr(full, name).dtype
        assert 0 in arr.strides and not arr.flags.writeable and not arr.any()  # zeros, no memory
    n = ldi.depth.size  # layer-pixels
    assert ldi_bytes(full) - ldi_bytes(lean) == 36 * n  # P, N (float32 x 3 each), primId (int32), bary (float32 x 2)
    with pytest.raises(ValueError, match="ldi_fields"):
        usd_io.read_plan(path, ldi_fields="some")


def test_a_changed_pixel_of_an_unread_channel_still_fails_the_content_id(tmp_path):
    path, _ = _written(tmp_path)
    side_car = path.parent / "plan.ldi.exr"
    parts, meta = exr_io.read_parts(side_car)
    parts[0][1]["N.Y"][3, 4] += 0.5  # a plausible value in a channel the replay drops
    exr_io.write_parts(side_car, parts, meta)
    with pytest.raises(MinwarpError, match="content id"):
        usd_io.read_plan(path, ldi_fields="replay")
