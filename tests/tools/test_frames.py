"""Frame ranges on the farm (issue 14 items 1-2): ``--frames``, numbered paths, sub-frames of
upsampling, ``--skip-existing``, a failing frame, progress lines for OpenJD / Tractor, -q,
--version and SIGTERM."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from flowschema import atomic
from flowschema.frames import format_frame, frame_path, parse_frames
from flowschema.images import read_rgba
from tools import cli
from tools.cli import main
from tools.farm.report import Reporter, resolve_mode
from tools.farm.run import frame_files
from usd_plugin.errors import MinwarpError

RES = ["--res", "24x24", "--shading", "albedo"]


def _stage(path, nan_frame=None, shutter=(-0.25, 0.25)):
    """A ball crossing a wall over frames 1-5 (x = -6 + 3 (f - 1)), a camera with DOF and a shutter;
    with ``nan_frame`` the wall's points are NaN at that frame (a bad frame of a range)."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(5)
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 20))
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(36.0)
    cam.CreateFStopAttr(0.0)
    cam.CreateShutterOpenAttr(shutter[0])
    cam.CreateShutterCloseAttr(shutter[1])
    wall = UsdGeom.Mesh.Define(stage, "/World/Wall")
    pts = [Gf.Vec3f(-20, -20, -5), Gf.Vec3f(20, -20, -5), Gf.Vec3f(20, 20, -5), Gf.Vec3f(-20, 20, -5)]
    if nan_frame is None:
        wall.CreatePointsAttr(pts)
    else:
        attr = wall.CreatePointsAttr()
        for f in range(1, 6):
            attr.Set([Gf.Vec3f(float("nan"), 0, 0)] * 4 if f == nan_frame else pts, f)
    wall.CreateFaceVertexCountsAttr([4])
    wall.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    wall.CreateDisplayColorAttr([Gf.Vec3f(0.8, 0.8, 0.6)])
    ball = UsdGeom.Sphere.Define(stage, "/World/Ball")
    ball.CreateRadiusAttr(2.0)
    ball.CreateDisplayColorAttr([Gf.Vec3f(0.9, 0.2, 0.1)])
    op = ball.AddTranslateOp()
    for f in range(1, 6):
        op.Set(Gf.Vec3d(-6 + 3 * (f - 1), 0, 0), f)
    stage.GetRootLayer().Save()
    return path


@pytest.mark.parametrize("spec, frames", [
    ("1001-1010x3,1200", (1001, 1004, 1007, 1010, 1200)),
    ("1001:1005x2", (1001, 1003, 1005)),          # USD's frame spec
    ("5:3x-1", (5, 4, 3)),
    ("3,1,3,2", (3, 1, 2)),                        # order kept, repeats dropped
    ("-2-1", (-2, -1, 0, 1)),
    ("7", (7,)),
])
def test_frame_ranges(spec, frames):
    assert parse_frames(spec) == frames


@pytest.mark.parametrize("spec, needle", [
    ("", "empty"), ("1-x", "not a frame range"), ("1,,2", "empty item"),
    ("1:2x0.5", "not a whole number"), ("0-2000000", "more than"),
])
def test_bad_frame_ranges_are_one_line(spec, needle):
    with pytest.raises(MinwarpError, match=needle):
        parse_frames(spec)


def test_frame_tokens():
    assert frame_path("a/shot.####.exr", 12).name == "shot.0012.exr"
    assert frame_path("shot.##.exr", 1234).name == "shot.1234.exr"   # one '#' per digit, never truncated
    assert frame_path("shot_%04d.usdc", 7).name == "shot_0007.usdc"
    assert frame_path("shot.$F3.exr", -5).name == "shot.-05.exr"
    assert frame_path("plain.exr", 3).name == "plain.exr"
    assert format_frame(-5, 4) == "-005"
    with pytest.raises(MinwarpError, match="folder"):
        frame_path("out_####/shot.exr", 1)
    with pytest.raises(MinwarpError, match="more than one"):
        frame_path("shot.####.%04d.exr", 1)


