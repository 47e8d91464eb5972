"""The ``scale`` section of ``minwarp bench`` (tools/bench/scale.py): one small case, the floor
probe, when the section runs, and its table."""

from __future__ import annotations

import math

import pytest

from tools.bench import scale
from tools.bench.scale import ScaleCase


def test_a_small_case_reports_cost_against_the_floor_and_the_optimum(tmp_path):
    row = scale.run_case(ScaleCase("vehicle", 32, 24, 1.0, steps=3), tmp_path)
    assert row["width"] == 32 and row["height"] == 24 and 1 <= row["steps_replayed"] <= 3
    assert row["steps_replayed"] == min(3, row["n_samples"])
    for key in ("floor_ms_per_mp", "ms_per_mp_sample", "optimum_ms_per_mp_sample", "peak_rss_mib", "replay_fixed_ms"):
        assert math.isfinite(row[key]) and row[key] > 0, key
    assert row["ratio"] == pytest.approx(row["ms_per_mp_sample"] / row["floor_ms_per_mp"])
    assert row["warp_over_optimum"] == pytest.approx(row["ms_per_mp_sample"] / row["optimum_ms_per_mp_sample"])
    assert row["peak_mib_per_mp"] == pytest.approx(row["peak_rss_mib"] / (32 * 24 / 1e6))
    assert row["peak_rss_mib"] >= row["peak_rss_build_mib"]
    assert 0.0 <= row["tiles_searched"] <= 1.0 and 0.0 < row["requested"] <= 1.0


def test_the_section_is_opt_in_for_quick(monkeypatch):
    monkeypatch.delenv("MINWARP_BENCH_SCALE", raising=False)
    assert scale.enabled(quick=False) and not scale.enabled(quick=True)
    monkeypatch.setenv("MINWARP_BENCH_SCALE", "1")
    assert scale.enabled(quick=True)
    monkeypatch.setenv("MINWARP_BENCH_SCALE", "0")
    assert not scale.enabled(quick=False)
    labels = [c.label for c in scale.full_cases()]
    assert "garden 2048x1080 p=2" in labels and sum("1024x1024" in x for x in labels) == sum("512x512" in x for x in labels)


def test_table_lists_every_case_and_the_compile_times():
    rows = [{"label": "garden 512x512 p=1", "n_samples": 10, "steps_replayed": 4, "ms_per_mp_sample": 80.0,
             "floor_ms_per_mp": 8.0, "ratio": 10.0, "optimum_ms_per_mp_sample": 40.0, "warp_over_optimum": 2.0,
             "tiles_searched": 0.5, "requested": 0.6, "peak_rss_mib": 900.0, "peak_mib_per_mp": 3433.0,
             "state_mib": 100.0},
            {"label": "garden 1024x1024 p=2", "error": "exit 1: boom"}]
    lines = scale.markdown_lines({"compile": {"cold": {"compile_or_load_s": 30.0, "import_s": 1.0},
                                              "warm": {"compile_or_load_s": 0.8, "import_s": 0.9}}, "rows": rows})
    text = "\n".join(lines)
    assert "cold start (fresh NUMBA_CACHE_DIR) 30.00 s, warm 0.80 s" in text
    assert "| garden 512x512 p=1 | 10 | 4 | 80.0 | 8.0 | 10.0 | 40.0 | 2.00 |" in text
    assert "| garden 1024x1024 p=2 | exit 1: boom |" in text


def test_floor_is_a_copy_of_96_bytes_per_pixel():
    ms = scale.floor_ms_per_mp(1 << 16)
    assert math.isfinite(ms) and ms > 0


def test_cases_parse_from_the_command_line_and_bad_ones_are_named():
    cases = scale.parse_cases("garden:512x512:1, vehicle:64x48:2:5")
    assert cases == [ScaleCase("garden", 512, 512, 1.0), ScaleCase("vehicle", 64, 48, 2.0, 5)]
    for bad in ("garden:512:1", "garden:0x512:1", "garden:512x512", "garden:512x512:-1", ""):
        with pytest.raises(ValueError, match="--cases"):
            scale.parse_cases(bad)


def test_stage_table_puts_the_base_row_after_the_new_one_with_the_speed_up():
    new = {"label": "garden 512x512 p=1", "code": "new", "ms_per_sample": 20.0, "ms_per_mp_sample": 76.3,
           "passes_ms": {"request": 5.0, "search": 10.0, "shade": 4.0, "aggregate": 1.0}}
    base = {"label": "garden 512x512 p=1 (base)", "code": "base", "ms_per_sample": 50.0, "ms_per_mp_sample": 190.7,
            "passes_ms": {"request": 10.0, "search": 30.0, "shade": 8.0, "aggregate": 2.0}}
    text = "\n".join(scale.stage_lines([new, base, {"label": "x", "error": "exit 1: boom"}]))
    assert "| garden 512x512 p=1 | 5.0 | 10.0 | 4.0 | 1.0 | 20.0 | 76.3 |  |" in text
    assert "| garden 512x512 p=1 (base) | 10.0 | 30.0 | 8.0 | 2.0 | 50.0 | 190.7 | x2.50 (new over base: request x2.00, " \
           "search x3.00, shade x2.00, aggregate x2.00) |" in text
    assert "boom" not in text


def test_children_do_not_inherit_the_wait_policy_that_gpu_cpu_set(monkeypatch):
    monkeypatch.setattr(scale, "_USER_OMP_WAIT_POLICY", None)
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    assert "OMP_WAIT_POLICY" not in scale.child_env()
    assert scale.child_env({"OMP_WAIT_POLICY": "ACTIVE"})["OMP_WAIT_POLICY"] == "ACTIVE"
    monkeypatch.setattr(scale, "_USER_OMP_WAIT_POLICY", "PASSIVE")
    assert scale.child_env()["OMP_WAIT_POLICY"] == "PASSIVE"
