"""``--tolerance`` end to end (issue 12): plan → info --json (tolerance, levels) → replay (the
estimate in the EXR header), tolerance 0 = the fixed plan, and bad values as one line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flowschema import usd_io
from tests.planner.test_levels import model, scene
from tools.cli import main


@pytest.fixture(scope="module")
def flow_file(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tolerance_cli")
    ldi, flow = model()
    return usd_io.write_flow(tmp / "flow.usdc", ldi, flow, scene(tmp))


def test_default_tolerance_is_one_number():
    from flowschema.plan import DEFAULT_TOLERANCE
    from tools import cli

    assert cli.DEFAULT_TOLERANCE == DEFAULT_TOLERANCE > 0.0


def test_plan_info_and_replay_report_the_tolerance_and_the_estimate(flow_file, tmp_path, capsys):
    import OpenImageIO as oiio

    out = tmp_path / "plan.usdc"
    assert main(["plan", str(flow_file), "--tile", "8", "--tolerance", "0.01", "-o", str(out)]) == 0
    capsys.readouterr()
    assert main(["info", "--json", str(out)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["tolerance"] == 0.01 and len(info["levels"]) >= 3
    assert [lv["p"] for lv in info["levels"]] == sorted((lv["p"] for lv in info["levels"]), reverse=True)
    assert np.all(np.diff([lv["samples"] for lv in info["levels"]]) > 0)  # nested: each level adds samples
    exr = tmp_path / "out.exr"
    assert main(["replay", str(out), "--backend", "cpu", "-o", str(exr)]) == 0
    spec = oiio.ImageInput.open(str(exr)).spec()
    est = float(spec.get_string_attribute("minwarp:estimatedError"))
    assert 0.0 < est < 0.05 and spec.get_float_attribute("minwarp:tolerance") == pytest.approx(0.01)
    warped = {}
    for tol in ("0", "0.2"):  # every level, and a loose tolerance that stops early
        assert main(["replay", str(out), "--backend", "cpu", "--tolerance", tol, "-o", str(tmp_path / "t.exr")]) == 0
        spec = oiio.ImageInput.open(str(tmp_path / "t.exr")).spec()
        warped[tol] = float(spec.get_string_attribute("minwarp:samplesWarped"))
        assert spec.get_float_attribute("minwarp:tolerance") == pytest.approx(float(tol))
    assert warped["0.2"] < warped["0"]  # the stop rule saved work
    fixed = tmp_path / "fixed.usdc"
    assert main(["plan", str(flow_file), "--tile", "8", "--tolerance", "0", "-o", str(fixed)]) == 0
    capsys.readouterr()
    assert main(["info", "--json", str(fixed)]) == 0
    assert len(json.loads(capsys.readouterr().out)["levels"]) == 1


@pytest.mark.parametrize("argv", [["plan", "{flow}", "--tolerance", "-1", "-o", "{tmp}/p.usdc"],
                                  ["plan", "{flow}", "--tolerance", "nan", "-o", "{tmp}/p.usdc"]])
def test_bad_tolerance_is_one_line_and_exit_2(flow_file, tmp_path, capsys, argv):
    argv = [a.format(flow=flow_file, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tolerance" in err[0]
