"""One heavy frame across nodes (issue 14 item 4): ``replay --part I/N`` and ``merge`` give the
single-process replay (``--tolerance 0``) within 1e-5, for a DOF shot and for stereo / light-field
/ upsampled outputs, on CPU and GL, over ``--frames``; merge refuses what does not add up."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from flowschema.images import read_rgba
from tools.cli import main

FLAGS = ["--shading", "albedo"]


def _header(path) -> dict:
    inp = oiio.ImageInput.open(str(path))
    try:
        return {a.name: a.value for a in inp.spec().extra_attribs}
    finally:
        inp.close()


@pytest.fixture(scope="module")
def garden(tmp_path_factory):
    """Garden (depth of field) at 48x48."""
    from examples import garden as module

    d = tmp_path_factory.mktemp("garden")
    scene = module.author(d / "garden.usda")
    plan = d / "garden.usdc"
    assert main(["bake", str(scene), "--res", "48x48", *FLAGS, "-q", "-o", str(plan)]) == 0
    return plan


@pytest.fixture(scope="module")
def several(tmp_path_factory):
    """Plans of several outputs over frames 2-3 (``plan.####.usdc``): garden (lens) stereo and a 2x2
    light field at 32x32, and the frames test's ball (motion blur) upsampled to 2 sub-frames at 48x48."""
    from examples import garden as module
    from tests.tools.test_frames import _stage

    d = tmp_path_factory.mktemp("several")
    garden_scene = module.author(d / "garden.usda")
    ball_scene = _stage(d / "ball.usda")
    plans = {}
    for kind, scene, res, outputs in (("stereo", garden_scene, "32x32", "stereo"),
                                      ("lightfield", garden_scene, "32x32", "lightfield:2x2"),
                                      ("upsample", ball_scene, "48x48", "upsample:2")):
        plans[kind] = d / f"{kind}.####.usdc"
        assert main(["bake", str(scene), "--frames", "2-3", "--res", res, *FLAGS, "--outputs", outputs, "-q",
                     "-o", str(plans[kind])]) == 0
    return plans


def _parts(plan, n, folder: Path, *flags) -> list[Path]:
    out = []
    for i in range(1, n + 1):
        p = folder / f"part{i}.exr"
        assert main(["replay", str(plan), "--part", f"{i}/{n}", *flags, "-q", "-o", str(p)]) == 0
        out.append(p)
    return out


def _same_files(a: list[Path], b: list[Path], atol=1e-5):
    assert [p.name.replace("merged", "x") for p in a] == [p.name.replace("whole", "x") for p in b]
    for x, y in zip(a, b):
        if x.suffix == ".exr":
            ia, ib = read_rgba(x), read_rgba(y)
            assert ia.shape == ib.shape and np.abs(ia).max() > 0
            np.testing.assert_allclose(ia, ib, rtol=0, atol=atol)


def _written(folder: Path, stem: str) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.name.startswith(stem + "."))


