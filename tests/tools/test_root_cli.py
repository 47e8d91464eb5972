"""``--root BEAUTY.exr`` end to end on the commands, with minwarp's own reference as the other renderer.

The beauty is ``minwarp reference --fstop 0`` of the garden (16 anti-aliased samples per pixel:
fractional coverage at silhouettes, as another renderer's) with the LDI's front depth written as
``Z``. Bad roots give one line naming the file, exit 2 and no output (neither the image nor the
plan beside it). The Mitsuba run (its ``path`` beauty and ``aov`` depth against its thin-lens
image, :mod:`tools.root_check`) is slow.
"""

from __future__ import annotations

import numpy as np
import pytest

import examples
from flowschema.images import read_rgba
from flowschema.ldi import Ldi
from tools.cli import main
from tools.demo import image_error
from tools.root_check import write_beauty

RES = (40, 40)
SHOT = ["--res", f"{RES[0]}x{RES[1]}"]
TINT = np.array([1.0, 0.6, 0.3], np.float32)


@pytest.fixture(scope="module")
def garden(tmp_path_factory):
    root = tmp_path_factory.mktemp("garden_root")
    scene = examples.SHOTS["garden"].author(root / "garden.usda")
    assert main(["reference", str(scene), *SHOT, "--fstop", "0", "--spp", "16", "-o", str(root / "pin.exr")]) == 0
    assert main(["ldi", str(scene), *SHOT, "-o", str(root / "ldi.exr")]) == 0
    rgba, depth = read_rgba(root / "pin.exr"), Ldi.read_exr(root / "ldi.exr").depth[0]
    write_beauty(root / "beauty.exr", rgba, depth, "Z")
    tinted = rgba.copy()
    tinted[..., :3] *= TINT
    write_beauty(root / "tinted.exr", tinted, depth, "Z")
    return {"scene": str(scene), "dir": root, "rgba": rgba, "depth": depth}


