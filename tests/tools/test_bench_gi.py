"""tools.bench.gi: Table 3 with ``--shading gi`` — its rows, crossover, light-field line and tables."""

from __future__ import annotations

import math

import pytest

import examples
from planner.gi import GiSettings
from tools.bench import gi
from tools.bench.suite import SSIM_MATCH


def _section(tmp_path, lightfield):
    path = examples.SHOTS["vehicle"].author(tmp_path / "vehicle.usda")
    return gi.run([("vehicle", path, (16, 16))], 4, GiSettings(1, 2), lightfield_scene=lightfield,
                  log=lambda m: None, max_spp=4)


def test_rows_compare_both_methods_with_the_same_shading(tmp_path):
    section = _section(tmp_path, None)
    (r,) = section["rows"]
    assert r["bounces"] == 1 and r["shading_spp"] == 2 and r["ref_spp"] == 4
    assert r["minwarp_s"] == pytest.approx(sum(r["stages"].values())) and r["stages"]["shading"] > 0
    assert 0 < r["ssim"] <= 1 and 0 < r["raytrace_ssim"] <= 1
    assert r["speedup"] == pytest.approx(r["raytrace_s"] / r["minwarp_s"])
    assert r["quality_reached"] == (r["raytrace_ssim"] >= r["ssim"] - SSIM_MATCH)
    assert r["equal_time_s"] <= r["minwarp_s"] or r["equal_time_spp"] == 1
    assert r["equal_time_spp"] >= r["raytrace_spp"] or r["raytrace_s"] > r["minwarp_s"]
    # the crossover: at c* extra seconds per shaded point both methods cost the same
    if r["crossover_us"] not in (None, 0.0):
        c = r["crossover_us"] * 1e-6
        mw = r["minwarp_s"] + r["texels"] * c
        rt = r["raytrace_s"] + r["raytrace_spp"] * 16 * 16 * c
        assert mw == pytest.approx(rt)
    assert section["geomean_speedup"] == pytest.approx(r["speedup"])
    assert "lightfield" not in section
    text = "\n".join(gi.markdown(section))
    assert "Table 3 with global illumination" in text and "| vehicle |" in text


@pytest.mark.slow
def test_the_light_field_line(tmp_path):
    section = _section(tmp_path, "vehicle")
    lf = section["lightfield"]
    assert lf["views"] == 25 and lf["n_samples"] > section["rows"][0]["n_samples"] / 2
    assert lf["cost_in_single_images"] == pytest.approx(lf["minwarp_s"] / lf["single_minwarp_s"])
    assert 0 < lf["ssim"] <= 1 and math.isfinite(lf["psnr"])
    text = "\n".join(gi.markdown(section))
    assert "Light field 5x5" in text