def test_merged_parts_equal_the_replay_of_a_dof_shot(garden, tmp_path, n=3):
    parts = _parts(garden, n, tmp_path, "--backend", "cpu")
    assert main(["merge", *map(str, reversed(parts)), "-q", "-o", str(tmp_path / "merged.exr")]) == 0
    assert main(["replay", str(garden), "--backend", "cpu", "--tolerance", "0", "-q",
                 "-o", str(tmp_path / "whole.exr")]) == 0
    _same_files(_written(tmp_path, "merged"), _written(tmp_path, "whole"))
    merged, whole = _header(tmp_path / "merged.exr"), _header(tmp_path / "whole.exr")
    assert set(whole) <= set(merged) and merged["minwarp:parts"] == str(n)
    for key in ("minwarp:plan", "minwarp:samples", "minwarp:frame", "minwarp:guard_band", "minwarp:alpha",
                "minwarp:output", "worldToNDC", "Software"):
        assert merged[key] == whole[key], key
    assert (tmp_path / "merged.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["stereo", "lightfield", "upsample"])
def test_merged_parts_equal_the_replay_of_several_outputs_over_frames(several, tmp_path, kind):
    plan = several[kind]
    for i in (1, 2):
        assert main(["replay", str(plan), "--frames", "2-3", "--part", f"{i}/2", "--backend", "cpu", "-q",
                     "-o", str(tmp_path / f"parts/shot.####.part{i}.exr")]) == 0
    assert sorted(p.name for p in (tmp_path / "parts").iterdir()) == [
        "shot.0002.part1.exr", "shot.0002.part2.exr", "shot.0003.part1.exr", "shot.0003.part2.exr"]
    assert main(["merge", str(tmp_path / "parts/shot.####.part1.exr"), str(tmp_path / "parts/shot.####.part2.exr"),
                 "--frames", "2-3", "-q", "-o", str(tmp_path / "m/merged.####.exr")]) == 0
    assert main(["replay", str(plan), "--frames", "2-3", "--backend", "cpu", "--tolerance", "0", "-q",
                 "-o", str(tmp_path / "w/whole.####.exr")]) == 0
    merged, whole = sorted((tmp_path / "m").iterdir()), sorted((tmp_path / "w").iterdir())
    assert len(merged) >= 4  # two frames, each several images (views, sub-frames) and previews
    _same_files(merged, whole)


def test_gl_parts_merge_to_the_gl_replay(garden, tmp_path):
    from gpu.context import create_context
    from usd_plugin.errors import MinwarpError

    try:
        create_context().release()
    except MinwarpError as err:
        pytest.skip(f"no GL context: {err}")
    parts = _parts(garden, 2, tmp_path, "--backend", "gl")
    assert main(["merge", *map(str, parts), "-q", "-o", str(tmp_path / "merged.exr")]) == 0
    assert main(["replay", str(garden), "--backend", "gl", "--tolerance", "0", "-q",
                 "-o", str(tmp_path / "whole.exr")]) == 0
    _same_files(_written(tmp_path, "merged"), _written(tmp_path, "whole"))
    assert _header(tmp_path / "merged.exr")["minwarp:backend"] == "gl"


def test_merge_refuses_what_does_not_add_up(garden, several, tmp_path, capsys):
    a = _parts(garden, 3, tmp_path / "a", "--backend", "cpu")
    (tmp_path / "b").mkdir()
    other = tmp_path / "b" / "other.exr"
    assert main(["replay", str(several["stereo"]).replace("####", "0002"), "--part", "2/3", "--backend", "cpu", "-q",
                 "-o", str(other)]) == 0
    four = tmp_path / "b" / "four.0012.exr"  # a frame token takes the plan's shot frame
    assert main(["replay", str(garden), "--part", "3/4", "--backend", "cpu", "-q",
                 "-o", str(tmp_path / "b" / "four.####.exr")]) == 0
    assert four.is_file()
    not_a_part = tmp_path / "b" / "image.exr"
    assert main(["replay", str(garden), "--backend", "cpu", "-q", "-o", str(not_a_part)]) == 0
    capsys.readouterr()
    out = tmp_path / "c" / "m.exr"
    cases = [
        ([a[0], other, a[2]], "another plan"),
        ([a[0], a[2]], "part 2/3 of"),
        ([a[0], a[1], a[1], a[2]], "part 2/3 again"),
        ([a[0], a[1], four], "split the plan differently"),
        ([a[0], a[1], a[2], not_a_part], "image.exr"),
        ([a[0], a[1], tmp_path / "nope.exr"], "nope.exr: no such file"),
    ]
    for files, message in cases:
        assert main(["merge", *map(str, files), "-o", str(out)]) == 2, message
        err = capsys.readouterr().err.strip()
        assert message in err and len(err.splitlines()) == 1, err
        assert not out.parent.exists() or not any(out.parent.iterdir())


def test_part_refuses_a_stop_rule_and_a_bad_part(garden, tmp_path, capsys):
    out = tmp_path / "p.exr"
    assert main(["replay", str(garden), "--part", "1/2", "--tolerance", "0.01", "-o", str(out)]) == 2
    assert "--tolerance" in capsys.readouterr().err and not out.exists()
    assert main(["replay", str(garden), "--part", "3/2", "-o", str(out)]) == 2
    assert "--part 3/2" in capsys.readouterr().err and not out.exists()
