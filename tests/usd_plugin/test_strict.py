"""``--strict`` (issue 19, "Strictness"): a missing sublayer, reference, payload or texture file
is one line naming the stage and the asset (exit 2) instead of a warning, for farms that must
not render a broken shot. Without it they stay warnings (test_scene.py, test_materials.py).
"""

from __future__ import annotations

import pytest

from tests.tools.test_scene_input import _shot
from tests.usd_plugin.stages import add_camera, new_stage, write_layer
from tests.usd_plugin.test_materials import _textured
from tools.cli import main
from usd_plugin.errors import MinwarpError
from usd_plugin.loading import is_strict, strict_loading
from usd_plugin.scene import Scene

_BODY = """
def Xform "World"
{
    def Camera "Cam"
    {
        double3 xformOp:translate = (0, 0, 10)
        uniform token[] xformOpOrder = ["xformOp:translate"]
    }
    def Mesh "Quad"
    {
        int[] faceVertexCounts = [3]
        int[] faceVertexIndices = [0, 1, 2]
        point3f[] points = [(0, 0, 0), (1, 0, 0), (0, 1, 0)]
    }
%s
}
"""

BROKEN = {
    "sublayer": ("(\n    subLayers = [@./gone_sublayer.usda@]\n)\n", ""),
    "reference": ("", '    def "Ref" (prepend references = @./gone_reference.usda@)\n    {\n    }'),
    "payload": ("", '    def "Pay" (prepend payload = @./gone_payload.usda@)\n    {\n    }'),
}


def _broken(tmp_path, kind):
    header, prim = BROKEN[kind]
    return write_layer(tmp_path / "shot.usda", header + _BODY % prim)


@pytest.mark.parametrize("kind", sorted(BROKEN))
def test_strict_refuses_a_missing_composition_arc_naming_stage_and_asset(tmp_path, kind):
    root = _broken(tmp_path, kind)
    assert [w for w in Scene.open(root).warnings if f"gone_{kind}.usda" in w]  # lenient: a warning
    with pytest.raises(MinwarpError) as err:
        Scene.open(root, strict=True)
    msg = str(err.value)
    assert msg.startswith(f"{root}: --strict: ") and f"gone_{kind}.usda" in msg and "\n" not in msg
    if kind != "sublayer":
        assert f"/World/{kind[:3].title()}" in msg  # the prim that introduces the arc


def test_strict_refuses_a_missing_texture_naming_file_and_shader(tmp_path):
    stage = new_stage()
    add_camera(stage)
    _textured(stage, tmp_path / "nowhere.png")
    assert [w for w in Scene(stage).warnings if "nowhere.png" in w]
    with pytest.raises(MinwarpError, match=r"^--strict: texture file '.*nowhere\.png' of /World/Mat/Tex is missing$"):
        Scene(stage, strict=True)


def test_strict_loading_block_is_the_default_for_strict_none_and_ends_with_it(tmp_path):
    root = _broken(tmp_path, "reference")
    assert not is_strict()
    with strict_loading():
        assert is_strict() and not is_strict(False)
        with pytest.raises(MinwarpError, match="gone_reference.usda"):
            Scene.open(root)
        assert Scene.open(root, strict=False).warnings
    assert not is_strict()
    Scene.open(root)


def test_a_complete_stage_loads_strictly(tmp_path):
    path = _shot(tmp_path / "ok.usda")
    assert Scene.open(path, strict=True).snapshot(1.0).triangle_count == 2


@pytest.mark.parametrize("verb", ["ldi", "reference", "render"])
def test_cli_strict_is_one_line_exit_2_and_no_output(tmp_path, capsys, verb):
    root = _broken(tmp_path, "payload")
    out = tmp_path / "o.exr"
    argv = [verb, str(root), "--res", "8x8", "--shading", "albedo", "-o", str(out)]
    argv += ["--spp", "1"] if verb == "reference" else []
    assert main(argv + ["--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"minwarp: {root}: --strict: ") and "gone_payload.usda" in err[0], err
    assert list(tmp_path.glob("o*")) == []
    # the same process without --strict: a warning and an image (strictness does not leak)
    assert main(argv) == 0
    assert "gone_payload.usda" in capsys.readouterr().err
    assert out.is_file()
