"""Plan layers (flow.usdc + EXR side-cars): round trips, stock-USD reads, atomicity, usdz, errors."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

import flowschema  # noqa: F401  (registers the schema before any stage is opened)
from flowschema import exr_io, usd_io
from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from usd_plugin.errors import MinwarpError
from usd_plugin.snapshot import CameraState

REPO = Path(__file__).resolve().parents[2]
L, H, W, N_LIGHTS, K, N_D = 2, 12, 16, 2, 5, 3
HALF_RTOL, HALF_ATOL = 2.0**-11, 2.0**-24  # half: 11-bit mantissa; smallest subnormal step
#: two surface flow layers and one shadow flow layer (LDI layer 0's visibility of light 1)
MIXED = ("surface:0", "surface:1", "shadow:0:1")


def make_ldi(seed: int = 0) -> Ldi:
    """A 16x12 LDI with 2 layers and 2 lights; layer 1 is half empty."""
    rng = np.random.default_rng(seed)
    f = lambda *shape: rng.random((L, H, W, *shape), dtype=np.float32)  # noqa: E731
    obj = rng.integers(0, 3, (L, H, W)).astype(np.int32)
    obj[1, :, : W // 2] = -1
    empty = obj < 0
    depth = (1.0 + 10.0 * rng.random((L, H, W))).astype(np.float32)
    depth[empty] = np.inf
    prim = np.where(empty, -1, rng.integers(0, 100, (L, H, W))).astype(np.int32)
    m = np.eye(4)
    m[:3, 3] = (0.0, 1.0, 10.0)
    cam = CameraState("/World/Camera", m, 5.0, 3.6, 2.7, f_stop=2.8, focus_distance=9.5,
                      shutter_open=-0.25, shutter_close=0.25)
    return Ldi(
        color=f(3), depth=depth, position=f(3), normal=f(3), albedo=f(3), object_id=obj, prim_id=prim,
        bary=f(2), irradiance=f(N_LIGHTS, 3), visibility=f(N_LIGHTS), camera=cam, time=1001.0, frame=1001.0,
        light_paths=("/World/Key", "/World/Fill"), light_kinds=("rect", "sphere"),
        object_paths=("/World/A", "/World/B", "/World/C"), shading="lit", scene_path="shot.usda", extra={"seed": 3},
    )


def make_flow(seed: int = 1, scale: float = 50.0, sources: tuple[str, ...] = ()) -> FlowModel:
    """K = 5 pilots over (time, lens_u, lens_v), degree-1 polynomial, seeded pilot offsets (cardinal
    form: pilot 0 is s = 0, so its offset is 0); one flow layer per source (default: per LDI layer)."""
    rng = np.random.default_rng(seed)
    f = len(sources) or L
    why = "no area light -> no light dimensions"
    domain = SampleDomain(("time", "lens_u", "lens_v"), (-1.0, -1.0, -1.0), (1.0, 1.0, 0.75),
                          (("light_u", why), ("light_v", why)))
    pilots = rng.uniform(-1, 1, (K, N_D))
    pilots[0] = 0.0
    root = np.stack([*np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5), np.full((H, W), 4.0)], -1)
    root = np.broadcast_to(root, (f, H, W, 3)).astype(np.float32).copy()
    root[..., 2] += np.arange(f, dtype=np.float32)[:, None, None]  # layers differ
    weights = (scale * rng.standard_normal((f, H, W, K, 3))).astype(np.float32)
    weights[..., 0, :] = 0.0
    return FlowModel(domain=domain, pilots=pilots, root=root, weights=weights, valid=rng.random((f, H, W)) > 0.2,
                     kernel_scale=2.0 * N_D, poly_degree=1, condition_number=123.25, layer_sources=sources)


def write_sample(tmp_path: Path, precision: str = "float", name: str = "plans/flow.usdc", sources=()):
    """(layer path, scene path, ldi, flow): a scene at tmp/shot.usda and the layer in tmp/plans."""
    scene = tmp_path / "shot.usda"
    if not scene.exists():
        scene.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\n\ndef Xform "World"\n{\n}\n')
    ldi, flow = make_ldi(), make_flow(sources=sources)
    out = usd_io.write_flow(tmp_path / name, ldi, flow, scene, precision=precision)
    return out, scene, ldi, flow


def assert_ldi_equal(a: Ldi, b: Ldi) -> None:
    for name in ("color", "depth", "position", "normal", "albedo", "object_id", "prim_id", "bary",
                 "irradiance", "visibility"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert getattr(a, name).dtype == getattr(b, name).dtype, name
    for name in ("time", "frame", "light_paths", "light_kinds", "object_paths", "shading", "extra"):
        assert getattr(a, name) == getattr(b, name), name
    np.testing.assert_array_equal(a.camera.world_from_camera, b.camera.world_from_camera)
    assert astuple_without_matrix(a.camera) == astuple_without_matrix(b.camera)


def astuple_without_matrix(cam: CameraState) -> tuple:
    return tuple(getattr(cam, f.name) for f in dataclasses.fields(cam) if f.name != "world_from_camera")


def test_float_round_trip_is_exact(tmp_path):
    path, scene, ldi, flow = write_sample(tmp_path, "float")
    ldi2, flow2, meta = usd_io.read_flow(path)
    assert_ldi_equal(ldi, ldi2)
    assert ldi2.scene_path == str(scene)
    assert flow2.domain == flow.domain
    for name in ("pilots", "root", "weights", "valid"):
        np.testing.assert_array_equal(getattr(flow, name), getattr(flow2, name), err_msg=name)
        assert getattr(flow2, name).dtype == getattr(flow, name).dtype, name
    assert (flow2.kernel_scale, flow2.poly_degree, flow2.condition_number, flow2.kernel) == (
        flow.kernel_scale, flow.poly_degree, flow.condition_number, flow.kernel)
    assert flow2.layer_sources == flow.layer_sources == ("surface:0", "surface:1")
    assert meta["precision"] == "float" and meta["flow_layers"] == ["surface:0", "surface:1"]
    s = np.array([0.3, -0.2, 0.5])
    np.testing.assert_array_equal(flow.evaluate(s), flow2.evaluate(s))


def test_half_round_trip_within_half_precision(tmp_path):
    path, _, ldi, flow = write_sample(tmp_path, "half")
    ldi2, flow2, meta = usd_io.read_flow(path)
    assert_ldi_equal(ldi, ldi2)  # the LDI is always stored float
    np.testing.assert_array_equal(flow.root, flow2.root)  # the root flow is always float
    np.testing.assert_allclose(flow2.weights, flow.weights, rtol=HALF_RTOL, atol=HALF_ATOL)
    assert not np.array_equal(flow2.weights, flow.weights)
    assert meta["precision"] == "half"
    parts, side_meta = exr_io.read_parts(path.parent / "flow.flow.exr")
    assert [n for n, _ in parts] == ["flow0", "flow1"]
    ch = dict(parts)["flow0"]
    assert ch["pilot0.X"].dtype == np.float16 and ch["root.X"].dtype == np.float32 and ch["valid"].dtype == np.uint32
    assert sorted(ch) == sorted(["root.X", "root.Y", "root.Z", "valid"]
                                + [f"pilot{i}.{c}" for i in range(K) for c in "XYZ"])  # no poly channels
    cid = side_meta.pop(usd_io.CONTENT_ID)
    assert side_meta == {"format": "minwarp.flow", "version": 1, "pilots": K, "precision": "half",
                         "layer_sources": ["surface:0", "surface:1"]}
    assert exr_io.read_parts(path.parent / "flow.ldi.exr")[1][usd_io.CONTENT_ID] == cid


@pytest.mark.parametrize("precision", ["float", "half"])
def test_surface_and_shadow_flow_layers_round_trip(tmp_path, precision):
    """F = 3 flow layers over an L = 2 LDI: two surface layers and one shadow layer."""
    path, _, ldi, flow = write_sample(tmp_path, precision, sources=MIXED)
    assert flow.weights.shape == (3, H, W, K, 3) and flow.n_layers == 3 > ldi.layer_count
    ldi2, flow2, meta = usd_io.read_flow(path)
    assert_ldi_equal(ldi, ldi2)
    assert flow2.layer_sources == MIXED and meta["flow_layers"] == list(MIXED)
    assert usd_io.info(path)["flow_layers"] == list(MIXED)
    np.testing.assert_array_equal(flow.root, flow2.root)
    np.testing.assert_array_equal(flow.valid, flow2.valid)
    np.testing.assert_array_equal(flow.pilots, flow2.pilots)
    if precision == "float":
        np.testing.assert_array_equal(flow.weights, flow2.weights)
        s = np.array([0.3, -0.2, 0.5])
        np.testing.assert_array_equal(flow.evaluate(s), flow2.evaluate(s))
    else:
        np.testing.assert_allclose(flow2.weights, flow.weights, rtol=HALF_RTOL, atol=HALF_ATOL)
    # the offsets stay in the side-car's precision in memory (half: exactly what the file holds)
    assert flow2.weights.dtype == (np.float32 if precision == "float" else np.float16)
    parts, side_meta = exr_io.read_parts(path.parent / "flow.flow.exr")
    assert [n for n, _ in parts] == ["flow0", "flow1", "flow2"] and side_meta["layer_sources"] == list(MIXED)


@pytest.mark.parametrize("precision", ["float", "half"])
def test_evaluate_at_root_sample_of_read_back_model_is_its_root(tmp_path, precision):
    """s = 0 is pilot 0, whose stored offset is 0: the read-back model gives its root exactly (float32,
    the GPU's precision; the roots here are >= 0.5, far above the ~1e-11 the other c_i(0) contribute)."""
    _, flow2, _ = usd_io.read_flow(write_sample(tmp_path, precision, sources=MIXED)[0])
    assert np.all(flow2.weights[..., 0, :] == 0.0)
    np.testing.assert_array_equal(flow2.evaluate(np.zeros(N_D), dtype=np.float32), flow2.root)
    np.testing.assert_allclose(flow2.evaluate(np.zeros(N_D)), flow2.root, rtol=0, atol=1e-9)


def test_evaluate_at_root_sample_is_exact_in_float64(tmp_path):
    _, flow2, _ = usd_io.read_flow(write_sample(tmp_path, "float", sources=MIXED)[0])
    np.testing.assert_array_equal(flow2.evaluate(np.zeros(N_D)), flow2.root.astype(np.float64))


def test_default_layer_sources_are_one_surface_per_ldi_layer():
    assert make_flow().layer_sources == ("surface:0", "surface:1")


@pytest.mark.parametrize("sources, match", [
    (("surface:0", "surface:2"), r"entry 1 'surface:2': LDI layer 2 out of range \(the LDI has 2 layers\)"),
    (("surface:0", "shadow:1:2"), r"entry 1 'shadow:1:2': light 2 out of range \(the LDI has 2 lights\)"),
    (("surface:0", "shadow:1"), r"entry 1: 'shadow:1' is not 'surface:<k>' or 'shadow:<k>:<light>'"),
    (("surface:0", "surface:01"), r"entry 1: 'surface:01' is not"),
    (("Surface:0", "surface:1"), r"entry 0: 'Surface:0' is not"),
    (("surface:0", "surface:-1"), r"entry 1: 'surface:-1' is not"),
    (("surface:0", " surface:1"), r"entry 1: ' surface:1' is not"),
    (("surface:0", "surface:0"), r"entry 1 'surface:0' repeats entry 0"),
])
def test_bad_layer_sources_are_refused_on_write(tmp_path, sources, match):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    flow = make_flow(sources=sources)
    with pytest.raises(MinwarpError, match=r"^FlowModel.layer_sources " + match):
        usd_io.write_flow(tmp_path / "flow.usdc", make_ldi(), flow, scene)
    assert sorted(os.listdir(tmp_path)) == ["shot.usda"]


def test_layer_sources_must_match_the_flow_layers(tmp_path):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    flow = make_flow(sources=MIXED)
    flow.layer_sources = MIXED[:2]
    with pytest.raises(MinwarpError, match=r"FlowModel.root has shape \(3, 12, 16, 3\), expected \(2, 12, 16, 3\)"):
        usd_io.write_flow(tmp_path / "flow.usdc", make_ldi(), flow, scene)
    flow.layer_sources = "surface:0"
    with pytest.raises(MinwarpError, match="FlowModel.layer_sources must be a sequence of strings"):
        usd_io.write_flow(tmp_path / "flow.usdc", make_ldi(), flow, scene)
    flow = make_flow()
    flow.weights = np.zeros((L, H, W, K + 1 + N_D, 3), np.float32)  # the old layout with polynomial terms
    old_layout = r"FlowModel.weights has shape \(2, 12, 16, 9, 3\), expected \(2, 12, 16, 5, 3\)"
    with pytest.raises(MinwarpError, match=old_layout):
        usd_io.write_flow(tmp_path / "flow.usdc", make_ldi(), flow, scene)
    assert sorted(os.listdir(tmp_path)) == ["shot.usda"]


def test_time_kinks_round_trip_and_need_a_time_dimension(tmp_path):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    flow = make_flow()
    flow.time_kinks = (0.25, -0.5)
    path = usd_io.write_flow(tmp_path / "flow.usdc", make_ldi(), flow, scene, precision="float")
    _, back, _ = usd_io.read_flow(path)
    assert back.time_kinks == (0.25, -0.5)
    assert usd_io.info(path)["time_kinks"] == [0.25, -0.5]
    s = np.full(N_D, 0.3)
    np.testing.assert_allclose(back.evaluate(s), flow.evaluate(s), rtol=0, atol=1e-9)
    flat = make_flow()
    flat.domain = SampleDomain(("lens_u", "lens_v", "light_u"))
    flat.time_kinks = (0.1,)
    with pytest.raises(MinwarpError, match="without a time dimension"):
        usd_io.write_flow(tmp_path / "other.usdc", make_ldi(), flat, scene)


def test_hand_corrupted_layer_sources_are_refused_on_read(tmp_path):
    path, _, _, _ = write_sample(tmp_path, sources=MIXED)
    attr = "/MinwarpPlan/FlowModel.minwarp:flow:layerSources"
    _edit(path, lambda l: l.GetAttributeAtPath(attr).__setattr__("default", ["surface:0", "surface:1", "shadow:0:9"]))
    with pytest.raises(MinwarpError, match=r"flow.usdc: /MinwarpPlan/FlowModel.minwarp:flow:layerSources entry 2 "
                                           r"'shadow:0:9': light 9 out of range"):
        usd_io.read_flow(path)
    _edit(path, lambda l: l.GetAttributeAtPath(attr).__setattr__("default", ["surface:0", "surface:1"]))
    with pytest.raises(MinwarpError, match=r"flow.flow.exr: flow side-car holds flow layers \['surface:0', "
                                           r"'surface:1', 'shadow:0:1'\] with 5 pilots, the layer promises"):
        usd_io.read_flow(path)


def test_half_overflow_is_refused(tmp_path):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    with pytest.raises(MinwarpError, match="half range"):
        usd_io.write_flow(tmp_path / "flow.usdc", make_ldi(), make_flow(scale=1e5), scene)
    assert sorted(os.listdir(tmp_path)) == ["shot.usda"]


def test_layout_relative_paths_and_info(tmp_path):
    path, scene, ldi, flow = write_sample(tmp_path)
    assert sorted(os.listdir(path.parent)) == ["flow.flow.exr", "flow.ldi.exr", "flow.usdc"]
    meta = usd_io.info(path)
    json.dumps(meta)  # scripts rely on it
    assert meta["schema_version"] == 1 and meta["contents"] == "flow"
    assert meta["scene"] == "../shot.usda" and meta["scene_path"] == str(scene)
    assert meta["domain"] == [{"name": "time", "lo": -1.0, "hi": 1.0}, {"name": "lens_u", "lo": -1.0, "hi": 1.0},
                              {"name": "lens_v", "lo": -1.0, "hi": 0.75}]
    assert [d["name"] for d in meta["skipped_dimensions"]] == ["light_u", "light_v"]
    assert meta["n_pilots"] == K and meta["resolution"] == [W, H] and meta["camera"] == "/World/Camera"
    assert [l["name"] for l in meta["ldi_layers"]] == ["layer0", "layer1"]
    assert meta["flow_layers"] == ["surface:0", "surface:1"]
    assert {l["file"] for l in meta["ldi_layers"]} == {"./flow.ldi.exr"}
    assert meta["ldi_layers"][1]["coverage"] == pytest.approx(0.5)
    lo, hi = meta["ldi_layers"][0]["depth_range"]
    assert 1.0 <= lo <= hi <= 11.0


def test_layer_composes_nothing_and_scene_is_untouched(tmp_path):
    from pxr import Usd

    scene = tmp_path / "shot.usda"
    scene.write_text('#usda 1.0\ndef Xform "World"\n{\n}\n')
    before = hashlib.sha256(scene.read_bytes()).hexdigest(), scene.stat().st_mtime_ns
    path = usd_io.write_flow(tmp_path / "flow.usdc", make_ldi(), make_flow(), scene)
    usd_io.read_flow(path)
    usd_io.package_usdz(path)
    assert (hashlib.sha256(scene.read_bytes()).hexdigest(), scene.stat().st_mtime_ns) == before
    stage = Usd.Stage.Open(str(path))
    assert [l.identifier for l in stage.GetUsedLayers() if not l.anonymous] == [stage.GetRootLayer().identifier]
    assert not stage.GetRootLayer().subLayerPaths
    assert not stage.GetPrimAtPath("/World")
    for prim in stage.Traverse():
        assert not (prim.HasAuthoredReferences() or prim.HasAuthoredPayloads() or prim.HasAuthoredInherits()), prim


def test_same_inputs_give_identical_bytes(tmp_path):
    a, _, _, _ = write_sample(tmp_path, name="a/flow.usdc")
    b, _, _, _ = write_sample(tmp_path, name="b/flow.usdc")
    for name in ("flow.usdc", "flow.ldi.exr", "flow.flow.exr"):
        assert (a.parent / name).read_bytes() == (b.parent / name).read_bytes(), name


def test_every_schema_attribute_is_authored_and_readable_by_stock_usd(tmp_path):
    """A fresh Python with pxr only (no registration): every value the schema defines is there."""
    path, _, _, flow = write_sample(tmp_path)
    script = f"""
import json, sys
from pxr import Sdf, Usd
schema = Sdf.Layer.FindOrOpen({str(REPO / 'usd_plugin/resources/generatedSchema.usda')!r})
stage = Usd.Stage.Open({str(path)!r})
plan = stage.GetDefaultPrim()
assert Usd.SchemaRegistry().FindConcretePrimDefinition('MinwarpPlan_1') is None, 'plugin leaked in'
out = {{}}
for prim in [plan] + list(plan.GetChildren()):
    names = [p.name for p in schema.GetPrimAtPath('/' + prim.GetTypeName()).properties]
    ops = prim.GetMetadata('apiSchemas')
    for api in (ops.GetAddedOrExplicitItems() if ops else []):
        family, inst = api.split(':')
        names += [p.name.replace('__INSTANCE_NAME__', inst) for p in schema.GetPrimAtPath('/' + family).properties]
    for n in names:
        a = prim.GetAttribute(n)
        if not a.HasAuthoredValue():
            sys.exit('not authored: %s.%s' % (prim.GetPath(), n))
    out[str(prim.GetPath())] = len(names)
out['pilots'] = list(stage.GetPrimAtPath('/MinwarpPlan/FlowModel').GetAttribute('minwarp:flow:pilots').Get())
print(json.dumps(out))
"""
    env = {k: v for k, v in os.environ.items() if k != "PXR_PLUGINPATH_NAME"}
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr + r.stdout
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["/MinwarpPlan"] > 40 and out["/MinwarpPlan/FlowModel"] == 10
    assert out["pilots"] == flow.pilots.ravel().tolist()


def test_failed_write_leaves_nothing_and_keeps_old_files(tmp_path, monkeypatch):
    path, _, _, _ = write_sample(tmp_path)
    before = {n: (path.parent / n).read_bytes() for n in os.listdir(path.parent)}

    def broken(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(exr_io, "encode_parts", broken)
    with pytest.raises(MinwarpError, match="No space left on device"):
        usd_io.write_flow(path, make_ldi(seed=5), make_flow(seed=6), tmp_path / "shot.usda")
    assert {n: (path.parent / n).read_bytes() for n in os.listdir(path.parent)} == before
    with pytest.raises(MinwarpError):
        usd_io.write_flow(tmp_path / "new/flow.usdc", make_ldi(), make_flow(), tmp_path / "shot.usda")
    assert os.listdir(tmp_path / "new") == []


def test_rewrite_in_place_is_read_back(tmp_path):
    path, _, _, _ = write_sample(tmp_path)
    usd_io.read_flow(path)
    usd_io.write_flow(path, make_ldi(seed=9), make_flow(seed=9), tmp_path / "shot.usda", precision="float")
    ldi2, flow2, _ = usd_io.read_flow(path)
    assert_ldi_equal(make_ldi(seed=9), ldi2)
    np.testing.assert_array_equal(make_flow(seed=9).weights, flow2.weights)


def test_usdz_package_reads_side_cars_from_inside(tmp_path):
    path, scene, ldi, flow = write_sample(tmp_path)
    usdz = usd_io.package_usdz(path)
    names = zipfile.ZipFile(usdz).namelist()
    assert names[0] == "flow.usdc" and {"flow.ldi.exr", "flow.flow.exr"} <= set(names)
    moved = tmp_path / "elsewhere" / "flow.usdz"
    moved.parent.mkdir()
    os.replace(usdz, moved)  # nothing outside the package is needed any more
    ldi2, flow2, meta = usd_io.read_flow(moved)
    assert_ldi_equal(ldi, ldi2)
    np.testing.assert_array_equal(flow.weights, flow2.weights)
    assert meta["ldi_layers"][0]["file"].endswith("flow.ldi.exr")
    direct = usd_io.write_flow(tmp_path / "direct.usdz", ldi, flow, scene, precision="half")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(("direct", ".direct"))) == ["direct.usdz"]
    _, flow3, meta3 = usd_io.read_flow(direct)
    np.testing.assert_allclose(flow3.weights, flow.weights, rtol=HALF_RTOL, atol=HALF_ATOL)
    assert meta3["precision"] == "half"


def _edit(path, fn):
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path))
    fn(layer)
    layer.Save()


