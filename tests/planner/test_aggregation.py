"""Aggregation matrices (paper §5.4): single / stereo / light field / temporal upsampling, combinations, errors."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from flowschema.domain import SampleDomain
from planner.aggregation import aggregate, aggregation_csr, aggregation_matrix, output_views, parse_outputs
from usd_plugin.errors import MinwarpError

# ----------------------------------------------------------------------------- helpers

LENS = np.array([(0.0, 0.0)] + [(0.5 * np.cos(a), 0.5 * np.sin(a)) for a in np.arange(4) * np.pi / 2]
                + [(np.cos(a), np.sin(a)) for a in np.arange(8) * np.pi / 4])


def grid_samples(domain: SampleDomain, **axes) -> np.ndarray:
    """Full product grid over the given per-dimension values (``lens`` = points of the disk for
    lens_u, lens_v); dimensions not given are 0. The root s = 0 (when on the grid) is row 0."""
    parts, cols = [], []
    names = list(domain.names)
    if "lens_u" in names:
        parts.append(axes.pop("lens", LENS))
        cols.append([names.index("lens_u"), names.index("lens_v")])
    for name, values in axes.items():
        parts.append(np.asarray(values, np.float64)[:, None])
        cols.append([names.index(name)])
    rows = []
    for combo in itertools.product(*[range(len(p)) for p in parts]):
        s = np.zeros(domain.n_d)
        for part, c, k in zip(parts, cols, combo):
            s[c] = part[k]
        rows.append(s)
    s = np.array(rows)
    root = np.flatnonzero(np.all(s == 0.0, axis=1))
    if root.size:
        s = np.concatenate([s[root[:1]], np.delete(s, root[0], axis=0)])
    return s


def dense(agg, n_s, n_o):
    indptr, indices, values = agg
    a = np.zeros((n_s, n_o) + values.shape[1:])
    for i in range(n_s):
        a[i, indices[indptr[i]:indptr[i + 1]]] = values[indptr[i]:indptr[i + 1]]
    return a


def build(text, domain, samples, **kw):
    outputs = parse_outputs(text, domain)
    agg = aggregation_matrix(samples, domain, outputs, **kw)
    check_csr(agg, samples.shape[0], len(outputs), rgb="wavelength" in domain.names)
    return outputs, dense(agg, samples.shape[0], len(outputs)), agg


def check_csr(agg, n_s, n_o, rgb):
    indptr, indices, values = agg
    assert indptr.shape == (n_s + 1,) and indptr[0] == 0 and indptr[-1] == indices.size
    assert np.all(np.diff(indptr) >= 0)
    assert np.all((indices >= 0) & (indices < n_o))
    assert values.dtype == np.float64
    assert values.shape == ((indices.size, 3) if rgb else (indices.size,))
    assert np.all(values >= 0.0) and np.all(np.isfinite(values))
    assert np.all(np.any(values.reshape(indices.size, -1) > 0, axis=1)), "stored entries carry weight"
    for i in range(n_s):  # sorted, unique outputs per row
        row = indices[indptr[i]:indptr[i + 1]]
        assert np.all(np.diff(row) > 0)
    a = dense(agg, n_s, n_o)
    np.testing.assert_allclose(a.sum(axis=0), np.ones((n_o, 3) if rgb else n_o), rtol=0, atol=1e-12)


def coordinate_image(samples, k):
    """(n_s, 1, 1, 3): each sample's image is its coordinate k (to read weighted means off A)."""
    return np.repeat(samples[:, k][:, None, None, None], 3, axis=-1)


# ----------------------------------------------------------------------------- single


def test_single_box_shutter_averages_all_samples_equally():
    d = SampleDomain(("time", "lens_u", "lens_v", "light_u", "light_v"))
    s = grid_samples(d, time=np.linspace(-1, 1, 5), light_u=[-0.5, 0.5], light_v=[-0.5, 0.5])
    outputs, a, _ = build("single", d, s)
    assert [(o.name, o.kind) for o in outputs] == [("beauty", "single")]
    assert a.shape == (s.shape[0], 1)
    np.testing.assert_allclose(a[:, 0], 1.0 / s.shape[0], rtol=1e-12)


