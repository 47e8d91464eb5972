"""``make demo`` (tools/demo.py): every pass renders, references and scores each shot."""

from __future__ import annotations

import json

from tools import demo


def test_demo_passes_write_the_table_and_images(tmp_path, capsys):
    assert demo.main(["--shots", "vehicle", "--passes", "albedo:24x24,lit:16x16", "--spp", "4",
                      "--backend", "cpu", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "demo.json").read_text())
    assert [(r["shading"], r["res"]) for r in rows] == [("albedo", "24x24"), ("lit", "16x16")]
    for r in rows:
        assert 0.0 < r["ssim"] <= 1.0 and r["render_s"] > 0
        assert (tmp_path / f"{r['shading']}_{r['res']}" / "vehicle" / "render.exr").exists()
        # the competitor: the fewest spp of an independent seed that reach minwarp's SSIM, or the most tried
        assert r["raytrace_spp"] in (1, 2) and 0.0 < r["raytrace_ssim"] <= 1.0 and r["raytrace_s"] > 0
        assert r["raytrace_reached"] == (r["raytrace_ssim"] >= r["ssim"])
        assert r["raytrace_reached"] or r["raytrace_spp"] == 2
        assert r["speedup"] == r["raytrace_s"] / r["render_s"]
    out = capsys.readouterr().out
    assert "minwarp demo, 24x24, shading albedo" in out and "| vehicle | shadows |" in out
    assert "ray tracing spp" in out and "speed-up" in out


def test_demo_rejects_bad_passes_and_shots(tmp_path, capsys):
    assert demo.main(["--passes", "shiny:8x8", "--out", str(tmp_path)]) == 2
    assert demo.main(["--shots", "nope", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--passes 'shiny:8x8'" in err and "unknown shot 'nope'" in err


def test_demo_gi_pass_shades_both_methods_with_global_illumination(tmp_path, capsys):
    from flowschema.images import read_rgba

    assert demo.main(["--shots", "garden", "--passes", "gi:16x16,lit:16x16", "--spp", "4", "--backend", "cpu",
                      "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "demo.json").read_text())
    assert [r["shading"] for r in rows] == ["gi", "lit"]
    assert rows[0]["speedup"] == rows[0]["raytrace_s"] / rows[0]["render_s"]
    gi, lit = (read_rgba(tmp_path / f"{s}_16x16" / "garden" / "reference.exr")[..., :3].mean() for s in ("gi", "lit"))
    assert gi > 1.05 * lit  # the ground truth of the gi pass has the indirect light
    assert "minwarp demo, 16x16, shading gi" in capsys.readouterr().out
