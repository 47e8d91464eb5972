"""OpenJD job templates over a frame range (issue 14 item 3): the template validates, and a real
``openjd run`` (openjd-cli, a test extra) bakes and replays every frame, fails on a failing frame,
and stops cleanly on a cancel."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from flowschema.images import read_rgba
from tools.cli import main
from tools.farm.openjd import range_expression

REPO = Path(__file__).resolve().parents[2]
FLAGS = ["--res", "20x20", "--shading", "albedo"]


def _stage(path, nan_frame=None):
    from tests.tools.test_frames import _stage as make

    return make(path, nan_frame=nan_frame)


def _template(tmp_path, frames, *extra):
    scene = _stage(tmp_path / "shot.usda")
    job = tmp_path / "job.yaml"
    assert main(["farm", "template", str(scene), "--frames", frames, *FLAGS, "--backend", "cpu", *extra,
                 "-o", str(job)]) == 0
    return scene, job


@pytest.mark.parametrize("frames, expr", [
    ((1, 2, 3), "1-3"), ((1001, 1003, 1005, 1200), "1001-1005:2,1200"), ((5,), "5"),
    ((1, 3), "1,3"), ((3, 2, 1), "3,2,1"), ((-2, -1, 0), "-2-0"),
])
def test_range_expressions(frames, expr):
    assert range_expression(frames) == expr


def test_template_validates_and_passes_the_flags(tmp_path, capsys):
    from openjd.model import decode_job_template

    scene, job = _template(tmp_path, "1-5x2", "--p", "2", "--chunk", "2")
    data = yaml.safe_load(job.read_text())
    decode_job_template(template=data, supported_extensions=["TASK_CHUNKING"])
    assert data["extensions"] == ["TASK_CHUNKING"]
    params = {p["name"]: p for p in data["parameterDefinitions"]}
    assert params["Frames"]["default"] == "1-5:2"
    assert params["SceneFile"]["default"] == "shot.usda"  # relative to the template's folder
    bake, replay = data["steps"]
    assert replay["dependencies"] == [{"dependsOn": "Bake"}]
    bake_args, replay_args = bake["script"]["actions"]["onRun"]["args"], replay["script"]["actions"]["onRun"]["args"]
    assert bake_args[2:4] == ["bake", "{{Param.SceneFile}}"] and "--p" in bake_args and "--backend" not in bake_args
    assert replay_args[replay_args.index("--backend") + 1] == "cpu" and "--res" not in replay_args
    assert bake["parameterSpace"]["taskParameterDefinitions"][0]["type"] == "CHUNK[INT]"
    assert "openjd run" in capsys.readouterr().out


def test_bad_flags_and_a_deadline_bundle(tmp_path, capsys):
    scene = _stage(tmp_path / "shot.usda")
    rc = main(["farm", "template", str(scene), "--frames", "1-2", "--res", "big", "-o", str(tmp_path / "j.yaml")])
    assert rc == 2 and "bake flags" in capsys.readouterr().err and not (tmp_path / "j.yaml").exists()
    rc = main(["farm", "template", str(scene), "--frames", "1-2", "--frame", "3", "-o", str(tmp_path / "j.yaml")])
    assert rc == 2 and "set by the job" in capsys.readouterr().err
    rc = main(["farm", "template", str(scene), "--frames", "1-2", "--bundle", "-o", str(tmp_path / "bundle")])
    assert rc == 0
    assert sorted(p.name for p in (tmp_path / "bundle").iterdir()) == [
        "asset_references.yaml", "parameter_values.yaml", "template.yaml"]
    values = yaml.safe_load((tmp_path / "bundle" / "parameter_values.yaml").read_text())["parameterValues"]
    assert {v["name"]: v["value"] for v in values}["SceneFile"] == str(scene.resolve())


def _openjd(job: Path, *args, **kw):
    exe = shutil.which("openjd") or str(Path(sys.executable).with_name("openjd"))
    env = {**os.environ, "PYTHONPATH": str(REPO)}  # the tasks import this checkout
    return subprocess.Popen([exe, "run", str(job), "--step", "Replay", "--run-dependencies", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, **kw)


@pytest.mark.slow
def test_openjd_runs_the_range_like_single_renders(tmp_path):
    scene, job = _template(tmp_path, "1-3")
    proc = _openjd(job)
    log, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, log[-3000:]
    assert "openjd_progress: 100.0" in log
    for f in (1, 2, 3):
        assert main(["render", str(scene), "--frame", str(f), *FLAGS, "--backend", "cpu",
                     "-o", str(tmp_path / f"alone.{f}.exr")]) == 0
        np.testing.assert_array_equal(read_rgba(tmp_path / "out" / f"shot.{f:04d}.exr"),
                                      read_rgba(tmp_path / f"alone.{f}.exr"))


@pytest.mark.slow
def test_a_failing_frame_fails_the_job(tmp_path):
    scene = _stage(tmp_path / "shot.usda", nan_frame=3)
    job = tmp_path / "job.yaml"
    assert main(["farm", "template", str(scene), "--frames", "1-5x2", *FLAGS, "-o", str(job)]) == 0
    proc = _openjd(job)
    log, _ = proc.communicate(timeout=900)
    assert proc.returncode != 0
    assert "minwarp: frame 3:" in log and "/World/Wall.points" in log
    assert not (tmp_path / "out" / "shot.0003.exr").exists()


@pytest.mark.slow
def test_a_cancel_stops_the_job_and_leaves_nothing_half_written(tmp_path):
    scene, job = _template(tmp_path, "1-5")
    proc = _openjd(job, start_new_session=True)
    lines = []
    deadline = time.monotonic() + 600
    for line in proc.stdout:  # cancel once the first task has reported progress
        lines.append(line)
        if "openjd_progress" in line or time.monotonic() > deadline:
            break
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: openjd cancels the running action (SIGTERM to minwarp)
    rest, _ = proc.communicate(timeout=300)
    assert proc.returncode != 0, "".join(lines) + rest
    written = sorted(p.name for p in (tmp_path / "out").rglob("*") if p.is_file())
    assert not [n for n in written if ".tmp-" in n], written
    assert "shot.0005.exr" not in written


def test_a_template_with_parts_replays_frame_by_part_then_merges(tmp_path):
    from openjd.model import decode_job_template

    _, job = _template(tmp_path, "1-3", "--parts", "3", "--chunk", "2")
    data = yaml.safe_load(job.read_text())
    decode_job_template(template=data, supported_extensions=["TASK_CHUNKING"])
    bake, replay, merge = data["steps"]
    assert [s["name"] for s in data["steps"]] == ["Bake", "Replay", "Merge"]
    params = replay["parameterSpace"]["taskParameterDefinitions"]
    assert [(p["name"], p["type"]) for p in params] == [("Frame", "INT"), ("Part", "INT")]  # one task per (frame, part)
    assert params[1]["range"] == "1-3"
    args = replay["script"]["actions"]["onRun"]["args"]
    assert args[args.index("--part") + 1] == "{{Task.Param.Part}}/3"
    assert merge["dependencies"] == [{"dependsOn": "Replay"}]
    assert merge["parameterSpace"]["taskParameterDefinitions"][0]["type"] == "CHUNK[INT]"
    margs = merge["script"]["actions"]["onRun"]["args"]
    assert [a for a in margs if ".part" in a] == [f"{{{{Param.OutputDir}}}}/parts/shot.####.part{i}.exr"
                                                 for i in (1, 2, 3)]


@pytest.mark.slow
def test_openjd_runs_a_job_of_parts_like_plain_replays(tmp_path):
    scene, job = _template(tmp_path, "2-3", "--parts", "2")
    exe = shutil.which("openjd") or str(Path(sys.executable).with_name("openjd"))
    proc = subprocess.run([exe, "run", str(job), "--step", "Merge", "--run-dependencies"], capture_output=True,
                          text=True, timeout=900, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    out = tmp_path / "out"
    assert sorted(p.name for p in (out / "parts").iterdir()) == [
        "shot.0002.part1.exr", "shot.0002.part2.exr", "shot.0003.part1.exr", "shot.0003.part2.exr"]
    for f in (2, 3):
        assert main(["replay", str(out / "plans" / f"shot.{f:04d}.usdc"), "--backend", "cpu", "--tolerance", "0",
                     "-q", "-o", str(tmp_path / f"plain.{f}.exr")]) == 0
        merged, plain = read_rgba(out / f"shot.{f:04d}.exr"), read_rgba(tmp_path / f"plain.{f}.exr")
        assert np.abs(plain).max() > 0
        np.testing.assert_allclose(merged, plain, rtol=0, atol=1e-5)


def test_parts_auto_splits_a_frame_whose_pre_plan_predicts_a_long_replay(tmp_path, capsys):
    from tools.cli import _parser
    from tools.farm import openjd

    _, job = _template(tmp_path, "1-2", "--parts", "auto", "--split-above", "1e-6")
    data = yaml.safe_load(job.read_text())
    assert [s["name"] for s in data["steps"]] == ["Bake", "Replay", "Merge"]
    assert data["steps"][1]["parameterSpace"]["taskParameterDefinitions"][1]["range"] == f"1-{openjd.MOST_PARTS}"
    assert "predicted to replay" in capsys.readouterr().err
    (tmp_path / "b").mkdir()
    _, job = _template(tmp_path / "b", "1-2", "--parts", "auto", "--split-above", "1e9")
    assert [s["name"] for s in yaml.safe_load(job.read_text())["steps"]] == ["Bake", "Replay"]
    assert openjd.auto_parts(599.0) == 1 and openjd.auto_parts(1300.0) == 3 and openjd.auto_parts(1e9) == openjd.MOST_PARTS
    tpl = _parser().parse_args(["farm", "template", "s.usda", "--frames", "1", "-o", "j.yaml"])
    assert tpl.split_above == openjd.SPLIT_ABOVE_SECONDS  # the CLI's default (no import for --help) agrees
    assert main(["farm", "template", "s.usda", "--frames", "1", "--parts", "two", "-o", str(tmp_path / "k.yaml")]) == 2
    assert "--parts two" in capsys.readouterr().err
