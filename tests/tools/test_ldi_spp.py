"""End to end: --ldi-spp anti-aliases silhouettes (in focus and blurred) against the ground truth."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, UsdGeom, Vt

from flowschema.images import read_rgba
from tests.usd_plugin.stages import add_camera, add_mesh, new_stage
from tools import cli

RES = "48x32"


def _slanted_edge_stage(path, f_stop: float = 0.0):
    """A red quad with a slanted right edge (depth 5) over a grey plane (depth 10), camera at z = 10."""
    stage = new_stage()
    cam = add_camera(stage)
    if f_stop:
        cam.CreateFStopAttr(f_stop)
        cam.CreateFocusDistanceAttr(5.0)
    fg = add_mesh(stage, "/World/Front", [(-3, -2, 5), (0.1, -2, 5), (0.5, 2, 5), (-3, 2, 5)], [4], [0, 1, 2, 3])
    fg.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(1.0, 0.1, 0.1)]))
    bg = add_mesh(stage, "/World/Back", [(-20, -20, 0), (20, -20, 0), (20, 20, 0), (-20, 20, 0)], [4], [0, 1, 2, 3])
    bg.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(0.2, 0.6, 0.3)]))
    stage.GetRootLayer().Export(str(path))
    return path


def _edge_errors(tmp_path, f_stop: float, spps) -> dict[int, float]:
    scene = _slanted_edge_stage(tmp_path / "edge.usda", f_stop)
    common = [str(scene), "--res", RES, "--shading", "albedo"]
    assert cli.main(["reference", *common, "--spp", "256", "-o", str(tmp_path / "ref.exr")]) == 0
    ref = read_rgba(tmp_path / "ref.exr")
    edge = np.abs(ref[..., 0] - ref[..., 0].max()) > 1e-3  # the pixels the edge (or its blur) touches ...
    edge &= np.abs(ref[..., 0] - ref[..., 0].min()) > 1e-3
    assert edge.sum() > 20
    errors = {}
    for spp in spps:
        out = tmp_path / f"render_{spp}.exr"
        assert cli.main(["render", *common, "--backend", "cpu", "--ldi-spp", str(spp), "-o", str(out)]) == 0
        errors[spp] = float(np.abs(read_rgba(out)[..., :3] - ref[..., :3])[edge].mean())
    return errors


def test_an_in_focus_edge_is_anti_aliased(tmp_path):
    err = _edge_errors(tmp_path, 0.0, (1, 16))
    assert err[16] < 0.4 * err[1]  # one ray per pixel: a staircase; 16 sub-pixel rays: the edge's coverage


@pytest.mark.slow
def test_a_blurred_edge_profile_matches_the_reference_better(tmp_path):
    err = _edge_errors(tmp_path, 2.0, (1, 4))
    assert err[4] < err[1]
