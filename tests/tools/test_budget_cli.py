"""``bake`` / ``render`` budgets (issue 19): --max-samples below 1 is one line before any costly
stage, and ``--max-samples 0 --raise-p`` ends (it looped forever)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from pxr import Gf, Usd, UsdGeom

from tools.cli import main

REPO = Path(__file__).resolve().parents[2]


def dof_stage(path: Path, fstop: float = 2.0, near: float | None = None) -> Path:
    """A 40 x 40 quad 20 units in front of a camera at ``fstop`` focused at 10 (strong defocus);
    with ``near``, a second small quad that far in front of the camera (a near-clip object)."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateFStopAttr(fstop)
    cam.CreateFocusDistanceAttr(10.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(1.0, 1000.0))
    quads = [("/World/Quad", 20.0, 0.0)] + ([("/World/Near", 0.4 * near, 20.0 - near)] if near else [])
    for prim, half, z in quads:
        mesh = UsdGeom.Mesh.Define(stage, prim)
        mesh.CreatePointsAttr([Gf.Vec3f(x * half, y * half, z) for x, y in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
        mesh.CreateDisplayColorAttr([Gf.Vec3f(0.2, 0.6, 0.9)])
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("verb, extra, says", [
    ("bake", ["--max-samples", "-5"], "--max-samples -5: must be >= 1"),
    ("bake", ["--max-samples", "0"], "--max-samples 0: must be >= 1"),
    ("render", ["--max-samples", "-5", "--raise-p"], "--max-samples -5: must be >= 1"),
    ("render", ["--pilots", "1000"], "--pilots 1000: at most 256"),  # was: > 5 min in flow and bounds
    ("flow", ["--pilots", "1000"], "--pilots 1000: at most 256"),
])
def test_bad_budgets_are_one_line_before_any_work(tmp_path, capsys, monkeypatch, verb, extra, says):
    from tools.shot import Shot

    scene = dof_stage(tmp_path / "s.usda")
    out = tmp_path / ("o.exr" if verb == "render" else "o.usdc")

    def no_load(*args, **kwargs):
        raise AssertionError("the shot was loaded before the budget was checked")

    monkeypatch.setattr(Shot, "open", no_load)
    rc = main([verb, str(scene), "--res", "32x32", "--shading", "albedo", "-o", str(out)] + extra)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"minwarp: {says}"), err
    assert not list(tmp_path.glob("o.*"))


def test_render_max_samples_zero_raise_p_ends(tmp_path):
    scene = dof_stage(tmp_path / "s.usda")
    cmd = [sys.executable, "-m", "tools.cli", "render", str(scene), "--res", "32x32", "--shading", "albedo",
           "--max-samples", "0", "--raise-p", "-o", str(tmp_path / "o.exr")]
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)  # it looped forever
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stderr
    assert lines[-1].startswith("minwarp: --max-samples 0: must be >= 1"), lines


@pytest.fixture(scope="module")
def small_plan(tmp_path_factory):
    """bouncing_cubes baked at 32 x 32, p = 0.3: 12 samples, tiles of 8 (a third skipped, four
    clusters updating at different steps)."""
    import examples
    from tools.bake import BakeSettings, bake

    root = tmp_path_factory.mktemp("budget")
    scene = examples.SHOTS["bouncing_cubes"].author(root / "cubes" / "bouncing_cubes.usda")
    plan_path = root / "cubes.plan.usdc"
    bake(scene, plan_path, BakeSettings(res=(32, 32), shading="albedo", tile=8, clusters=4, p=0.3),
         log=lambda m: None)
    return plan_path


def test_replay_work_counts_what_the_cpu_executor_searches(small_plan):
    from flowschema import usd_io
    from gpu.cpu import CpuExecutor
    from planner.plan import replay_work

    ldi, flow, plan, _ = usd_io.read_plan(small_plan)
    stats: dict = {}
    CpuExecutor().replay(ldi, flow, plan, stats=stats)
    every, searched = replay_work(plan, flow.n_layers, ldi.height, ldi.width)
    assert every == plan.n_samples * flow.n_layers * 32 * 32
    assert plan.n_samples > 5 and 0 < searched < every
    assert searched == stats["tiles_searched"] * 8 * 8 * flow.n_layers  # 32 = 4 whole tiles of 8


def test_a_slow_replay_is_announced_before_it_starts_and_shows_progress(small_plan, tmp_path, monkeypatch):
    import planner.progress
    import tools.bake
    from tools.bake import replay

    monkeypatch.setattr(tools.bake, "SLOW_REPLAY_SECONDS", 0.0)  # this small plan counts as slow
    monkeypatch.setattr(planner.progress, "QUIET_SECONDS", 0.0)
    monkeypatch.setattr(planner.progress, "EVERY_SECONDS", 0.0)
    lines: list[str] = []
    replay(small_plan, tmp_path / "o.exr", "cpu", log=lines.append)
    assert lines[0].startswith("minwarp: warning: the replay is predicted to take about "), lines
    for flag in ("--p", "--effects", "--res", "--max-samples"):
        assert flag in lines[0]
    progress = [line for line in lines if line.startswith("minwarp: replay: ")]
    assert progress and "left" in progress[0] and " in " in progress[-1]
    assert lines[-1].startswith("replay: cpu")  # the summary comes last


def test_near_clip_at_f05_with_raise_p_predicts_a_long_replay(tmp_path, monkeypatch):
    import tools.bake as tb
    from flowschema import usd_io
    from tools.bake import BakeSettings, bake, predict_replay_seconds, slow_replay_warning

    monkeypatch.setattr(tb, "SLOW_REPLAY_SECONDS", 10.0)  # a 32x32 frame: scaled down from 60 s
    SLOW_REPLAY_SECONDS = tb.SLOW_REPLAY_SECONDS
    scene = dof_stage(tmp_path / "near.usda", fstop=0.5, near=1.5)
    plan_path = tmp_path / "near.plan.usdc"
    bake(scene, plan_path, BakeSettings(res=(32, 32), shading="albedo", raise_p=True, max_samples=30_000),
         log=lambda m: None)
    ldi, flow, plan, _ = usd_io.read_plan(plan_path)
    predicted = predict_replay_seconds(plan, flow.n_layers, ldi.height, ldi.width, "cpu")
    assert plan.n_samples > 10_000 and predicted > SLOW_REPLAY_SECONDS  # ~0.8 ms per step at 32x32
    warning = slow_replay_warning(predicted, plan, "cpu", (32, 32))
    assert warning and "\n" not in warning and f"{plan.n_samples} samples" in warning
    assert predict_replay_seconds(plan, flow.n_layers, 32, 32, "cpu", progressive=0.01) < 0.02 * predicted