def test_render_a_range_numbers_every_file_by_its_frame(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    out = tmp_path / "out" / "shot.####.exr"
    assert main(["render", str(scene), "--frames", "1-3", *RES, "-o", str(out)]) == 0
    assert "3 frames: 3 written, 0 skipped, 0 failed" in capsys.readouterr().out
    images = [read_rgba(tmp_path / "out" / f"shot.{f:04d}.exr") for f in (1, 2, 3)]
    for f in (1, 2, 3):
        assert (tmp_path / "out" / f"shot.{f:04d}.plan.usdc").is_file()
        assert (tmp_path / "out" / f"shot.{f:04d}.png").is_file()
    # the ball moves 3 units a frame: every frame differs, and each equals a render of that frame alone
    assert not np.array_equal(images[0], images[1]) and not np.array_equal(images[1], images[2])
    assert main(["render", str(scene), "--frame", "2", *RES, "-o", str(tmp_path / "alone.exr")]) == 0
    np.testing.assert_array_equal(read_rgba(tmp_path / "alone.exr"), images[1])


def test_upsampled_sub_frames_are_numbered_by_the_shot_frame(tmp_path):
    """Frame 13 once overwrote frame 12's ``shot.0001.exr``: sub-frames are now ``F_<j>``."""
    scene = _stage(tmp_path / "s.usda", shutter=(-0.5, 0.5))
    for frame in ("2", "3"):
        rc = main(["render", str(scene), "--frame", frame, *RES, "--outputs", "upsample:2",
                   "-o", str(tmp_path / "shot.exr")])
        assert rc == 0
    names = sorted(p.name for p in tmp_path.glob("shot.*_*.exr"))
    assert names == ["shot.0002_1.exr", "shot.0002_2.exr", "shot.0003_1.exr", "shot.0003_2.exr"]
    # name order is time order: the ball (low green over the wall's 0.8) moves right (+x)
    x = [_ball_x(read_rgba(tmp_path / name)) for name in names]
    assert x == sorted(x) and x[1] - x[0] > 0.1


def _ball_x(rgba) -> float:
    """Mean column of the ball, weighted by how much it darkens the wall's green."""
    w = np.clip(0.8 - rgba[..., 1], 0.0, None).sum(axis=0)
    return float((w * np.arange(w.size)).sum() / w.sum())


def test_skip_existing_finishes_an_interrupted_range(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    out = tmp_path / "ldi.####.exr"
    assert main(["ldi", str(scene), "--frames", "1-3", *RES, "-o", str(out)]) == 0
    (tmp_path / "ldi.0002.exr").unlink()  # the frame a killed task lost
    kept = {f: (tmp_path / f"ldi.{f:04d}.exr").stat().st_mtime_ns for f in (1, 3)}
    capsys.readouterr()
    assert main(["ldi", str(scene), "--frames", "1-3", "--skip-existing", *RES, "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "3 frames: 1 written, 2 skipped, 0 failed" in text
    assert (tmp_path / "ldi.0002.exr").is_file()
    assert {f: (tmp_path / f"ldi.{f:04d}.exr").stat().st_mtime_ns for f in (1, 3)} == kept


def test_frame_files_of_image_outputs(tmp_path):
    for name in ("s.0012.exr", "s.0012.png", "s.0012_2.exr", "s.view_0_1.0012.exr", "s.0013.exr",
                 "s.0012.plan.usdc", "s.00120.exr"):
        (tmp_path / name).write_bytes(b"x")
    found = [p.name for p in frame_files(tmp_path / "s.####.exr", 12)]
    assert found == ["s.0012.exr", "s.0012.png", "s.0012_2.exr", "s.view_0_1.0012.exr"]


def test_a_failing_frame_does_not_stop_the_others(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda", nan_frame=3)
    rc = main(["ldi", str(scene), "--frames", "1-5x2", *RES, "-o", str(tmp_path / "l.####.exr")])
    captured = capsys.readouterr()
    assert rc == 3
    assert sorted(p.name for p in tmp_path.glob("l.*.exr")) == ["l.0001.exr", "l.0005.exr"]
    errors = [line for line in captured.err.splitlines() if line.startswith("minwarp: frame 3:")]
    assert len(errors) == 1 and "/World/Wall.points" in errors[0]
    assert "3 frames: 2 written, 0 skipped, 1 failed (3)" in captured.out


def test_a_range_needs_a_frame_token(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    assert main(["ldi", str(scene), "--frames", "1-2", *RES, "-o", str(tmp_path / "l.exr")]) == 2
    assert "frame token" in capsys.readouterr().err
    assert main(["ldi", str(scene), "--frames", "1", "--frame", "1", *RES, "-o", str(tmp_path / "l.exr")]) == 2
    assert not list(tmp_path.glob("l*.exr"))


def test_replay_a_range_of_plans_and_a_plan_of_another_frame(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    assert main(["bake", str(scene), "--frames", "1,2", *RES, "-o", str(tmp_path / "p.####.usdc")]) == 0
    assert main(["replay", str(tmp_path / "p.####.usdc"), "--frames", "1,2", "-o", str(tmp_path / "r.####.exr")]) == 0
    assert (tmp_path / "r.0001.exr").is_file() and (tmp_path / "r.0002.exr").is_file()
    (tmp_path / "p.0002.usdc").rename(tmp_path / "p.0003.usdc")  # ... holds frame 2, named 3
    for side in ("ldi", "flow"):
        (tmp_path / f"p.0002.{side}.exr").rename(tmp_path / f"p.0003.{side}.exr")
    capsys.readouterr()
    rc = main(["replay", str(tmp_path / "p.####.usdc"), "--frames", "3", "-o", str(tmp_path / "r.####.exr")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "holds frame 2, not frame 3" in err or "side-car" in err, err
    assert not (tmp_path / "r.0003.exr").exists()


def test_openjd_and_tractor_progress_lines(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    assert main(["ldi", str(scene), "--frames", "1-2", *RES, "--progress", "openjd", "-o", str(tmp_path / "l.####.exr")]) == 0
    out = capsys.readouterr().out.splitlines()
    values = [float(line.split(":")[1]) for line in out if line.startswith("openjd_progress:")]
    assert values[0] == 0.0 and values[-1] == 100.0 and 50.0 in values
    assert values == sorted(values) and len(set(values)) == len(values)
    status = [line for line in out if line.startswith("openjd_status:")]
    assert status[:2] == ["openjd_status: frame 1 (1/2)", "openjd_status: frame 2 (2/2)"]
    assert main(["ldi", str(scene), "--frame", "1", *RES, "--progress", "tractor", "-o", str(tmp_path / "t.exr")]) == 0
    tractor = [line for line in capsys.readouterr().out.splitlines() if line.startswith("ALF_PROGRESS")]
    assert tractor[-1] == "ALF_PROGRESS 100%" and len(set(tractor)) == len(tractor)


def test_progress_mode_follows_the_environment():
    class Tty:
        def isatty(self):
            return True

    assert resolve_mode("auto", {"OPENJD_SESSION_WORKING_DIR": "/tmp/x"}) == "openjd"
    assert resolve_mode("auto", {"TR_ENV_JID": "12"}) == "tractor"
    assert resolve_mode("auto", {}, Tty()) == "bar"
    assert resolve_mode("auto", {}, object()) == "log"
    assert resolve_mode("none", {"TR_ENV_JID": "12"}) == "none"


def test_stage_fractions_never_go_back():
    lines = []

    class Out:
        def write(self, s):
            lines.append(s)

        def flush(self):
            pass

    now = [0.0]
    rep = Reporter("openjd", "render", n_frames=2, out=Out(), clock=lambda: now[0])
    rep.frame(0, 1)
    for stage, done, total in [("LDI shading", 5, 10), ("flow", 1, 4), ("LDI shading", 10, 10), ("replay", 3, 3)]:
        now[0] += 5.0
        rep._update(stage, done, total)
    assert rep.fraction() == pytest.approx(0.5)
    rep.frame(1, 2)
    rep.finished("done")
    values = [float(s.split(":")[1]) for s in "".join(lines).splitlines() if s.startswith("openjd_progress")]
    assert values == sorted(values) and values[-1] == 100.0


def test_quiet_and_version(tmp_path, capsys):
    scene = _stage(tmp_path / "s.usda")
    assert main(["ldi", str(scene), "--frame", "1", *RES, "-q", "-o", str(tmp_path / "l.exr")]) == 0
    assert capsys.readouterr().out == ""
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out.startswith("minwarp ")


def test_sigterm_mid_write_keeps_the_previous_file(tmp_path, capsys, monkeypatch):
    """A farm's cancel (SIGTERM) while a file is written: exit 143, the temporary removed, the
    previous file intact."""
    target = tmp_path / "keep.exr"
    target.write_bytes(b"previous")

    def write(tmp):
        tmp.write_bytes(b"half")
        os.kill(os.getpid(), signal.SIGTERM)  # the handler raises inside the write

    def cmd(args):
        atomic.commit([(target, write)])
        return 0

    monkeypatch.setattr(cli, "cmd_ldi", cmd)
    rc = main(["ldi", "unused.usda", "--res", "8x8", "--camera", "/c", "-o", str(tmp_path / "x.exr")])
    assert rc == 143
    assert "terminated" in capsys.readouterr().err
    assert target.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.exr"]
    assert signal.getsignal(signal.SIGTERM) is not cli._terminate  # the handler is put back
