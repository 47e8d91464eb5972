"""Scene facade: opening, load-time warnings, traversal rules, instancing, object ids."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, Vt

from tests.usd_plugin.stages import add_camera, add_quad, new_stage, scene_of, write_layer
from usd_plugin.errors import MinwarpError, SceneError
from usd_plugin.scene import Scene


def test_missing_directory_or_garbage_file_raises_one_line_naming_it(tmp_path):
    for path in (tmp_path / "absent.usda", tmp_path):
        with pytest.raises(MinwarpError, match=str(path)):
            Scene.open(path)
    junk = tmp_path / "junk.usda"
    junk.write_text("this is not usd {{{")
    with pytest.raises(MinwarpError) as err:
        Scene.open(junk)
    assert str(junk) in str(err.value) and "\n" not in str(err.value)


def test_missing_sublayer_reference_and_payload_are_warnings(tmp_path):
    root = write_layer(tmp_path / "shot.usda", """(
    subLayers = [@./gone_sublayer.usda@]
)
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
    def "Ref" (prepend references = @./gone_reference.usda@)
    {
    }
    def "Pay" (prepend payload = @./gone_payload.usda@)
    {
    }
}
""")
    scene = Scene.open(root)
    assert scene.path == root
    for name in ("gone_sublayer.usda", "gone_reference.usda", "gone_payload.usda"):
        assert [w for w in scene.warnings if name in w], (name, scene.warnings)
    assert all("\n" not in w for w in scene.warnings)
    snap = scene.snapshot(1.0)
    assert snap.triangle_count == 1
    assert snap.warnings == tuple(scene.warnings)


def test_no_renderable_geometry_raises_naming_the_stage(tmp_path):
    root = write_layer(tmp_path / "empty.usda", 'def Xform "World"\n{\n    def Camera "Cam"\n    {\n    }\n}\n')
    with pytest.raises(SceneError, match=rf"{root}: no renderable geometry"):
        Scene.open(root).snapshot(0.0)


def test_invisible_guide_and_proxy_prims_are_dropped_render_purpose_kept():
    stage = new_stage()
    add_camera(stage)
    add_quad(stage, "/World/Visible")
    add_quad(stage, "/World/Hidden").CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    add_quad(stage, "/World/Guide").CreatePurposeAttr(UsdGeom.Tokens.guide)
    add_quad(stage, "/World/Proxy").CreatePurposeAttr(UsdGeom.Tokens.proxy)
    add_quad(stage, "/World/Render").CreatePurposeAttr(UsdGeom.Tokens.render)
    group = UsdGeom.Xform.Define(stage, "/World/GuideGroup")
    group.CreatePurposeAttr(UsdGeom.Tokens.guide)
    add_quad(stage, "/World/GuideGroup/Child")
    blink = add_quad(stage, "/World/Blink")
    blink.GetVisibilityAttr().Set(UsdGeom.Tokens.inherited, 1.0)
    blink.GetVisibilityAttr().Set(UsdGeom.Tokens.invisible, 2.0)
    scene = scene_of(stage)
    at1 = scene.snapshot(1.0)
    assert [m.prim_path for m in at1.meshes] == ["/World/Visible", "/World/Render", "/World/Blink"]
    at2 = scene.snapshot(2.0)
    assert [m.prim_path for m in at2.meshes] == ["/World/Visible", "/World/Render"]
    # ids are assigned once, in traversal order, and survive visibility changes
    ids1 = {m.prim_path: m.object_id for m in at1.meshes}
    ids2 = {m.prim_path: m.object_id for m in at2.meshes}
    assert ids2.items() <= ids1.items()
    assert scene.has_motion(1.0, 2.0) is True  # an item vanished


def _instancer(stage, positions, proto_indices=None, path="/World/Inst"):
    inst = UsdGeom.PointInstancer.Define(stage, path)
    UsdGeom.Cube.Define(stage, path + "/Protos/Box").CreateSizeAttr(1.0)
    ball = UsdGeom.Sphere.Define(stage, path + "/Protos/Ball")
    ball.CreateRadiusAttr(0.25)
    inst.CreatePrototypesRel().SetTargets([Sdf.Path(path + "/Protos/Box"),
                                           Sdf.Path(path + "/Protos/Ball")])
    inst.CreatePositionsAttr(Vt.Vec3fArray([Gf.Vec3f(*p) for p in positions]))
    inst.CreateProtoIndicesAttr(Vt.IntArray(proto_indices or [0] * len(positions)))
    return inst


def test_point_instancer_gives_one_item_per_instance_at_its_position():
    stage = new_stage()
    add_camera(stage)
    positions = [(0, 0, 0), (5, 0, 0), (0, 7, -2)]
    inst = _instancer(stage, positions)
    inst.AddTranslateOp().Set(Gf.Vec3d(1, 1, 1))
    snap = scene_of(stage).snapshot(1.0)
    assert [m.prim_path for m in snap.meshes] == [
        f"/World/Inst/Protos/Box[instance {k}]" for k in range(3)]
    centres = np.array([m.points.mean(axis=0) for m in snap.meshes])
    assert np.allclose(centres, np.array(positions) + 1.0, atol=1e-12)
    assert len({m.object_id for m in snap.meshes}) == 3
    assert all(m.triangle_count == 12 for m in snap.meshes)


def test_point_instancer_honours_proto_indices_invisible_and_inactive_ids():
    stage = new_stage()
    add_camera(stage)
    inst = _instancer(stage, [(0, 0, 0), (2, 0, 0), (4, 0, 0), (6, 0, 0)], [0, 1, 0, 1])
    inst.CreateInvisibleIdsAttr(Vt.Int64Array([2]))
    inst.DeactivateId(3)
    snap = scene_of(stage).snapshot(1.0)
    assert [m.prim_path for m in snap.meshes] == [
        "/World/Inst/Protos/Box[instance 0]", "/World/Inst/Protos/Ball[instance 1]"]
    assert np.allclose(snap.meshes[1].points.mean(axis=0), (2, 0, 0), atol=1e-9)


def test_point_instancer_gaining_instances_raises_naming_proto_indices():
    stage = new_stage()
    add_camera(stage)
    inst = _instancer(stage, [(0, 0, 0)])
    inst.GetProtoIndicesAttr().Set(Vt.IntArray([0]), 1.0)
    inst.GetProtoIndicesAttr().Set(Vt.IntArray([0, 0]), 2.0)
    inst.GetPositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0), Gf.Vec3f(1)]), 2.0)
    scene = scene_of(stage)
    with pytest.raises(SceneError, match=r"/World/Inst\.protoIndices"):
        scene.snapshot(2.0)


def test_native_instances_are_expanded_through_instance_proxies():
    stage = new_stage()
    add_camera(stage)
    add_quad(stage, "/Proto/Quad")
    stage.GetPrimAtPath("/Proto").SetSpecifier(Sdf.SpecifierClass)
    for name, x in (("A", 0.0), ("B", 3.0)):
        prim = stage.DefinePrim(f"/World/{name}", "Xform")
        prim.GetInherits().AddInherit("/Proto")
        prim.SetInstanceable(True)
        UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
    snap = scene_of(stage).snapshot(1.0)
    assert [m.prim_path for m in snap.meshes] == ["/World/A/Quad", "/World/B/Quad"]
    assert np.allclose(snap.meshes[1].points.mean(axis=0) - snap.meshes[0].points.mean(axis=0),
                       (3, 0, 0))


def test_unsupported_gprims_are_skipped_with_a_warning():
    stage = new_stage()
    add_camera(stage)
    add_quad(stage)
    UsdGeom.BasisCurves.Define(stage, "/World/Hair")
    scene = scene_of(stage)
    assert [m.prim_path for m in scene.snapshot(1.0).meshes] == ["/World/Quad"]
    assert [w for w in scene.warnings if "/World/Hair" in w and "BasisCurves" in w]


def test_snapshot_metadata_comes_from_the_stage():
    stage = new_stage(up="Z", tcps=30.0, start=3.0, end=9.0)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    add_camera(stage)
    add_quad(stage)
    scene = scene_of(stage)
    assert (scene.time_codes_per_second, scene.start_time_code, scene.end_time_code) == (30, 3, 9)
    snap = scene.snapshot(4.5)
    assert (snap.time, snap.up_axis, snap.meters_per_unit) == (4.5, "Z", 0.01)
    assert scene.cameras == ["/World/Cam"]
    assert isinstance(scene.stage, Usd.Stage)


def test_point_instancer_positions_samples_move_instances_and_count_as_motion():
    stage = new_stage()
    add_camera(stage)
    inst = _instancer(stage, [(0, 0, 0), (5, 0, 0)])
    inst.GetPositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(5, 0, 0)]), 1.0)
    inst.GetPositionsAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0, 2, 0), Gf.Vec3f(5, 0, 0)]), 2.0)
    scene = scene_of(stage)
    assert scene.has_motion(1.0, 2.0) is True
    assert scene.has_motion(2.0, 3.0) is False  # held after the last sample
    a, b = scene.snapshot(1.0), scene.snapshot(1.5)
    assert [m.object_id for m in a.meshes] == [m.object_id for m in b.meshes]
    assert np.allclose(b.meshes[0].points.mean(axis=0), (0, 1, 0), atol=1e-6)
    assert np.allclose(b.meshes[1].points, a.meshes[1].points)