def test_single_tent_shutter_weights_the_centre_most_and_the_ends_zero():
    d = SampleDomain(("time", "lens_u", "lens_v"))
    t = np.linspace(-1, 1, 9)
    s = grid_samples(d, time=t)
    _, a, agg = build("single", d, s, shutter="tent")
    w = a[:, 0]
    at_t = {tv: w[s[:, 0] == tv] for tv in t}
    for tv, ws in at_t.items():  # uniform over the lens at one time
        np.testing.assert_allclose(ws, ws[0], rtol=1e-12)
    per_t = np.array([at_t[tv][0] for tv in t])
    assert np.argmax(per_t) == 4 and per_t[4] > per_t[3] > per_t[2] > per_t[1] > 0
    assert per_t[0] == 0.0 and per_t[-1] == 0.0
    np.testing.assert_allclose(per_t / per_t[4], 1.0 - np.abs(t), atol=1e-12)
    indptr = agg[0]
    ends = np.flatnonzero(np.abs(s[:, 0]) == 1.0)
    assert np.all(indptr[ends + 1] == indptr[ends]), "shutter open / close samples have empty rows"


def test_single_lens_is_uniform_over_the_disk_only():
    d = SampleDomain(("lens_u", "lens_v"))
    s = np.array([[0.0, 0.0], [0.6, 0.6], [-0.7, 0.7], [0.9, 0.9], [1.0, 0.0]])  # (0.9, 0.9) is outside
    _, a, _ = build("single", d, s)
    np.testing.assert_allclose(a[:, 0], [0.25, 0.25, 0.25, 0.0, 0.25], rtol=1e-12)


def test_single_in_a_view_domain_uses_the_centre_view_only():
    d = SampleDomain(("time", "view_u", "view_v"))
    s = grid_samples(d, time=[-0.5, 0.0, 0.5], view_u=np.linspace(-1, 1, 5), view_v=np.linspace(-1, 1, 3))
    _, a, _ = build("single", d, s)
    used = a[:, 0] > 0
    assert np.all(s[used, 1] == 0.0) and np.all(s[used, 2] == 0.0)
    assert used.sum() == 3
    np.testing.assert_allclose(a[used, 0], 1 / 3, rtol=1e-12)


# ----------------------------------------------------------------------------- stereo


def test_stereo_left_uses_view_u_minus_one_and_right_plus_one():
    d = SampleDomain(("time", "view_u"))
    s = grid_samples(d, time=np.linspace(-1, 1, 5), view_u=np.linspace(-1, 1, 5))
    outputs, a, _ = build("stereo", d, s)
    assert [(o.name, o.kind, o.params["eye"]) for o in outputs] == [("left", "stereo", "left"), ("right", "stereo", "right")]
    for o, side in ((0, -1.0), (1, 1.0)):
        used = a[:, o] > 0
        assert np.all(s[used, 1] == side) and used.sum() == 5
        np.testing.assert_allclose(a[used, o], 0.2, rtol=1e-12)  # box shutter: equal over time


