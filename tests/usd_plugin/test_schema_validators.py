"""UsdValidation validators of the minwarp schema: a good layer passes, each corruption is named."""

from __future__ import annotations

import shutil

import pytest

import flowschema  # noqa: F401  (registers the schema before any stage is opened)
from flowschema import exr_io, usd_io
from tests.flowschema.test_usd_io import K, MIXED, write_sample
from usd_plugin import validators
from usd_plugin.validators import validate

NAMES = ["SchemaVersion", "PlanShapes", "FlowShapes", "SideCars", "LdiLayerAppliesTo"]


def edit(path, fn):
    """Apply ``fn(stage)`` to the layer at ``path`` and save it."""
    from pxr import Sdf, Usd

    layer = Sdf.Layer.FindOrOpen(str(path))
    fn(Usd.Stage.Open(layer))
    layer.Save()


def set_attr(prim_path, name, value):
    return lambda stage: stage.GetPrimAtPath(prim_path).GetAttribute(name).Set(value)


@pytest.fixture
def flow_file(tmp_path):
    return write_sample(tmp_path)[0]


def test_validators_are_registered_with_usd_validation():
    from pxr import UsdValidation

    validators.register_validators()
    registry = UsdValidation.ValidationRegistry()
    for name in NAMES:
        assert registry.HasValidator(f"minwarp:{name}"), name
    names = {m.name for m in registry.GetValidatorMetadataForKeyword("minwarp")}
    assert names == {f"minwarp:{n}" for n in NAMES}
    assert validators.register_validators() == validators.register_validators()


@pytest.fixture
def mixed_file(tmp_path):
    """Two surface flow layers and one shadow flow layer."""
    return write_sample(tmp_path, sources=MIXED)[0]


def test_written_files_are_valid(flow_file, mixed_file):
    assert validate(flow_file) == []
    assert validate(usd_io.package_usdz(flow_file)) == []  # side-cars read from inside the package
    assert validate(mixed_file) == []
    assert validate(usd_io.package_usdz(mixed_file)) == []


SOURCES = "/MinwarpPlan/FlowModel.minwarp:flow:layerSources"


@pytest.mark.parametrize("bad, problem", [
    ("shadow:0:2", "entry 2 'shadow:0:2': light 2 out of range (the LDI has 2 lights)"),
    ("shadow:2:0", "entry 2 'shadow:2:0': LDI layer 2 out of range (the LDI has 2 layers)"),
    ("shadow:0", "entry 2: 'shadow:0' is not 'surface:<k>' or 'shadow:<k>:<light>'"),
    ("surface:1", "entry 2 'surface:1' repeats entry 1"),
])
def test_hand_corrupted_layer_sources_are_caught(mixed_file, bad, problem):
    edit(mixed_file, set_attr("/MinwarpPlan/FlowModel", "minwarp:flow:layerSources", ["surface:0", "surface:1", bad]))
    mismatch = (f"{mixed_file}: /MinwarpPlan/FlowModel.minwarp:flow:file: side-car holds flow layers {list(MIXED)}, "
                f"minwarp:flow:layerSources says {['surface:0', 'surface:1', bad]}")
    assert validate(mixed_file) == [mismatch, f"{mixed_file}: {SOURCES} {problem}"]


def test_layer_sources_must_be_authored_and_cover_the_side_car(mixed_file):
    edit(mixed_file, lambda stage: stage.GetPrimAtPath("/MinwarpPlan/FlowModel").GetAttribute(
        "minwarp:flow:layerSources").Clear())
    msgs = validate(mixed_file)
    assert f"{mixed_file}: {SOURCES} is not authored" in msgs
    edit(mixed_file, set_attr("/MinwarpPlan/FlowModel", "minwarp:flow:layerSources", ["surface:0", "surface:1"]))
    assert f"{mixed_file}: /MinwarpPlan/FlowModel.minwarp:flow:file: side-car has parts ['flow2'] beyond the 2 " \
           f"of layerSources" in validate(mixed_file)


def _rewrite_flow_side_car(path, fn):
    side = path.parent / "flow.flow.exr"
    parts, meta = exr_io.read_parts(side)
    parts, meta = fn(parts, meta)
    exr_io.write_parts(side, parts, meta)


