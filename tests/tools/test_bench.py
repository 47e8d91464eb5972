"""``minwarp bench`` (tools/bench): the suite's rows, the report, and its helpers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tools.bench import report, stress, suite
from tools.bench.suite import BenchConfig, BenchScene


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    cfg = BenchConfig([BenchScene("vehicle", (24, 24), example="vehicle")], ref_spp=8, repeats=1, direct_samples=2,
                      accum_samples=4, out=out)
    gl = suite.gl_context_or_none(lambda m: None)
    try:
        run = suite.run_scene(cfg.scenes[0], cfg, log=lambda m: None, gl_ctx=gl)
    finally:
        if gl is not None:
            gl.release()
    return run, cfg


def test_every_method_has_a_row_with_its_error_and_factor(tiny_run):
    run, _ = tiny_run
    methods = [r["method"] for r in run.rows]
    assert set(methods) >= {"minwarp", "point", "grid", "quadtree", "direct", "optimum", "raytrace"}
    assert [r.get("variant") for r in run.rows if r["method"] == "raytrace"] == ["equal_quality", "equal_time"]
    ours = run.rows[0]
    assert ours["method"] == "minwarp" and ours["factor"] == 1.0
    for r in run.rows[1:]:  # comparable quality, or said otherwise
        if r.get("variant") != "equal_time" and r["method"] != "direct" and r.get("runtime") != "gl":
            assert (r["ssim"] >= ours["ssim"] - suite.SSIM_MATCH) == r["quality_reached"], r
            assert 1 <= r.get("samples_used", r.get("spp")) <= max(ours["n_samples"], suite.SPP_LADDER[-1])
    gl = {r["method"]: r for r in run.rows if r.get("runtime") == "gl"}
    for r in run.rows:
        assert r["time_s"] > 0 and np.isfinite(r["ssim"]) and -1 <= r["ssim"] <= 1
        base = gl["minwarp"] if r.get("runtime") == "gl" else ours
        assert r["factor"] == pytest.approx(r["time_s"] / base["time_s"])
    if gl:  # the same runtime, only the warp pass differs: minwarp's GL image is the CPU one
        assert set(gl) == {"minwarp", "point"} and gl["minwarp"]["ssim"] == pytest.approx(ours["ssim"], abs=1e-4)
    direct = next(r for r in run.rows if r["method"] == "direct")
    assert direct["extrapolated_from"] == 2 and direct["search_radius_px"] >= 1.0
    # equal quality: the fewest ladder spp whose SSIM comes within SSIM_MATCH of minwarp's (or a note)
    eq = next(r for r in run.rows if r.get("variant") == "equal_quality")
    assert eq["ssim"] >= ours["ssim"] - suite.SSIM_MATCH or any("raytrace" in n for n in run.notes)
    assert run.per_sample["minwarp"]["total"] > 0 and 0.0 <= run.per_sample["minwarp"]["tiles_skipped"] <= 1.0


def test_prefix_plan_is_the_progressive_replay(tiny_run):
    from gpu.cpu import CpuExecutor

    run, _ = tiny_run
    c = run.context
    plan = c["plan"]
    n = max(1, plan.n_samples // 3)
    sub = suite.prefix_plan(plan, n)
    assert sub.n_samples == n and len(sub.aggregation[0]) == n + 1
    a = CpuExecutor().replay(c["ldi"], c["model"], sub)["beauty"]
    b = CpuExecutor().replay(c["ldi"], c["model"], plan, progressive=n / plan.n_samples)["beauty"]
    assert np.array_equal(a, b)


def test_targets_and_markdown_state_what_was_missed(tiny_run, tmp_path):
    run, cfg = tiny_run
    t = report.targets([run])
    claims = {x["claim"]: x for x in t}
    point = claims["minwarp >= 2x faster than point"]
    assert point["met"] == (point["measured"] >= 2.0) and (point["met"] or "ms/sample" in point["reason"])
    assert claims["warp per sample within 4x of the optimum pass"]["measured"] == pytest.approx(
        run.per_sample["minwarp"]["total"] / run.per_sample["optimum"]["total"])
    result = {"device": suite.device_info(), "config": {"quick": True, "ref_spp": cfg.ref_spp, "repeats": 1},
              "seconds": 1.0, "table1": run.rows, "summary": suite.summary([run]), "table2": [], "per_sample":
              {run.name: run.per_sample}, "targets": t, "notes": run.notes}
    md = report.markdown(result)
    assert "| vehicle | shadows | minwarp |" in md and ("**no**" in md) == (not all(x["met"] for x in t))
    json.dumps(result, default=report._json_default)  # the JSON that scripts read


def test_stress_sections(tiny_run, tmp_path):
    run, _ = tiny_run
    depth = stress.depth_error(run, max_samples=8)
    assert depth and all(0.0 <= d["mismatch_mean"] <= d["mismatch_max"] <= 1.0 for d in depth)
    assert all(0.0 <= d[k] <= 1.0 for d in depth for k in ("surface", "shadow", "lost"))
    assert report.depth_verdict(depth).startswith("Surface layers: at most")
    p = stress.precision(run, n=4)
    assert p["max_px_f64"] < 1.0  # shadow flow of the vehicle: 0.02 px measured
    assert abs(p["max_px_f32"] - p["max_px_f64"]) < 1e-3  # the float32 request adds float32 rounding only
    assert "--p" in stress.extreme_blur(run)["error"]
    m = stress.memory(run)
    assert m["1024"]["flow_bytes"] == int(m["flow_bytes"] * 1024 * 1024 / (24 * 24))
    near = stress.near_plane(tmp_path / "near")
    assert near["exit_code"] == 2 and not near["plan_written"] and "--max-samples" in near["message"]
    bad = stress.bad_input(tmp_path / "bad", run.context["path"])
    assert [b["exit_code"] for b in bad] == [2, 2, 2] and not any(b["output_written"] for b in bad)
    assert all(b["message"] for b in bad)
