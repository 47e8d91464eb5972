"""Stereo, light-field and temporally upsampled outputs of the main job against their references.

Each output image of ``minwarp render --outputs ...`` is compared with ``minwarp reference`` at
the same view (``--view U[,V]``) or the same frame tent (``--frame-tent C,H``), and must score
clearly lower against the reference of a *different* view / frame: a swapped, mirrored or
unapplied view or time would fail. SSIM / PSNR as :func:`tools.demo.image_error` (sRGB, Wang
2004). The floors are the numbers measured at commit time (2-core CPU, ``--backend cpu``)
minus a margin; they guard against regressions, they are not the quality the method reaches at
production resolutions.
"""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest

import examples
from flowschema.images import read_rgba, write_exr
from planner.effects import Effects
from tools.cli import main
from tools.demo import image_error
from tools.reference import _shutter_times, _time_density

SPP = "32"


@pytest.fixture(scope="module")
def garden(tmp_path_factory):
    root = tmp_path_factory.mktemp("garden")
    return str(examples.SHOTS["garden"].author(root / "garden.usda"))  # depth of field, static


@pytest.fixture(scope="module")
def dummies(tmp_path_factory):
    root = tmp_path_factory.mktemp("dummies")
    return str(examples.SHOTS["dancing_dummies"].author(root / "dancing_dummies.usda"))  # motion blur


def _reference(scene, out, shot, *flags):
    assert main(["reference", scene, *shot, "--spp", SPP, *flags, "-o", str(out)]) == 0
    return out


def _split_views(path, tmp_path) -> dict:
    """The views of a multi-view EXR (one part per view, OpenImageIO subimages) as single EXRs."""
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    views = {}
    try:
        k = 0
        while inp.seek_subimage(k, 0):
            name = inp.spec().getattribute("view")
            views[name] = write_exr(tmp_path / f"view_{name}.exr", inp.read_image(oiio.FLOAT))
            k += 1
    finally:
        inp.close()
    return views


def _scores(test, refs: dict) -> dict:
    return {key: image_error(test, ref) for key, ref in refs.items()}


def test_stereo_eyes_match_the_reference_at_their_view(garden, tmp_path):
    shot = ["--res", "48x48"]
    assert main(["render", garden, *shot, "--outputs", "stereo", "--backend", "cpu", "-o", str(tmp_path / "s.exr")]) == 0
    eyes = _split_views(tmp_path / "s.exr", tmp_path)
    assert list(eyes) == ["left", "right"]
    refs = {u: _reference(garden, tmp_path / f"ref{u}.exr", shot, f"--view={u}") for u in (-1, 0, 1)}
    left, right = _scores(eyes["left"], refs), _scores(eyes["right"], refs)
    # measured (SSIM, PSNR dB) at 48², lit, 32 spp: left vs views -1/0/1: (.894, 24.8) (.880, 23.8) (.742, 20.7);
    # right: (.701, 20.9) (.858, 24.0) (.919, 25.8)
    for own, other, scores in ((-1, 1, left), (1, -1, right)):
        ssim, psnr = scores[own]
        assert ssim > 0.85 and psnr > 22.0, scores
        assert scores[other][0] < ssim - 0.08 and scores[other][1] < psnr - 2.0, scores  # the other eye
        assert scores[0][0] < ssim, scores  # the centre view is worse too
    # the reference's views really differ (a --view that did nothing would make all three equal)
    assert image_error(refs[-1], refs[1])[0] < 0.9  # measured .746


def test_light_field_views_match_the_reference_at_their_grid_position(garden, tmp_path):
    shot = ["--res", "48x48"]
    n = m = 2
    assert main(["render", garden, *shot, "--outputs", f"lightfield:{n}x{m}", "--backend", "cpu",
                 "-o", str(tmp_path / "lf.exr")]) == 0
    grid = [(i, j) for j in range(m) for i in range(n)]
    refs = {
        (i, j): _reference(garden, tmp_path / f"ref_{i}_{j}.exr", shot,
                           f"--view={-1 + 2 * i / (n - 1)},{-1 + 2 * j / (m - 1)}")
        for i, j in grid
    }
    # measured SSIM at 48², lit, 32 spp (rows: output view, columns: reference view (0,0) (1,0) (0,1) (1,1)):
    #   (0,0): .897 .757 .855 .703   (1,0): .733 .913 .701 .857
    #   (0,1): .839 .710 .903 .744   (1,1): .729 .852 .784 .893
    # own-view PSNR 24.6-25.6 dB; the nearest wrong view (the vertical neighbour) is 1.2-2.4 dB lower
    for ij in grid:
        path = tmp_path / f"lf.view_{ij[0]}_{ij[1]}.exr"
        scores = _scores(path, refs)
        ssim, psnr = scores[ij]
        assert ssim > 0.85 and psnr > 23.0, (ij, scores)
        for other, (s_other, p_other) in scores.items():
            if other != ij:  # a swapped / mirrored u or v, or a transposed grid, scores lower
                assert s_other < ssim - 0.02 and p_other < psnr - 0.5, (ij, other, scores)


