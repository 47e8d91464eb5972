"""``minwarp photo`` (issue 16): RGB-D photos and stereo images through the usual pipeline.

Inputs are the shared assets (TUM RGB-D, Middlebury 2014 Motorcycle), reduced 4x so the tests
stay fast; the reduced intrinsics follow (f / 4, principal point (c + 0.5) / 4 - 0.5)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from flowschema.images import read_rgba, srgb_decode
from tools import photo as ph
from tools.cli import main
from tools.quality import ssim_psnr
from usd_plugin.errors import MinwarpError

ASSETS = Path(__file__).resolve().parents[3] / "shared" / "assets" / "rgbd"
F = 4


def _read(path, fmt=oiio.UINT8):
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    img = np.asarray(inp.read_image(fmt)).reshape(spec.height, spec.width, -1)
    inp.close()
    return img


def _write_png(path, img):
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], img.shape[2], oiio.UINT8)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image(np.ascontiguousarray(img))
    out.close()


def _reduce(img):
    h, w = img.shape[0] // F * F, img.shape[1] // F * F
    return img[:h, :w].reshape(h // F, F, w // F, F, -1).mean(axis=(1, 3))


def _block_median(values):
    h, w = values.shape[0] // F * F, values.shape[1] // F * F
    b = values[:h, :w].reshape(h // F, F, w // F, F).transpose(0, 2, 1, 3).reshape(h // F, w // F, -1)
    ok = np.isfinite(b) & (b > 0)
    med = np.full(b.shape[:2], np.nan)
    for idx in zip(*np.nonzero(ok.sum(-1) > F * F // 2)):
        med[idx] = np.median(b[idx][ok[idx]])
    return med


@pytest.fixture(scope="module")
def tum(tmp_path_factory):
    d = tmp_path_factory.mktemp("tum")
    _write_png(d / "color.png", np.round(_reduce(_read(ASSETS / "tum" / "TUM_color.png").astype(float))).astype(np.uint8))
    depth = _read(ASSETS / "tum" / "TUM_depth.png", oiio.UINT16)[..., 0].astype(np.float64)
    depth[depth == 0] = np.nan
    np.save(d / "depth.npy", np.nan_to_num(_block_median(depth) / 5000.0))  # metres; 0 = invalid
    return d, (525.0 / F, 525.0 / F, (319.5 + 0.5) / F - 0.5, (239.5 + 0.5) / F - 0.5)


@pytest.fixture(scope="module")
def motorcycle(tmp_path_factory):
    d = tmp_path_factory.mktemp("moto")
    src = ASSETS / "middlebury2014_motorcycle_quarter"
    for eye in ("left", "right"):
        img = _read(src / f"motorcycle_{eye}.png")[..., :3].astype(float)
        _write_png(d / f"{eye}.png", np.round(_reduce(img)).astype(np.uint8))
    disp = np.load(src / "motorcycle_disp.npz")["arr_0"].astype(np.float64)
    np.save(d / "disp.npy", np.nan_to_num(_block_median(disp) / F))
    c = json.loads((src / "calib.json").read_text())
    calib = {"focal_px": c["focal_px"] / F, "cx": (c["cx"] + 0.5) / F - 0.5, "cy": (c["cy"] + 0.5) / F - 0.5,
             "doffs_px": c["doffs_px"] / F, "baseline_mm": c["baseline_mm"]}
    (d / "calib.json").write_text(json.dumps(calib))
    return d


def test_a_pinhole_render_is_the_photo(tum, tmp_path, capsys):
    folder, k = tum
    out = tmp_path / "p.exr"
    assert main(["photo", str(folder / "color.png"), "--depth", str(folder / "depth.npy"), "--depth-scale", "1",
                 "--intrinsics", ",".join(map(str, k)), "--backend", "cpu", "-q", "-o", str(out)]) == 0
    img = read_rgba(out)
    photo = srgb_decode(_read(folder / "color.png") / 255.0)
    depth = np.load(folder / "depth.npy")
    valid = depth > 0
    err = np.abs(img[..., :3][valid] - photo[valid])
    # every pixel with a depth as shot (tilted quads sample their texel slightly off-centre)
    assert np.percentile(err, 99) < 2e-3 and err.max() < 1e-2
    assert np.all(img[..., 3] == 1.0)  # holes (no depth) filled and opaque
    filled = _read(tmp_path / "p.filled.png")[..., 0] > 127
    assert abs(filled.mean() - (~valid).mean()) < 0.01


def test_depth_of_field_matches_ray_tracing_the_same_photo(tum, tmp_path):
    folder, k = tum
    usd = tmp_path / "usd"
    flags = ["--intrinsics", ",".join(map(str, k)), "--fstop", "1.0", "--focus-distance", "1.2"]
    assert main(["photo", str(folder / "color.png"), "--depth", str(folder / "depth.npy"), "--depth-scale", "1",
                 *flags, "--backend", "cpu", "-q", "--keep-usd", str(usd), "-o", str(tmp_path / "dof.exr")]) == 0
    w, h = 160, 120
    assert main(["reference", str(usd / "photo.usdc"), "--res", f"{w}x{h}", "--shading", "albedo", "--spp", "64", "-q",
                 "-o", str(tmp_path / "ref.exr")]) == 0
    dof, ref = read_rgba(tmp_path / "dof.exr"), read_rgba(tmp_path / "ref.exr")
    covered = ref[..., 3] > 0.99  # where the photo has surfaces (the reference does not in-paint)
    ssim, psnr = ssim_psnr(np.where(covered[..., None], dof, ref), ref)
    assert ssim > 0.95 and psnr > 30.0, (ssim, psnr)
    pinhole = srgb_decode(_read(folder / "color.png") / 255.0)
    assert ssim_psnr(pinhole, ref)[1] < psnr - 1.0  # and the blur is real: the sharp photo scores lower


def test_the_right_view_of_a_stereo_pair(motorcycle, tmp_path):
    """Synthesise the right camera from the left image and its disparity; compare with the real
    right image on the pixels a z-buffered forward splat of the left image reaches."""
    d = motorcycle
    assert main(["photo", str(d / "left.png"), "--disparity", str(d / "disp.npy"), "--outputs", "stereo",
                 "--backend", "cpu", "-q", "-o", str(tmp_path / "st.exr")]) == 0
    inp = oiio.ImageInput.open(str(tmp_path / "st.exr"))
    assert inp.seek_subimage(1, 0) and inp.spec().getattribute("view") == "right"
    right = np.asarray(inp.read_image(oiio.FLOAT)).reshape(inp.spec().height, inp.spec().width, -1)
    inp.seek_subimage(0, 0)
    left_out = np.asarray(inp.read_image(oiio.FLOAT)).reshape(right.shape)
    inp.close()
    left = srgb_decode(_read(d / "left.png") / 255.0)
    truth = srgb_decode(_read(d / "right.png") / 255.0)
    disp = np.load(d / "disp.npy")
    splat, covisible = _splat_right(left, disp)
    psnr = lambda a, b: -10 * np.log10(np.mean((a[covisible] - b[covisible]) ** 2))  # noqa: E731
    ours, plain, unwarped = psnr(np.clip(right[..., :3], 0, 1), truth), psnr(splat, truth), psnr(left, truth)
    print(f"right view: minwarp {ours:.2f} dB, plain splat {plain:.2f} dB, the left image itself {unwarped:.2f} dB "
          f"on {100 * covisible.mean():.0f} % co-visible pixels")
    # measured (185x125): minwarp 23.8, splat 27.3, left image 14.8 dB: the stereo output's root is
    # view 0, so the left image is resampled twice; `--view 1` (the test below) resamples it once
    assert ours > unwarped + 6.0 and ours > 22.0, (ours, plain, unwarped)
    assert (right[..., 3] >= 0.99).mean() >= 0.97
    valid = disp > 0
    l_psnr = -10 * np.log10(np.mean((np.clip(left_out[..., :3], 0, 1)[valid] - left[valid]) ** 2))
    assert l_psnr > 24.0, l_psnr  # the left eye is the left photo (resampled through view 0)


def _splat_right(left, disp):
    """A z-buffered forward splat of the left image by its disparity: (image, co-visible mask)."""
    h, w = disp.shape
    splat = np.zeros((h, w, 3))
    best = np.full((h, w), -np.inf)
    for y, x in zip(*np.nonzero(disp > 0)):
        xr = int(round(x - disp[y, x]))
        if 0 <= xr < w and disp[y, x] > best[y, xr]:
            best[y, xr], splat[y, xr] = disp[y, x], left[y, x]
    return splat, np.isfinite(best)


def test_view_1_of_a_stereo_photo_is_the_right_camera(motorcycle, tmp_path):
    """``--view 1``: the shot's camera is the pair's right camera, so the right view is one
    resampling of the left photo; on the co-visible pixels it beats the plain z-buffered splat."""
    d = motorcycle
    assert main(["photo", str(d / "left.png"), "--disparity", str(d / "disp.npy"), "--view", "1",
                 "--backend", "cpu", "-q", "-o", str(tmp_path / "r.exr")]) == 0
    right = _read(tmp_path / "r.exr", oiio.FLOAT)
    left = srgb_decode(_read(d / "left.png") / 255.0)
    truth = srgb_decode(_read(d / "right.png") / 255.0)
    splat, covisible = _splat_right(left, np.load(d / "disp.npy"))
    psnr = lambda a: -10 * np.log10(np.mean((a[covisible] - truth[covisible]) ** 2))  # noqa: E731
    ours, plain = psnr(np.clip(right[..., :3], 0, 1)), psnr(splat)
    print(f"--view 1: minwarp {ours:.2f} dB, plain splat {plain:.2f} dB on {100 * covisible.mean():.0f} % co-visible pixels")
    assert ours > plain, (ours, plain)
    assert (right[..., 3] >= 0.99).mean() >= 0.97
    assert main(["photo", str(d / "left.png"), "--disparity", str(d / "disp.npy"), "--view", "-1",
                 "--backend", "cpu", "-q", "-o", str(tmp_path / "l.exr")]) == 0
    back = np.clip(_read(tmp_path / "l.exr", oiio.FLOAT)[..., :3], 0, 1)
    valid = np.load(d / "disp.npy") > 0
    assert -10 * np.log10(np.mean((back[valid] - left[valid]) ** 2)) > 40.0  # view -1 is the photo itself


def test_bad_photo_input_is_one_line(tum, tmp_path, capsys):
    folder, k = tum
    color, depth = str(folder / "color.png"), str(folder / "depth.npy")
    for argv, needle in [
        ([color, "--depth", str(tmp_path / "none.npy")], "no such file"),
        ([color, "--depth", depth], "no intrinsics"),
        ([color, "--depth", depth, "--intrinsics", "100,150,80,60"], "square pixels"),
        ([color, "--depth", depth, "--intrinsics", "1,2"], "FX,FY,CX,CY"),
        ([color, "--depth", depth, "--intrinsics", ",".join(map(str, k)), "--view", "1"], "needs a baseline"),
        ([color, "--depth", depth, "--intrinsics", ",".join(map(str, k)), "--view", "1", "--baseline", "0.1",
          "--outputs", "stereo"], "single output"),
    ]:
        assert main(["photo", *argv, "-o", str(tmp_path / "x.exr")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert needle in err[-1], err
    np.save(tmp_path / "small.npy", np.ones((3, 3)))
    with pytest.raises(MinwarpError, match="the photo is 160x120"):
        ph.load_photo(folder / "color.png", depth=tmp_path / "small.npy", intrinsics=k)
    assert not list(tmp_path.glob("x*"))