def test_stereo_with_depth_of_field_integrates_the_lens_within_each_eye():
    d = SampleDomain(("lens_u", "lens_v", "view_u"))
    s = grid_samples(d, view_u=np.linspace(-1, 1, 9))
    _, a, agg = build("stereo", d, s)
    n_lens = len(LENS)
    for o, side in ((0, -1.0), (1, 1.0)):
        used = a[:, o] > 0
        assert np.all(s[used, 2] == side) and used.sum() == n_lens
        np.testing.assert_allclose(a[used, o], 1.0 / n_lens, rtol=1e-12)
    # the aggregated view coordinate is exactly the eye's position; the lens is centred
    view = aggregate(agg, coordinate_image(s, 2), 2)[:, 0, 0, 0]
    lens = aggregate(agg, coordinate_image(s, 0), 2)[:, 0, 0, 0]
    np.testing.assert_allclose(view, [-1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(lens, [0.0, 0.0], atol=1e-12)


def test_stereo_on_a_fine_grid_uses_exactly_the_end_lines():
    # 11 lines: the neighbour of -1 sits one cell away and must get exactly 0, not rounding dust
    d = SampleDomain(("view_u",))
    s = np.linspace(-1, 1, 11)[:, None]
    _, a, agg = build("stereo", d, s)
    assert agg[1].size == 2
    np.testing.assert_array_equal(a[:, 0], np.eye(11)[0])
    np.testing.assert_array_equal(a[:, 1], np.eye(11)[10])


def test_stereo_on_cell_centred_lines_uses_the_nearest_line():
    # lines at ±0.25, ±0.75: the cell is 0.5 (not the 0.25 gap to the domain ends)
    d = SampleDomain(("view_u",))
    s = np.array([[-0.75], [-0.25], [0.25], [0.75]])
    _, a, _ = build("single,stereo", d, s)
    np.testing.assert_allclose(a[:, 0], [0, 0.5, 0.5, 0], atol=1e-15)
    np.testing.assert_allclose(a[:, 1], [1, 0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(a[:, 2], [0, 0, 0, 1], atol=1e-15)


def test_stereo_in_a_light_field_domain_takes_the_centre_row():
    d = SampleDomain(("view_u", "view_v"))
    s = grid_samples(d, view_u=np.linspace(-1, 1, 5), view_v=np.linspace(-1, 1, 5))
    _, a, _ = build("stereo", d, s)
    for o, side in ((0, -1.0), (1, 1.0)):
        used = np.flatnonzero(a[:, o] > 0)
        assert used.size == 1 and s[used[0], 0] == side and s[used[0], 1] == 0.0


def test_connection_samples_get_empty_rows_and_do_not_set_the_grid():
    d = SampleDomain(("view_u",))
    lines = np.array([0.0, -1.0, 1.0])
    s = np.concatenate([lines, [-0.5, 0.5]])[:, None]  # the two last ones are connection samples
    mask = np.array([True, True, True, False, False])
    outputs = parse_outputs("single,stereo", d)
    agg = aggregation_matrix(s, d, outputs, weight_mask=mask)
    check_csr(agg, 5, 3, rgb=False)
    indptr = agg[0]
    assert indptr[4] - indptr[3] == 0 and indptr[5] - indptr[4] == 0
    a = dense(agg, 5, 3)
    np.testing.assert_array_equal(a[:3], np.eye(3))
    # the grid cell comes from the weighted samples (1.0): an explicit cell of 2 widens the tent
    wide = dense(aggregation_matrix(s, d, outputs, weight_mask=mask, view_cell=2.0), 5, 3)
    np.testing.assert_allclose(wide[:3, 0], [0.5, 0.25, 0.25], rtol=1e-12)


# ----------------------------------------------------------------------------- light field


def test_lightfield_views_are_separable_tents_that_cover_every_sample():
    d = SampleDomain(("view_u", "view_v"))
    g = np.linspace(-1, 1, 9)
    s = grid_samples(d, view_u=g, view_v=g)
    outputs, a, _ = build("lightfield:3x3", d, s)
    assert [o.name for o in outputs] == [f"view_{i}_{j}" for i in range(3) for j in range(3)]
    assert all(o.kind == "lightfield" for o in outputs)
    pos = {o.name: (o.params["view_u"], o.params["view_v"]) for o in outputs}
    assert pos["view_0_0"] == (-1.0, -1.0) and pos["view_1_2"] == (0.0, 1.0) and pos["view_2_1"] == (1.0, 0.0)
    # weights ∝ the separable tent with half-width = the view spacing (1)
    for o, out in enumerate(outputs):
        u, v = pos[out.name]
        expect = np.clip(1 - np.abs(s[:, 0] - u), 0, None) * np.clip(1 - np.abs(s[:, 1] - v), 0, None)
        np.testing.assert_allclose(a[:, o], expect / expect.sum(), atol=1e-15)
    # no sample is lost; neighbours share samples, views two apart do not
    assert np.all(a.sum(axis=1) > 0)
    names = [o.name for o in outputs]
    share = lambda p, q: np.any((a[:, names.index(p)] > 0) & (a[:, names.index(q)] > 0))  # noqa: E731
    assert share("view_0_0", "view_1_0") and share("view_1_1", "view_2_2")
    assert not share("view_0_0", "view_2_0") and not share("view_0_1", "view_2_1")


def test_lightfield_view_weights_are_symmetric_around_the_view_position():
    d = SampleDomain(("view_u", "view_v"))
    g = np.linspace(-1, 1, 13)
    s = grid_samples(d, view_u=g, view_v=g)
    outputs, a, agg = build("lightfield:5x3", d, s)
    lookup = {(round(u, 9), round(v, 9)): i for i, (u, v) in enumerate(s)}
    for o, out in enumerate(outputs):
        u0, v0 = out.params["view_u"], out.params["view_v"]
        for i in np.flatnonzero(a[:, o] > 0):
            for mu, mv in ((2 * u0 - s[i, 0], s[i, 1]), (s[i, 0], 2 * v0 - s[i, 1]), (2 * u0 - s[i, 0], 2 * v0 - s[i, 1])):
                j = lookup.get((round(mu, 9), round(mv, 9)))
                if j is not None:  # the mirror image exists on the grid (not past an end view)
                    assert a[j, o] == pytest.approx(a[i, o], rel=1e-12)
    # interior views: the weighted mean view position is the view position itself
    mean_u = aggregate(agg, coordinate_image(s, 0), len(outputs))[:, 0, 0, 0]
    mean_v = aggregate(agg, coordinate_image(s, 1), len(outputs))[:, 0, 0, 0]
    for o, out in enumerate(outputs):
        if 0 < out.params["i"] < 4 and out.params["j"] == 1:
            assert mean_u[o] == pytest.approx(out.params["view_u"], abs=1e-12)
            assert mean_v[o] == pytest.approx(0.0, abs=1e-12)


def test_lightfield_finer_than_the_sample_grid_interpolates_neighbouring_lines():
    d = SampleDomain(("view_u",))
    s = np.array([[0.0], [-1.0], [1.0]])
    outputs, a, _ = build("lightfield:9x1", d, s)
    assert len(outputs) == 9 and all(np.count_nonzero(a[:, o]) >= 1 for o in range(9))
    o = [x.name for x in outputs].index("view_1_0")  # view_u = -0.75: 3/4 of -1, 1/4 of 0
    np.testing.assert_allclose(a[:, o], [0.25, 0.75, 0.0], rtol=1e-12)


def test_lightfield_with_time_multiplies_the_shutter_and_view_tents():
    d = SampleDomain(("time", "view_u", "view_v"))
    t = np.linspace(-1, 1, 5)
    g = np.linspace(-1, 1, 5)
    s = grid_samples(d, time=t, view_u=g, view_v=g)
    outputs, a, _ = build("lightfield:3x2", d, s, shutter="tent")
    assert len(outputs) == 6 and outputs[1].params["view_v"] == 1.0
    for o, out in enumerate(outputs):
        u, v = out.params["view_u"], out.params["view_v"]
        expect = ((1 - np.abs(s[:, 0])) * np.clip(1 - np.abs(s[:, 1] - u), 0, None)
                  * np.clip(1 - np.abs(s[:, 2] - v) / 2, 0, None))
        np.testing.assert_allclose(a[:, o], expect / expect.sum(), atol=1e-15)


def test_lightfield_rows_only_in_a_view_v_domain_use_the_centre_row():
    d = SampleDomain(("view_u", "view_v"))
    s = grid_samples(d, view_u=np.linspace(-1, 1, 5), view_v=np.linspace(-1, 1, 5))
    outputs, a, _ = build("lightfield:3x1", d, s)
    assert [o.name for o in outputs] == ["view_0_0", "view_1_0", "view_2_0"]
    assert np.all(s[np.any(a > 0, axis=1), 1] == 0.0)


# ----------------------------------------------------------------------------- temporal upsampling


def test_upsample_frames_are_ordered_tents_that_overlap_only_neighbours():
    d = SampleDomain(("time", "lens_u", "lens_v"))
    t = np.linspace(-1, 1, 17)
    s = grid_samples(d, time=t)
    outputs, a, agg = build("upsample:3", d, s)
    assert [(o.name, o.kind) for o in outputs] == [(f"frame_{j:04d}", "upsample") for j in range(3)]
    centres = [o.params["time"] for o in outputs]
    assert centres == pytest.approx([-0.5, 0.0, 0.5]) and outputs[0].params["time_halfwidth"] == pytest.approx(0.5)
    for o, c in enumerate(centres):
        expect = np.clip(1 - np.abs(s[:, 0] - c) / 0.5, 0, None)
        np.testing.assert_allclose(a[:, o], expect / expect.sum(), atol=1e-15)
        assert a[:, o].max() == pytest.approx(a[s[:, 0] == c, o].max())  # peak at the frame time
    sup = a > 0
    assert np.any(sup[:, 0] & sup[:, 1]) and np.any(sup[:, 1] & sup[:, 2])
    assert not np.any(sup[:, 0] & sup[:, 2])
    mean_t = aggregate(agg, coordinate_image(s, 0), 3)[:, 0, 0, 0]
    np.testing.assert_allclose(mean_t, centres, atol=1e-12)  # ordered in time
    assert np.all(np.diff(mean_t) > 0)
    # the key frames at shutter open / close belong to no in-between frame
    assert not np.any(sup[np.abs(s[:, 0]) == 1.0])


def test_upsample_one_frame_is_single_with_a_tent_shutter():
    d = SampleDomain(("time",))
    s = np.linspace(-1, 1, 11)[:, None]
    _, a1, _ = build("upsample:1", d, s)
    _, a2, _ = build("single", d, s, shutter="tent")
    np.testing.assert_allclose(a1, a2, atol=1e-15)


def test_stereo_upsample_combines_eyes_and_frames():
    d = SampleDomain(("time", "lens_u", "lens_v", "view_u"))
    s = grid_samples(d, time=np.linspace(-1, 1, 7), view_u=np.linspace(-1, 1, 3))
    outputs, a, _ = build("stereo,upsample:2", d, s)
    assert [o.name for o in outputs] == ["left_frame_0000", "left_frame_0001", "right_frame_0000", "right_frame_0001"]
    assert [o.kind for o in outputs] == ["stereo"] * 4
    for o, out in enumerate(outputs):
        used = a[:, o] > 0
        assert np.all(s[used, 3] == out.params["view_u"])
        assert np.all(np.abs(s[used, 0] - out.params["time"]) < out.params["time_halfwidth"])


def test_uncovered_frame_is_a_clear_error():
    d = SampleDomain(("time",))
    s = np.linspace(-1, -0.6, 5)[:, None]
    with pytest.raises(MinwarpError, match=r"--outputs.*frame_0001.*no sample weight"):
        aggregation_matrix(s, d, parse_outputs("upsample:3", d))


# ----------------------------------------------------------------------------- wavelength


def test_wavelength_gives_rgb_weights_per_channel():
    d = SampleDomain(("time", "wavelength"))
    w = np.linspace(-1, 1, 9)
    s = grid_samples(d, time=[-0.5, 0.5], wavelength=w)
    _, a, agg = build("single", d, s)
    assert agg[2].shape[1] == 3
    red, green, blue = a[:, 0, 0], a[:, 0, 1], a[:, 0, 2]
    # CIE 1931 in Rec.709 (planner.spectral): red at the long end, blue at the short end, green between
    long, short, mid = s[:, 1] >= 0.5, (s[:, 1] <= -0.5) & (s[:, 1] > -1), np.abs(s[:, 1]) <= 0.25
    assert np.all(red[long] > green[long]) and np.all(blue[long] == 0)
    assert np.all(blue[short] > red[short]) and np.all(blue[short] > green[short])
    assert np.all(green[mid] > 0) and green[mid].sum() > 0.5
    assert np.allclose(a[:, 0].sum(axis=0), 1.0)
    # green peaks near the centre wavelength (555 nm), red at 600-630 nm (w 0.25-0.5)
    assert abs(s[np.argmax(green), 1]) <= 0.25
    assert 0.25 <= s[np.argmax(red), 1] <= 0.5


def test_wavelength_with_stereo_keeps_the_eyes_apart():
    d = SampleDomain(("wavelength", "view_u"))
    s = grid_samples(d, wavelength=np.linspace(-1, 1, 5), view_u=[-1.0, 0.0, 1.0])
    _, a, _ = build("stereo", d, s)
    assert a.shape == (s.shape[0], 2, 3)
    assert np.all(s[np.any(a[:, 0] > 0, axis=1), 1] == -1.0)
    assert np.all(s[np.any(a[:, 1] > 0, axis=1), 1] == 1.0)


def test_wavelength_without_red_samples_is_a_clear_error():
    d = SampleDomain(("wavelength",))
    s = np.linspace(-0.5, 0, 5)[:, None]  # 475-550 nm: outside Rec.709, red clips to 0
    with pytest.raises(MinwarpError, match=r"red channel"):
        aggregation_matrix(s, d, parse_outputs("single", d))


# ----------------------------------------------------------------------------- white stays white


CASES = [
    ("single", ("time", "lens_u", "lens_v", "light_u", "light_v"), "box"),
    ("single", ("time", "lens_u", "lens_v", "wavelength"), "tent"),
    ("stereo", ("time", "lens_u", "lens_v", "view_u"), "tent"),
    ("stereo", ("wavelength", "view_u"), "box"),
    ("lightfield:3x3", ("view_u", "view_v"), "box"),
    ("lightfield:4x2", ("time", "view_u", "view_v"), "tent"),
    ("lightfield:3x2", ("wavelength", "view_u", "view_v"), "box"),
    ("upsample:4", ("time", "lens_u", "lens_v"), "box"),
    ("upsample:2", ("time", "wavelength"), "box"),
    ("single,stereo,upsample:2", ("time", "view_u"), "box"),
    ("lightfield:3x3,upsample:3", ("time", "lens_u", "lens_v", "view_u", "view_v"), "box"),
]


def _case_samples(domain):
    axes = {n: np.linspace(-1, 1, 5) for n in domain.names if not n.startswith("lens")}
    return grid_samples(domain, **axes)


@pytest.mark.parametrize("text,names,shutter", CASES)
def test_white_image_stays_white_for_every_kind(text, names, shutter):
    d = SampleDomain(names)
    s = _case_samples(d)
    outputs, _, agg = build(text, d, s, shutter=shutter)
    n_s, n_o = s.shape[0], len(outputs)
    white = np.ones((n_s, 2, 3, 3))
    out = aggregate(agg, white, n_o)
    assert out.shape == (n_o, 2, 3, 3)
    np.testing.assert_allclose(out, 1.0, rtol=0, atol=1e-12)
    # with disocclusions (undefined pixels) the renormalised outputs stay white where defined
    defined = np.random.default_rng(3).random((n_s, 2, 3)) < 0.7
    defined[0] = True
    out = aggregate(agg, white * 0.5, n_o, defined=defined)
    mats = aggregation_csr(agg, n_o)
    assert len(mats) == (3 if "wavelength" in names else 1)
    flat = out.reshape(n_o, -1, 3)
    for c in range(3):  # per channel: where some weighted sample is defined, 0.5; elsewhere 0
        used = (mats[c % len(mats)].T @ defined.reshape(n_s, -1).astype(float)) > 0
        assert used.any()
        np.testing.assert_allclose(flat[..., c][used], 0.5, atol=1e-12)
        assert np.all(flat[..., c][~used] == 0.0)


@pytest.mark.parametrize("text,names,shutter", CASES[:6])
def test_same_inputs_give_identical_matrices(text, names, shutter):
    d = SampleDomain(names)
    s = _case_samples(d)
    outputs = parse_outputs(text, d)
    a1 = aggregation_matrix(s, d, outputs, shutter=shutter)
    a2 = aggregation_matrix(s.copy(), d, parse_outputs(text, d), shutter=shutter)
    for x, y in zip(a1, a2):
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes()


# ----------------------------------------------------------------------------- parsing and errors


@pytest.mark.parametrize("text,names,match", [
    ("stereo", ("time", "lens_u", "lens_v"), r"--outputs stereo: 'stereo' needs the 'view_u'"),
    ("lightfield:3x3", ("view_u",), r"'lightfield:3x3' needs the 'view_v'"),
    ("lightfield:3x3", ("time",), r"'lightfield:3x3' needs the 'view_u'"),
    ("upsample:4", ("lens_u", "lens_v"), r"'upsample:4' needs the 'time'"),
    ("single,upsample:2", ("view_u",), r"needs the 'time'"),
    ("mono", ("time",), r"--outputs mono: cannot read 'mono'"),
    ("lightfield:3", ("view_u", "view_v"), r"cannot read"),
    ("lightfield:1x3", ("view_u", "view_v"), r"N >= 2"),
    ("upsample:0", ("time",), r"K >= 1"),
    ("upsample:2,upsample:3", ("time",), r"at most one upsample"),
    ("stereo,stereo", ("view_u",), r"given twice"),
    ("", ("time",), r"--outputs: empty"),
    ("single,", ("time",), r"cannot read"),
])
def test_impossible_outputs_are_clear_errors(text, names, match):
    with pytest.raises(MinwarpError, match=match):
        parse_outputs(text, SampleDomain(names))


def test_parse_outputs_accepts_what_the_domain_can_give():
    assert [o.name for o in parse_outputs("lightfield:3x1", SampleDomain(("view_u",)))] == ["view_0_0", "view_1_0", "view_2_0"]
    assert [o.name for o in parse_outputs(" Stereo , single ", SampleDomain(("view_u",)))] == ["left", "right", "beauty"]
    assert [o.name for o in parse_outputs("upsample:2", SampleDomain(("time",)))] == ["frame_0000", "frame_0001"]
    assert [o.name for o in parse_outputs("single", SampleDomain(()))] == ["beauty"]
    # a stereo pair on a wider baseline range sits at its ends
    left, right = parse_outputs("stereo", SampleDomain(("view_u",), lo=(-2.0,), hi=(2.0,)))
    assert (left.params["view_u"], right.params["view_u"]) == (-2.0, 2.0)


def test_output_views_for_the_domain_builder():
    assert output_views("single") == "none"
    assert output_views("upsample:3") == "none"
    assert output_views("stereo,upsample:2") == "stereo"
    assert output_views("lightfield:5x1") == "stereo"
    assert output_views("stereo,lightfield:3x3") == "lightfield"
    with pytest.raises(MinwarpError, match="--outputs"):
        output_views("holo")


def test_output_kind_missing_from_the_domain_is_rejected_by_the_matrix():
    outputs = parse_outputs("stereo", SampleDomain(("view_u",)))
    d = SampleDomain(("time",))
    with pytest.raises(MinwarpError, match="needs the 'view_u'"):
        aggregation_matrix(np.zeros((3, 1)), d, outputs)