def test_upsampled_frames_match_the_reference_at_their_frame_tent(dummies, tmp_path):
    shot = ["--res", "64x64", "--shading", "albedo"]
    k = 3
    assert main(["render", dummies, *shot, "--outputs", f"upsample:{k}", "--backend", "cpu",
                 "-o", str(tmp_path / "up.exr")]) == 0
    frames = sorted(tmp_path.glob("up.*_?.exr"))  # sub-frame j of shot frame F is up.F_<j + 1>.exr
    assert [f.name.rsplit("_", 1)[1] for f in frames] == [f"{j + 1}.exr" for j in range(k)]
    refs = {
        j: _reference(dummies, tmp_path / f"ref{j}.exr", shot, f"--frame-tent={-1 + 2 * (j + 1) / (k + 1)},{2 / (k + 1)}")
        for j in range(k)
    }
    # measured SSIM at 64², albedo, 32 spp (rows: frame, columns: reference of frame 0 1 2):
    #   frame 0: .903 .895 .869   frame 1: .891 .910 .891   frame 2: .866 .895 .904
    # own-frame PSNR 21.5-21.8 dB; frame 0 vs frame 2's reference 19.5 dB, frame 2 vs frame 0's 19.7 dB
    scores = [_scores(f, refs) for f in frames]
    for j in range(k):
        ssim, psnr = scores[j][j]
        assert ssim > 0.86 and psnr > 20.5, (j, scores[j])
    for j, other in ((0, k - 1), (k - 1, 0)):  # reversed or unapplied time would fail
        assert scores[j][other][0] < scores[j][j][0] - 0.015, (j, scores[j])
        assert scores[j][other][1] < scores[j][j][1] - 1.0, (j, scores[j])
    assert image_error(refs[0], refs[k - 1])[0] < 0.97  # the frames' references differ (measured .931)


def test_reference_output_options_default_to_the_plain_reference(garden, tmp_path):
    shot = ["--res", "16x16", "--spp", "4"]
    assert main(["reference", garden, *shot, "-o", str(tmp_path / "a.exr")]) == 0
    assert main(["reference", garden, *shot, "--view", "0", "--time-window=-1,1", "--shutter", "box",
                 "-o", str(tmp_path / "b.exr")]) == 0
    assert main(["reference", garden, *shot, "--view=0.5,-0.25", "--baseline", "3", "-o", str(tmp_path / "c.exr")]) == 0
    a, b, c = (read_rgba(tmp_path / f"{x}.exr") for x in "abc")
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-2


def test_frame_tent_times_follow_the_clipped_tent():
    mb = Effects(False, True, False, (11.75, 12.25))
    rng = np.random.default_rng(0)
    # the plain box shutter keeps its stratified times
    box = _shutter_times(mb, 64, 64, np.random.default_rng(1))
    assert box.size == 64 and np.all(np.diff(box) > 0) and 11.75 <= box.min() and box.max() <= 12.25
    n = 4096
    # upsample:3 frame 0: tent at -0.5, half-width 0.5 → time codes 11.75 .. 12.0, peak at 11.875
    s = _shutter_times(mb, n, n, rng, _time_density((-1, 1), ("tent", -0.5, 0.5)))
    assert 11.75 <= s.min() and s.max() <= 12.0
    assert abs(s.mean() - 11.875) < 1e-3
    hist = np.histogram(s, bins=4, range=(11.75, 12.0))[0] / n  # tent mass per quarter: 1/8 3/8 3/8 1/8
    np.testing.assert_allclose(hist, [0.125, 0.375, 0.375, 0.125], atol=2e-3)
    # a tent clipped at shutter open is renormalised: half a tent on [-1, -0.5], mean -1 + 0.5 / 3
    s = _shutter_times(mb, n, n, rng, _time_density((-1, 1), ("tent", -1.0, 0.5)))
    mean = 12.0 + 0.25 * (-1 + 0.5 / 3)
    assert 11.75 <= s.min() and s.max() <= 11.875 and abs(s.mean() - mean) < 1e-3
    # --shutter tent over a window: a tent centred in it
    s = _shutter_times(mb, n, n, rng, _time_density((0, 1), "tent"))
    assert 12.0 <= s.min() and s.max() <= 12.25 and abs(s.mean() - 12.125) < 1e-3
    # without motion blur the one time is the tent centre
    still = Effects(False, False, False, (11.75, 12.25))
    assert _shutter_times(still, 8, 8, rng, _time_density((-1, 1), ("tent", 0.5, 0.5))).tolist() == [12.125]


@pytest.mark.parametrize("flags, needle", [
    (["--view", "1.5"], "--view"),
    (["--view=-1,2"], "--view"),
    (["--view", "a"], "--view"),
    (["--time-window=0.5,0.5"], "--time-window"),
    (["--time-window=-2,1"], "--time-window"),
    (["--frame-tent=0,0"], "--frame-tent"),
    (["--frame-tent=0,-1"], "--frame-tent"),
    (["--frame-tent=0.5,0.25", "--time-window=-1,0"], "--frame-tent"),
    (["--frame-tent=0,1", "--shutter", "box"], "--frame-tent"),
    (["--view", "1", "--baseline", "nan"], "--baseline"),
    (["--baseline", "inf"], "--baseline"),
    (["--baseline", "0"], "--baseline"),
])
def test_bad_view_and_time_flags_give_one_line_and_no_output(garden, tmp_path, capsys, flags, needle):
    out = tmp_path / "o.exr"
    assert main(["reference", garden, "--res", "8x8", "--spp", "1", *flags, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("minwarp: ") and needle in err[0], err
    assert not out.exists()