def test_flow_side_car_missing_pilot_channel_or_part_is_caught(mixed_file):
    def drop_channel(parts, meta):
        del dict(parts)["flow2"][f"pilot{K - 1}.Z"]
        return parts, meta

    _rewrite_flow_side_car(mixed_file, drop_channel)
    where = f"{mixed_file}: /MinwarpPlan/FlowModel.minwarp:flow:file"
    assert validate(mixed_file) == [f"{where}: part flow2 lacks channels ['pilot{K - 1}.Z']"]
    _rewrite_flow_side_car(mixed_file, lambda parts, meta: (parts[:2], meta))
    assert validate(mixed_file) == [f"{where}: side-car has no part 'flow2' (layerSources entry 2)"]
    _rewrite_flow_side_car(mixed_file, lambda parts, meta: (parts, {**meta, "pilots": K + 1}))
    assert f"{where}: side-car holds {K + 1} pilots, minwarp:flow:pilotCount is {K}" in validate(mixed_file)


def test_pilot_count_mismatch_is_caught(flow_file):
    edit(flow_file, set_attr("/MinwarpPlan/FlowModel", "minwarp:flow:pilots", [0.0] * 4))
    assert validate(flow_file) == [
        f"{flow_file}: /MinwarpPlan/FlowModel.minwarp:flow:pilots has 4 entries, expected 15 (pilotCount x n_d)"]


def test_future_schema_version_is_named(flow_file):
    edit(flow_file, set_attr("/MinwarpPlan", "minwarp:schemaVersion", 2))
    assert validate(flow_file) == [
        f"{flow_file}: /MinwarpPlan.minwarp:schemaVersion is 2, newer than this minwarp supports (1); upgrade minwarp"]


def test_domain_and_light_lengths_are_checked(flow_file):
    from pxr import Gf

    edit(flow_file, set_attr("/MinwarpPlan", "minwarp:domain:ranges", [Gf.Vec2d(-1, 1)]))
    edit(flow_file, set_attr("/MinwarpPlan", "minwarp:lights:kinds", ["rect"]))
    msgs = validate(flow_file)
    assert f"{flow_file}: /MinwarpPlan.minwarp:domain:ranges has 1 entries, expected 3 (n_d)" in msgs
    assert f"{flow_file}: /MinwarpPlan.minwarp:lights:kinds has 1 entries, expected 2 (lights:paths)" in msgs


def test_missing_and_unreadable_side_cars_are_named(flow_file):
    (flow_file.parent / "flow.ldi.exr").unlink()
    (flow_file.parent / "flow.flow.exr").write_bytes(b"garbage")
    assert validate(flow_file) == [
        f"{flow_file}: /MinwarpPlan.minwarp:ldiLayer:layer0:file: side-car './flow.ldi.exr' not found",
        f"{flow_file}: /MinwarpPlan.minwarp:ldiLayer:layer1:file: side-car './flow.ldi.exr' not found",
        f"{flow_file}: /MinwarpPlan/FlowModel.minwarp:flow:file: side-car './flow.flow.exr' is not an OpenEXR file",
    ]


def test_ldi_file_as_flow_side_car_is_caught(flow_file):
    shutil.copy(flow_file.parent / "flow.ldi.exr", flow_file.parent / "flow.flow.exr")
    assert validate(flow_file) == [
        f"{flow_file}: /MinwarpPlan/FlowModel.minwarp:flow:file: side-car is not a minwarp flow side-car "
        f"(format 'minwarp.ldi', expected 'minwarp.flow')"]


def test_old_rbf_poly_layout_is_caught(flow_file):
    """A side-car in the pre-cardinal layout (layer<k> parts, rbf<i>/poly<j> channels) is rejected."""
    def old(parts, meta):
        renamed = [(name.replace("flow", "layer"), {c.replace("pilot", "rbf"): v for c, v in ch.items()})
                   for name, ch in parts]
        return renamed, meta

    _rewrite_flow_side_car(flow_file, old)
    where = f"{flow_file}: /MinwarpPlan/FlowModel.minwarp:flow:file"
    assert validate(flow_file) == [
        f"{where}: side-car has no part 'flow0' (layerSources entry 0)",
        f"{where}: side-car has no part 'flow1' (layerSources entry 1)",
        f"{where}: side-car has parts ['layer0', 'layer1'] beyond the 2 of layerSources",
    ]


