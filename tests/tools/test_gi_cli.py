"""``--shading gi`` end to end: the flags on every command, the warped render against the
ground truth with the same global illumination, and one-line errors for bad values.

Garden (depth of field, a sphere light and a dome) at 48²: the indirect light is ~15 % of the
image. The floors are the numbers measured at commit time (2-core CPU, ``--backend cpu``) minus
a margin.
"""

from __future__ import annotations

import pytest

import examples
from flowschema.images import read_rgba
from flowschema.ldi import Ldi
from tools.cli import main
from tools.demo import image_error

SHOT = ["--res", "48x48"]


@pytest.fixture(scope="module")
def garden(tmp_path_factory):
    root = tmp_path_factory.mktemp("garden_gi")
    return str(examples.SHOTS["garden"].author(root / "garden.usda"))


@pytest.fixture(scope="module")
def references(garden, tmp_path_factory):
    root = tmp_path_factory.mktemp("garden_gi_refs")
    out = {}
    for shading in ("lit", "gi"):
        out[shading] = root / f"ref_{shading}.exr"
        assert main(["reference", garden, *SHOT, "--shading", shading, "--spp", "64", "-o", str(out[shading])]) == 0
    return out


def test_the_warped_gi_render_matches_the_gi_ground_truth(garden, references, tmp_path):
    out = tmp_path / "gi.exr"
    assert main(["render", garden, *SHOT, "--shading", "gi", "--shading-spp", "16", "--backend", "cpu",
                 "-o", str(out)]) == 0
    lit = tmp_path / "lit.exr"
    assert main(["render", garden, *SHOT, "--backend", "cpu", "-o", str(lit)]) == 0
    gi_vs_gi, gi_vs_lit = image_error(out, references["gi"]), image_error(out, references["lit"])
    lit_vs_gi = image_error(lit, references["gi"])
    # measured (SSIM, PSNR dB): gi render vs gi reference (.895, 25.8), vs lit reference (.880, 23.5);
    # lit render vs gi reference (.834, 21.4)
    assert gi_vs_gi[0] > 0.87 and gi_vs_gi[1] > 24.5, (gi_vs_gi, gi_vs_lit, lit_vs_gi)
    assert gi_vs_lit[1] < gi_vs_gi[1] - 1.5 and lit_vs_gi[1] < gi_vs_gi[1] - 3.0, (gi_vs_gi, gi_vs_lit, lit_vs_gi)
    assert lit_vs_gi[0] < gi_vs_gi[0] - 0.03, (gi_vs_gi, lit_vs_gi)
    # indirect light only adds: the GI image is brighter than the lit one everywhere on average
    assert read_rgba(out)[..., :3].mean() > read_rgba(lit)[..., :3].mean() * 1.05


def test_ldi_and_flow_take_the_gi_flags(garden, tmp_path):
    assert main(["ldi", garden, "--res", "16x16", "--shading", "gi", "--bounces", "2", "--shading-spp", "4",
                 "-o", str(tmp_path / "r.exr")]) == 0
    ldi = Ldi.read_exr(tmp_path / "r.exr")
    assert ldi.shading == "gi" and ldi.extra["gi_bounces"] == 2 and ldi.extra["gi_spp"] == 4
    assert main(["ldi", garden, "--res", "16x16", "--shading", "gi", "--bounces", "0",
                 "-o", str(tmp_path / "z.exr")]) == 0
    assert main(["ldi", garden, "--res", "16x16", "-o", str(tmp_path / "l.exr")]) == 0
    zero, lit = Ldi.read_exr(tmp_path / "z.exr"), Ldi.read_exr(tmp_path / "l.exr")
    assert (zero.color == lit.color).all()  # --bounces 0 is lit
    assert (ldi.color[0].sum() > lit.color[0].sum())
    assert main(["flow", garden, "--res", "16x16", "--shading", "gi", "--shading-spp", "4", "--pilots", "4",
                 "-o", str(tmp_path / "f.usdc")]) == 0


@pytest.mark.parametrize("verb, flags, needle", [
    ("ldi", ["--bounces", "-1"], "--bounces -1"),
    ("ldi", ["--shading-spp", "0"], "--shading-spp 0"),
    ("reference", ["--shading-spp", "8", "--spp", "4"], "--shading-spp 8"),
    ("ldi", ["--shading", "lit", "--bounces", "2"], "--bounces 2: needs --shading gi"),
])
def test_bad_gi_flags_give_one_line(garden, tmp_path, capsys, verb, flags, needle):
    out = tmp_path / "x.exr"
    rc = main([verb, garden, "--res", "8x8", "--shading", "gi", *flags, "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0 and not out.exists()
    assert len(err) == 1 and needle in err[0], err


def test_reference_gi_is_deterministic_and_zero_bounces_is_lit():
    import numpy as np

    from planner.effects import Effects
    from planner.gi import GiSettings
    from tests.helpers import StaticScene
    from tests.planner.test_gi import _sphere_room
    from tools.reference import render_reference

    scene = StaticScene(_sphere_room(0.5))
    pinhole = Effects(False, False, False, (1.0, 1.0))

    def ref(shading, seed=3, bounces=2):
        return render_reference(scene, None, 1.0, 8, 8, 8, pinhole, shading, seed=seed, gi=GiSettings(bounces)).rgba

    lit = ref("lit")
    assert np.array_equal(ref("gi", bounces=0), lit)
    a = ref("gi")
    assert np.array_equal(a, ref("gi")) and not np.array_equal(a, ref("gi", seed=4))
    # the sphere room's closed form (tests/planner/test_gi.py): two bounces add a + a^2 = 0.75 of the direct
    assert abs(a[..., :3].mean() / lit[..., :3].mean() - 1.75) < 0.05
