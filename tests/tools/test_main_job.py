"""``minwarp bake`` / ``replay`` / ``render``: the main job end to end on an example shot."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import examples
from flowschema.images import read_rgba
from tools.cli import main
from tools.demo import image_error

RES = "48x48"


@pytest.fixture(scope="module")
def dummies(tmp_path_factory):
    root = tmp_path_factory.mktemp("job")
    return examples.SHOTS["dancing_dummies"].author(root / "dd" / "dancing_dummies.usda")


def test_render_matches_the_reference_and_bake_replay_is_the_same_job(dummies, tmp_path, capsys):
    shot = ["--res", RES, "--shading", "albedo"]
    assert main(["render", str(dummies), *shot, "--backend", "cpu", "-o", str(tmp_path / "r.exr")]) == 0
    assert main(["reference", str(dummies), *shot, "--spp", "32", "-o", str(tmp_path / "ref.exr")]) == 0
    ssim, psnr = image_error(tmp_path / "r.exr", tmp_path / "ref.exr")
    # the unwarped root image is the bar the warp must clear (motion blur is visible at 48²)
    assert main(["reference", str(dummies), *shot, "--spp", "1", "--effects", "none", "-o", str(tmp_path / "root.exr")]) == 0
    ssim_root, _ = image_error(tmp_path / "root.exr", tmp_path / "ref.exr")
    assert ssim > ssim_root, (ssim, ssim_root)
    assert ssim > 0.85 and psnr > 20.0, (ssim, psnr)  # measured 0.879 / 21.4 dB at 48² (regression guard)
    assert (tmp_path / "r.png").is_file() and (tmp_path / "r.plan.usdc").is_file()
    # bake + replay through the two commands gives the same pixels as render
    assert main(["bake", str(dummies), *shot, "-o", str(tmp_path / "p.usdc")]) == 0
    assert main(["replay", str(tmp_path / "p.usdc"), "--backend", "cpu", "-o", str(tmp_path / "b.exr")]) == 0
    np.testing.assert_array_equal(read_rgba(tmp_path / "b.exr"), read_rgba(tmp_path / "r.exr"))
    out = capsys.readouterr().out
    assert "bake:" in out and "replay:" in out and "ms/sample" in out


def test_progressive_preview_is_a_valid_image(dummies, tmp_path):
    shot = ["--res", RES, "--shading", "albedo"]
    assert main(["bake", str(dummies), *shot, "-o", str(tmp_path / "p.usdc")]) == 0
    assert main(["replay", str(tmp_path / "p.usdc"), "--backend", "cpu", "--progressive", "0.3",
                 "-o", str(tmp_path / "pre.exr")]) == 0
    assert main(["replay", str(tmp_path / "p.usdc"), "--backend", "cpu", "-o", str(tmp_path / "full.exr")]) == 0
    pre, full = read_rgba(tmp_path / "pre.exr"), read_rgba(tmp_path / "full.exr")
    assert np.all(np.isfinite(pre)) and pre[..., 3].mean() > 0.5 * full[..., 3].mean()
    assert np.abs(pre - full).mean() < 0.05


def test_bad_plan_files_give_one_line_and_no_output(dummies, tmp_path, capsys):
    shot = ["--res", "24x24", "--shading", "albedo"]
    assert main(["bake", str(dummies), *shot, "-o", str(tmp_path / "p.usdc")]) == 0
    capsys.readouterr()
    corrupt = tmp_path / "corrupt.usdc"
    corrupt.write_bytes(b"not a usd file")
    for plan in (corrupt, tmp_path / "missing.usdc"):
        assert main(["replay", str(plan), "--backend", "cpu", "-o", str(tmp_path / "o.exr")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("minwarp: ") and plan.name in err[0]
    # a missing side-car
    copy = tmp_path / "copy"
    copy.mkdir()
    shutil.copy(tmp_path / "p.usdc", copy / "p.usdc")
    assert main(["replay", str(copy / "p.usdc"), "--backend", "cpu", "-o", str(tmp_path / "o.exr")]) == 2
    err = capsys.readouterr().err
    assert "side-car './p.ldi.exr' not found" in err, err
    assert not (tmp_path / "o.exr").exists()


def test_no_egl_is_one_line_for_gl_and_falls_back_to_cpu_for_auto(dummies, tmp_path):
    """No EGL vendor (libglvnd finds none): --backend gl fails clearly, auto replays on the CPU."""
    import os
    import subprocess
    import sys

    plan = tmp_path / "p.usdc"
    assert main(["bake", str(dummies), "--res", "16x16", "--shading", "albedo", "-o", str(plan)]) == 0
    env = dict(os.environ, __EGL_VENDOR_LIBRARY_FILENAMES=str(tmp_path / "no-such-vendor.json"))
    run = lambda backend, out: subprocess.run(  # noqa: E731
        [sys.executable, "-m", "tools.cli", "replay", str(plan), "--backend", backend, "-o", str(out)],
        capture_output=True, text=True, env=env, timeout=300,
    )
    gl = run("gl", tmp_path / "gl.exr")
    assert gl.returncode == 2, gl.stderr
    lines = gl.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("minwarp: no EGL / OpenGL 4.3 context available")
    assert not (tmp_path / "gl.exr").exists()
    auto = run("auto", tmp_path / "auto.exr")
    assert auto.returncode == 0, auto.stderr
    assert "replay: cpu" in auto.stdout and (tmp_path / "auto.exr").is_file()