def test_ldi_takes_the_beauty_on_the_front_layer_and_shades_the_rest(garden, tmp_path, capsys):
    out, plain_out = tmp_path / "ldi.exr", tmp_path / "plain.exr"
    common = ["ldi", garden["scene"], *SHOT, "--shading", "albedo"]  # albedo: no dome noise to compare
    assert main([*common, "--root", str(garden["dir"] / "tinted.exr"), "-o", str(out)]) == 0
    said = capsys.readouterr().err
    assert main([*common, "-o", str(plain_out)]) == 0
    ldi, plain = Ldi.read_exr(out), Ldi.read_exr(plain_out)
    assert ldi.extra["root"]["matched"] >= 0.9 * RES[0] * RES[1], ldi.extra["root"]
    assert f"root tinted.exr: {ldi.extra['root']['matched']} front texels take its colour" in said
    rgba = garden["rgba"]
    ok = (rgba[..., 3] > 0) & np.isfinite(ldi.depth[0])
    np.testing.assert_allclose(ldi.color[0][ok], (rgba[..., :3] * TINT / rgba[..., 3:])[ok], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(ldi.color[1:], plain.color[1:])  # back layers: --shading, as without a root
    np.testing.assert_array_equal(ldi.object_id, plain.object_id)
    np.testing.assert_array_equal(ldi.depth, plain.depth)


def test_an_antialiased_root_beats_the_one_ray_ldi_against_the_ground_truth(garden, tmp_path):
    common = ["render", garden["scene"], *SHOT, "--backend", "cpu"]
    own, root, tinted, ref = (tmp_path / f"{n}.exr" for n in ("own", "root", "tinted", "ref"))
    assert main(["reference", garden["scene"], *SHOT, "--spp", "128", "-o", str(ref)]) == 0
    assert main([*common, "-o", str(own)]) == 0
    assert main([*common, "--root", str(garden["dir"] / "beauty.exr"), "-o", str(root)]) == 0
    assert main([*common, "--root", str(garden["dir"] / "tinted.exr"), "-o", str(tinted)]) == 0
    # measured (SSIM, PSNR dB) against the 256-spp reference: own LDI (.875, 23.2), with the
    # 16-spp pinhole beauty as its root (.978, 32.1): the beauty is anti-aliased, the LDI one ray a pixel
    (s_own, p_own), (s_root, p_root) = image_error(own, ref), image_error(root, ref)
    assert s_root > 0.95 and s_root > s_own + 0.05 and p_root > p_own + 5.0, (s_own, p_own, s_root, p_root)
    a, b = read_rgba(root)[..., :3].reshape(-1, 3).mean(0), read_rgba(tinted)[..., :3].reshape(-1, 3).mean(0)
    ratio = b / a  # the tint reaches the output, diluted only by the back layers and the guard band
    assert ratio[0] == pytest.approx(1.0, abs=0.02) and ratio[1] < 0.7 and ratio[2] < 0.42, ratio


def test_flow_and_bake_keep_the_roots_record_in_the_plan(garden, tmp_path):
    from flowschema import usd_io

    beauty = str(garden["dir"] / "beauty.exr")
    assert main(["flow", garden["scene"], *SHOT, "--root", beauty, "-o", str(tmp_path / "flow.usdc")]) == 0
    assert main(["bake", garden["scene"], *SHOT, "--root", beauty, "-o", str(tmp_path / "plan.usdc")]) == 0
    for name in ("flow.usdc", "plan.usdc"):
        ldi = usd_io.read_flow(tmp_path / name)[0]
        assert ldi.extra["root"]["path"] == beauty and ldi.extra["root"]["matched"] >= 0.9 * RES[0] * RES[1], name


def _fails(argv, tmp_path, capsys, match):
    out = tmp_path / ("out.usdc" if argv[0] == "bake" else "out.exr")
    assert main([*argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 1 and match in err[-1] and err[-1].startswith("minwarp: --root "), err
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("out")) == []  # nothing written
    return err[-1]


def test_bad_roots_give_one_line_and_no_output(garden, tmp_path, capsys):
    scene, d = garden["scene"], garden["dir"]
    rgba, depth = garden["rgba"], garden["depth"]
    for verb in ("render", "bake", "ldi"):
        _fails([verb, scene, "--res", "32x32", "--root", str(d / "beauty.exr")], tmp_path, capsys,
               "a 40x40 image: expected the 32x32 frame (--res)")
    write_beauty(tmp_path / "nodepth.exr", rgba, depth, "velocity")
    _fails(["render", scene, *SHOT, "--root", str(tmp_path / "nodepth.exr")], tmp_path, capsys, "no depth channel")
    write_beauty(tmp_path / "deeper.exr", rgba, depth * 1.2, "Z")  # another camera distance
    _fails(["render", scene, *SHOT, "--root", str(tmp_path / "deeper.exr")], tmp_path, capsys, "matches the stage")
    write_beauty(tmp_path / "ray.exr", rgba, depth, "depth")  # view depth mislabelled as a ray distance
    line = _fails(["bake", scene, *SHOT, "--root", str(tmp_path / "ray.exr")], tmp_path, capsys, "matches the stage")
    assert "depth read as distance along the ray" in line
    _fails(["render", scene, *SHOT, "--root", str(tmp_path / "missing.exr")], tmp_path, capsys, "no such file")
    _fails(["render", scene, *SHOT, "--ldi-spp", "4", "--root", str(d / "beauty.exr")], tmp_path, capsys,
           "needs --ldi-spp 1")


def test_a_root_with_a_frame_token_is_the_frames_own_beauty():
    from argparse import Namespace
    from pathlib import Path

    from tools.farm.run import frame_args

    def root_of(root):
        return frame_args(Namespace(verb="render", frame=None, output=Path("o.####.exr"), root=root), 12).root

    assert root_of(Path("beauty.####.exr")) == Path("beauty.0012.exr")
    assert root_of(Path("beauty.exr")) == Path("beauty.exr")
    assert root_of(None) is None


@pytest.mark.slow
def test_a_mitsuba_root_warped_to_depth_of_field_matches_mitsubas_thin_lens(tmp_path):
    """Mitsuba's ``path`` beauty (direct light) and ``aov`` depth at pinhole, with overscan, through
    ``minwarp render --root``, against Mitsuba's thin-lens render of the garden (one global gain)."""
    pytest.importorskip("mitsuba")
    from tools.root_check import run_check

    row = run_check("garden", tmp_path, (128, 128), "lit", root_spp=1024, spp=4096, overscan=32)
    # measured (SSIM, PSNR dB; 2 cores, ~4 min): external root (.976, 34.4), minwarp's own root (.966,
    # 32.2); with 256 / 1024 spp at 192² both score ~.954: Mitsuba's noise, not the warp, sets that floor
    assert row["root_ssim"] >= 0.97, row
    assert row["root_psnr"] > row["own_psnr"], row
    assert abs(row["root_gain"] - 1.0) < 0.05, row  # the same lights: no gain needed
