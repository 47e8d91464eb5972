"""``minwarp flow`` / ``minwarp info``: the domain, its skipped dimensions, the written model."""

from __future__ import annotations

import json

import numpy as np
import pytest

import examples
from flowschema import usd_io
from tools.cli import main


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    root = tmp_path_factory.mktemp("shots")
    return {name: mod.author(root / name / f"{name}.usda") for name, mod in examples.SHOTS.items()}


def _info(capsys, path):
    capsys.readouterr()
    assert main(["info", "--json", str(path)]) == 0
    return json.loads(capsys.readouterr().out)


def test_static_shot_has_no_time_dimension_and_says_why(shots, tmp_path, capsys):
    out = tmp_path / "garden.usdc"
    assert main(["flow", str(shots["garden"]), "--res", "48x48", "--layers", "2", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "time skipped: nothing moves in the shutter interval" in err
    info = _info(capsys, out)
    names = [d["name"] for d in info["domain"]]
    assert names == ["lens_u", "lens_v"]
    skipped = {d["name"]: d["reason"] for d in info["skipped_dimensions"]}
    assert "time" in skipped and "no time dimension" in skipped["time"]
    assert "light_u" in skipped and "no area light" in skipped["light_u"]
    ldi = usd_io.read_flow(out)[0]  # the LDI is the frame widened by its guard band (lens blur at the border)
    g = ldi.guard_band
    assert g > 0 and ldi.frame_size == (48, 48)
    assert info["n_pilots"] == 13 and info["resolution"] == [48 + 2 * g, 48 + 2 * g]
    assert len(info["ldi_layers"]) == 2
    assert info["schema_version"] == 1


def test_moving_shot_with_views_and_aberration(shots, tmp_path, capsys):
    out = tmp_path / "dd.usdc"
    argv = ["flow", str(shots["dancing_dummies"]), "--res", "40x40", "--layers", "2", "--views", "stereo",
            "--effects", "mb,aberration", "--pilots", "8", "--precision", "float", "-o", str(out)]
    assert main(argv) == 0
    info = _info(capsys, out)
    assert [d["name"] for d in info["domain"]] == ["time", "wavelength", "view_u"]
    assert info["n_pilots"] == 9
    ldi, model, _ = usd_io.read_flow(out)
    # the model reproduces the root at s = 0 and moves pixels elsewhere
    np.testing.assert_array_equal(model.evaluate(np.zeros(3), np.float32), model.root)
    moved = model.evaluate(np.array([1.0, 0.0, 0.0]))[..., :2] - model.root[..., :2]
    assert np.abs(moved[model.valid]).max() > 0.1
    assert model.time_kinks == (0.0,)  # the dummies are keyed on frame 12, the shutter's centre


def test_impossible_effect_and_bad_pilots(shots, tmp_path, capsys):
    out = tmp_path / "x.usdc"
    rc = main(["flow", str(shots["garden"]), "--effects", "mb", "-o", str(out)])
    assert rc == 2 and "--effects mb is impossible" in capsys.readouterr().err
    rc = main(["flow", str(shots["garden"]), "--pilots", "0", "-o", str(out)])
    assert rc == 2 and "--pilots" in capsys.readouterr().err
    rc = main(["info", str(tmp_path / "missing.usdc")])
    assert rc == 2 and "missing.usdc" in capsys.readouterr().err
    assert not out.exists()


def test_a_shot_without_any_sample_dimension_still_flows_and_plans(shots, tmp_path, capsys):
    flow, plan = tmp_path / "f.usdc", tmp_path / "p.usdc"
    assert main(["flow", str(shots["garden"]), "--res", "24x24", "--layers", "1", "--effects", "none", "-o", str(flow)]) == 0
    assert main(["plan", str(flow), "-o", str(plan)]) == 0
    info = _info(capsys, plan)
    assert info["domain"] == [] and info["n_pilots"] == 1 and info["n_samples"] == 1
    assert {d["name"] for d in info["skipped_dimensions"]} >= {"time", "lens_u", "light_u"}


def test_info_of_an_ldi_lists_its_layers_like_a_flow_file(shots, tmp_path, capsys):
    ldi = tmp_path / "ldi.exr"
    assert main(["ldi", str(shots["garden"]), "--res", "24x24", "--layers", "2", "-o", str(ldi)]) == 0
    info = _info(capsys, ldi)
    assert [layer["name"] for layer in info["ldi_layers"]] == ["layer0", "layer1"]
    assert 0.0 < info["ldi_layers"][0]["coverage"] <= 1.0
    assert info["ldi_layers"][0]["depth_range"][0] > 0.0