def test_errors_name_the_file(tmp_path):
    path, _, _, _ = write_sample(tmp_path)
    bad = tmp_path / "corrupt.usdc"
    bad.write_bytes(b"PXR-USDC" + os.urandom(200))
    with pytest.raises(MinwarpError, match="corrupt.usdc: not a readable USD layer"):
        usd_io.read_flow(bad)
    with pytest.raises(MinwarpError, match="missing.usdc: no such file"):
        usd_io.info(tmp_path / "missing.usdc")
    other = tmp_path / "other.usda"
    other.write_text('#usda 1.0\n(\n    defaultPrim = "World"\n)\ndef Xform "World"\n{\n}\n')
    with pytest.raises(MinwarpError, match=r"other.usda: not a minwarp plan layer: /World is a 'Xform'"):
        usd_io.info(other)
    _edit(path, lambda l: l.GetAttributeAtPath("/MinwarpPlan.minwarp:schemaVersion").__setattr__("default", 7))
    with pytest.raises(MinwarpError, match=r"flow.usdc: /MinwarpPlan.minwarp:schemaVersion is 7, newer than .* \(1\)"):
        usd_io.read_flow(path)
    _edit(path, lambda l: l.GetAttributeAtPath("/MinwarpPlan.minwarp:schemaVersion").__setattr__("default", 1))
    (path.parent / "flow.flow.exr").unlink()
    missing = r"flow.usdc: /MinwarpPlan/FlowModel.minwarp:flow:file: side-car './flow.flow.exr' not found"
    with pytest.raises(MinwarpError, match=missing):
        usd_io.read_flow(path)
    drop = lambda l: l.GetPrimAtPath("/MinwarpPlan").RemoveProperty(  # noqa: E731
        l.GetAttributeAtPath("/MinwarpPlan.minwarp:resolution"))
    _edit(path, drop)
    with pytest.raises(MinwarpError, match=r"flow.usdc: /MinwarpPlan.minwarp:resolution is not authored"):
        usd_io.info(path)
    (path.parent / "flow.ldi.exr").write_bytes(b"not an exr")
    path2, _, _, _ = write_sample(tmp_path, name="p2/flow.usdc")
    (path2.parent / "flow.ldi.exr").write_bytes(b"v/1\x01 truncated")
    with pytest.raises(MinwarpError, match=r"flow.ldi.exr: not a readable OpenEXR file") as err:
        usd_io.read_flow(path2)
    assert "\n" not in str(err.value)


def test_bad_arguments(tmp_path):
    scene = tmp_path / "shot.usda"
    scene.write_text("#usda 1.0\n")
    with pytest.raises(MinwarpError, match="precision 'double'"):
        usd_io.write_flow(tmp_path / "f.usdc", make_ldi(), make_flow(), scene, precision="double")
    with pytest.raises(MinwarpError, match="nope.usda: scene file not found"):
        usd_io.write_flow(tmp_path / "f.usdc", make_ldi(), make_flow(), tmp_path / "nope.usda")
    with pytest.raises(MinwarpError, match=r"FlowModel.root has shape"):
        flow = make_flow()
        flow.root = flow.root[:, :-1]
        usd_io.write_flow(tmp_path / "f.usdc", make_ldi(), flow, scene)
    with pytest.raises(MinwarpError, match=r"f.exr: a plan layer must end in"):
        usd_io.write_flow(tmp_path / "f.exr", make_ldi(), make_flow(), scene)
