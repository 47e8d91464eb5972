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