def test_ldi_layer_api_only_on_plan_prims(flow_file):
    from pxr import Usd

    def add(stage: Usd.Stage):
        x = stage.DefinePrim("/Other", "Xform")
        x.ApplyAPI("MinwarpLdiLayerAPI_1", "layer0")
        stage.GetPrimAtPath("/MinwarpPlan").ApplyAPI("MinwarpLdiLayerAPI_1", "top")

    edit(flow_file, add)
    msgs = validate(flow_file)
    assert f"{flow_file}: /Other is a Xform; MinwarpLdiLayerAPI_1 can only apply to MinwarpPlan_1" in msgs
    assert f"{flow_file}: /MinwarpPlan has MinwarpLdiLayerAPI_1:top: instance names must be layer<k>" in msgs


def _plan_values(n_s=4):
    """Consistent plan arrays for n_s = 4 samples, n_d = 3, a 16x12 image with 8-pixel tiles."""
    return {
        "minwarp:contents": "plan", "minwarp:plan:p": 1.0, "minwarp:plan:b": [2.0, 1.5, 1.5],
        "minwarp:plan:sampleCount": n_s, "minwarp:plan:samples": [0.0] * 3 + [0.5] * 9,
        "minwarp:plan:treeParent": [0, 0, 1], "minwarp:plan:treeChild": [1, 2, 3], "minwarp:plan:order": [0, 1, 3, 2],
        "minwarp:plan:stackPops": [0, 0, 0, 2], "minwarp:plan:stackPushes": [1, 1, 0, 0],
        "minwarp:plan:tileSize": 8, "minwarp:plan:clusterCount": 2, "minwarp:plan:tileClusters": [0, 1, -1, 0],
        "minwarp:plan:clusterBounds": [1.0] * 6, "minwarp:plan:clusterUpdates": [1, 1, 0, 1, 1, 0, 0, 1],
        "minwarp:plan:aggregation:indptr": [0, 1, 2, 3, 4], "minwarp:plan:aggregation:indices": [0, 0, 0, 0],
        "minwarp:plan:aggregation:values": [0.25] * 4, "minwarp:outputs:names": ["beauty"],
        "minwarp:outputs:kinds": ["single"], "minwarp:outputs:params": ["{}"],
        "minwarp:plan:stages": ["bounds", "tree"], "minwarp:plan:stageSeconds": [0.01, 0.02],
    }


def test_plan_array_shapes_are_checked(flow_file):
    def author(values):
        def fn(stage):
            for k, v in values.items():
                assert stage.GetPrimAtPath("/MinwarpPlan").GetAttribute(k).Set(v), k
        return fn

    edit(flow_file, author(_plan_values()))
    assert validate(flow_file) == []
    edit(flow_file, author({
        "minwarp:plan:order": [0, 1, 2], "minwarp:plan:tileClusters": [0, 5, -1, 0],
        "minwarp:plan:aggregation:indptr": [0, 1, 2, 3, 3], "minwarp:plan:tileSize": 4,
    }))
    msgs = validate(flow_file)
    pre = f"{flow_file}: /MinwarpPlan.minwarp:plan:"
    assert f"{pre}order has 3 entries, expected 4 (n_s)" in msgs
    assert f"{pre}tileClusters has 4 entries, expected 12 (tiles of minwarp:plan:tileSize)" in msgs
    assert f"{pre}tileClusters has values outside [-1, 2)" in msgs
    assert f"{pre}aggregation:indptr is not a CSR row index for 4 entries" in msgs


def test_unusable_files_give_one_message(tmp_path):
    bad = tmp_path / "bad.usdc"
    bad.write_bytes(b"not usd at all")
    (msg,) = validate(bad)
    assert msg.startswith(f"{bad}: not a readable USD layer")
    other = tmp_path / "other.usda"
    other.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\ndef Xform "World"\n{\n}\n')
    assert validate(other) == [f"{other}: default prim is not a MinwarpPlan_1"]
    assert validate(tmp_path / "nope.usdc") == [f"{tmp_path / 'nope.usdc'}: no such file"]
