"""Plan layers: an :class:`Ldi` + :class:`FlowModel` (later a Plan) as ``flow.usdc`` + EXR side-cars.

Layout of ``DIR/flow.usdc`` (the schema is ``usd_plugin/schema.usda``)::

    /MinwarpPlan            MinwarpPlan_1, default prim; scene (relative asset path), camera,
                            frame, resolution, sample domain, lights; plan attributes (empty
                            while ``minwarp:contents = "flow"``); MinwarpLdiLayerAPI_1:layer<k>
    /MinwarpPlan/FlowModel  MinwarpFlowModel_1: kernel, a, degree, K pilots, condition number
    DIR/flow.ldi.exr        the LDI, exactly as :meth:`Ldi.write_exr` writes it (always FLOAT /
                            UINT: the LDI ignores ``precision``); one part per layer
    DIR/flow.flow.exr       the flow model per LDI pixel, one part per layer (``layer<k>``), ZIP:

    ======================  ============  ==============================================
    channels                type          meaning
    ======================  ============  ==============================================
    root.X, root.Y, root.Z  FLOAT         flow at s = 0: screen x, y (pixels), depth (scene units)
    valid                   UINT          1 where the pixel carries flow, else 0
    rbf<i>.X, .Y, .Z        HALF | FLOAT  RBF weight of pilot i, i < K (``precision``)
    poly<j>.X, .Y, .Z       HALF | FLOAT  polynomial coefficient j, j < P
    ======================  ============  ==============================================

Every schema attribute is authored explicitly (stock USD without the plugin reads all of it);
asset paths are relative to the layer; the layer sublayers and references nothing, and the
scene file is only read. All files of one write go to temporary names first and are renamed
into place together at the end (side-cars first, the layer last); on failure the temporaries
are removed and earlier files stay as they were. Round trips are exact, except weights with
``precision="half"`` (relative error <= 2^-11). ``.usdz`` packages come from
``UsdUtils.CreateNewUsdzPackage`` and hold the layer, its side-cars and the scene with its own
dependencies (``minwarp:scene`` is an asset dependency); side-cars are read from inside them.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from flowschema import exr_io
from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from usd_plugin import register as reg
from usd_plugin.errors import MinwarpError
from usd_plugin.validators import asset_as_file, authored, ldi_layer_names

PLAN_PATH = "/MinwarpPlan"
FLOW_PATH = "/MinwarpPlan/FlowModel"
PRECISIONS = {"half": np.float16, "float": np.float32}
HALF_MAX = 65504.0
FLOW_SIDE_CAR_FORMAT = "minwarp.flow"
_LAYER_SUFFIXES = (".usdc", ".usda", ".usd")


# --- writing ------------------------------------------------------------------------------------

def write_flow(path, ldi: Ldi, flow: FlowModel, scene_path, precision: str = "half") -> Path:
    """Write ``ldi`` and ``flow`` as the plan layer ``path`` (.usdc/.usda/.usd/.usdz) with side-cars.

    ``scene_path`` is the USD scene the LDI was rendered from; it must exist and is recorded
    relative to the layer. ``precision`` ("half" | "float") is the EXR pixel type of the flow
    weights. Returns ``path``. MinwarpError for bad arguments; nothing is left half-written.
    """
    path = Path(path)
    if precision not in PRECISIONS:
        raise MinwarpError(f"precision {precision!r}: expected 'half' or 'float'")
    if path.suffix not in _LAYER_SUFFIXES + (".usdz",):
        raise MinwarpError(f"{path}: a plan layer must end in .usdc, .usda, .usd or .usdz")
    scene = Path(scene_path)
    if not scene.is_file():
        raise MinwarpError(f"{scene}: scene file not found")
    _check_shapes(ldi, flow)
    if precision == "half" and np.any(np.abs(flow.weights[np.isfinite(flow.weights)]) > HALF_MAX):
        raise MinwarpError(f"{path}: flow weights exceed the half range ({HALF_MAX}); write with precision='float'")
    if path.suffix == ".usdz":
        return _write_usdz(path, ldi, flow, scene.resolve(), precision)
    weights = flow.weights.astype(PRECISIONS[precision])
    out_dir = path.parent.resolve()
    scene_rel = _relative(scene.resolve(), out_dir)
    stem = path.name[: -len(path.suffix)]
    ldi_name, flow_name = f"{stem}.ldi.exr", f"{stem}.flow.exr"
    ldi_rel = dataclasses.replace(ldi, scene_path=scene_rel)
    flow_meta = {"format": FLOW_SIDE_CAR_FORMAT, "version": reg.SCHEMA_VERSION, "pilots": flow.n_pilots,
                 "poly_terms": flow.n_poly, "precision": precision}
    _commit(out_dir, [
        (ldi_name, ldi_rel.write_exr),
        (flow_name, lambda tmp: exr_io.write_parts(tmp, _flow_parts(flow, weights), flow_meta)),
        (path.name, lambda tmp: _export(_stage(ldi, flow, scene_rel, precision, (ldi_name, flow_name)), tmp)),
    ])
    _forget_cached(path)
    return path


def _check_shapes(ldi: Ldi, flow: FlowModel) -> None:
    lhw = ldi.depth.shape
    k, n_d, p = flow.n_pilots, flow.domain.n_d, flow.n_poly
    expect = {"root": (*lhw, 3), "weights": (*lhw, k + p, 3), "valid": lhw, "pilots": (k, n_d)}
    for name, shape in expect.items():
        if tuple(getattr(flow, name).shape) != shape:
            got = getattr(flow, name).shape
            raise MinwarpError(f"FlowModel.{name} has shape {got}, expected {shape} for this LDI")


def _relative(target: Path, start: Path) -> str:
    """Asset path of ``target`` relative to directory ``start``, always anchored (./ or ../)."""
    rel = Path(os.path.relpath(target, start)).as_posix()
    return rel if rel.startswith("../") else "./" + rel


def _flow_parts(flow: FlowModel, weights: np.ndarray) -> list:
    names = [f"rbf{i}" for i in range(flow.n_pilots)] + [f"poly{j}" for j in range(flow.n_poly)]
    parts = []
    for layer in range(flow.root.shape[0]):
        ch = {f"root.{c}": np.ascontiguousarray(flow.root[layer, ..., i], np.float32)
              for i, c in enumerate("XYZ")}
        ch["valid"] = flow.valid[layer].astype(np.uint32)
        for t, name in enumerate(names):
            for i, c in enumerate("XYZ"):
                ch[f"{name}.{c}"] = np.ascontiguousarray(weights[layer, ..., t, i])
        parts.append((f"layer{layer}", ch))
    return parts


def _export(stage, tmp: Path) -> None:
    if not stage.GetRootLayer().Export(str(tmp)):
        raise MinwarpError(f"{tmp}: USD could not write the layer")


def _stage(ldi: Ldi, flow: FlowModel, scene_rel: str, precision: str, side_cars, plan_values=None):
    """An in-memory stage with the plan and flow prims, every schema attribute authored.

    ``side_cars`` = (LDI file name, flow file name). ``plan_values`` ({attribute: value}, with
    ``minwarp:contents = "plan"``) fills the minwarp:plan:* / minwarp:outputs:* attributes, which
    otherwise get their (empty) schema fallbacks.
    """
    ldi_name, flow_name = side_cars
    from pxr import Gf, Sdf, Usd, Vt

    stage = Usd.Stage.CreateInMemory()
    stage.GetRootLayer().documentation = "minwarp plan layer: per-pixel data in the EXR side-cars beside it"
    plan = stage.DefinePrim(PLAN_PATH, reg.PLAN_TYPE)
    stage.SetDefaultPrim(plan)
    dom = flow.domain
    values = {
        "minwarp:schemaVersion": reg.SCHEMA_VERSION,
        "minwarp:contents": "flow",
        "minwarp:scene": Sdf.AssetPath(scene_rel),
        "minwarp:cameraPath": ldi.camera.prim_path,
        "minwarp:frame": float(ldi.frame),
        "minwarp:timeCode": float(ldi.time),
        "minwarp:resolution": Gf.Vec2i(ldi.width, ldi.height),
        "minwarp:domain:names": list(dom.names),
        "minwarp:domain:ranges": Vt.Vec2dArray([Gf.Vec2d(lo, hi) for lo, hi in zip(dom.lo, dom.hi)]),
        "minwarp:domain:skippedNames": [n for n, _ in dom.skipped],
        "minwarp:domain:skippedReasons": [r for _, r in dom.skipped],
        "minwarp:lights:paths": list(ldi.light_paths),
        "minwarp:lights:kinds": list(ldi.light_kinds),
    }
    for k in range(ldi.layer_count):
        plan.ApplyAPI(reg.LDI_LAYER_API, f"layer{k}")
        depth = ldi.depth[k][ldi.coverage[k] & np.isfinite(ldi.depth[k])]
        depth_range = (float(depth.min()), float(depth.max())) if depth.size else (0.0, 0.0)
        pre = f"{reg.LDI_LAYER_PREFIX}:layer{k}:"
        values[pre + "file"] = Sdf.AssetPath("./" + ldi_name)
        values[pre + "part"] = f"layer{k}"
        values[pre + "coverage"] = float(np.mean(ldi.coverage[k]))
        values[pre + "depthRange"] = Gf.Vec2f(*depth_range)
    values.update(plan_values or {})
    _author(plan, values, defaults=("minwarp:plan:", "minwarp:outputs:"))
    model = stage.DefinePrim(FLOW_PATH, reg.FLOW_TYPE)
    _author(model, {
        "minwarp:flow:kernel": flow.kernel,
        "minwarp:flow:kernelScale": float(flow.kernel_scale),
        "minwarp:flow:polyDegree": int(flow.poly_degree),
        "minwarp:flow:pilotCount": flow.n_pilots,
        "minwarp:flow:pilots": Vt.DoubleArray.FromNumpy(np.ascontiguousarray(flow.pilots, np.float64).ravel()),
        "minwarp:flow:conditionNumber": float(flow.condition_number),
        "minwarp:flow:file": Sdf.AssetPath("./" + flow_name),
        "minwarp:flow:precision": precision,
    })
    return stage


def _author(prim, values: dict, defaults: tuple[str, ...] = ()) -> None:
    """Author every attribute of ``prim``'s definition from ``values``, or the schema fallback
    for names starting with one of ``defaults``; a schema attribute left out is a bug here."""
    definition = prim.GetPrimDefinition()
    names = set(definition.GetPropertyNames())
    missing = [n for n in names if n not in values and not n.startswith(defaults)]
    extra = [n for n in values if n not in names]
    if missing or extra:
        raise AssertionError(f"{prim.GetPath()}: schema attributes missing {sorted(missing)}, unknown {extra}")
    for name in sorted(names):
        value = values[name] if name in values else definition.GetAttributeFallbackValue(name)
        if not prim.GetAttribute(name).Set(value):
            raise MinwarpError(f"{prim.GetPath()}.{name}: USD refused value {value!r}")


def _commit(out_dir: Path, writers: list) -> None:
    """Write each ``(name, write(tmp_path))`` to a temporary file in ``out_dir``, then rename all."""
    out_dir.mkdir(parents=True, exist_ok=True)
    temps = []
    try:
        for name, write in writers:
            stem, suffix = os.path.splitext(name)
            fd, tmp = tempfile.mkstemp(prefix=f".{stem}.tmp-", suffix=suffix, dir=out_dir)
            os.close(fd)
            temps.append((tmp, out_dir / name))
            write(Path(tmp))
        for tmp, final in temps:
            os.replace(tmp, final)
    finally:
        for tmp, _ in temps:
            if os.path.exists(tmp):
                os.unlink(tmp)


def _forget_cached(path: Path) -> None:
    """Make USD re-read ``path`` if a layer of that name is still open in this process."""
    from pxr import Sdf

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)


def _write_usdz(path: Path, ldi, flow, scene: Path, precision) -> Path:
    """write_flow into a temporary directory beside ``path``, then pack it into ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{path.stem}.tmp-", dir=path.parent))
    try:
        layer = work / (path.stem + ".usdc")
        write_flow(layer, ldi, flow, scene, precision)
        return package_usdz(layer, path)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def package_usdz(layer_path, usdz_path=None) -> Path:
    """Pack a plan layer, its side-cars and its scene into ``usdz_path`` (default: beside, .usdz)."""
    from pxr import Sdf, UsdUtils

    layer_path = Path(layer_path)
    usdz_path = Path(usdz_path) if usdz_path else layer_path.with_suffix(".usdz")
    if usdz_path.suffix != ".usdz":
        raise MinwarpError(f"{usdz_path}: a package must end in .usdz")
    info(layer_path)  # a clear error for a non-plan layer

    def pack(tmp: Path) -> None:
        tmp.unlink()  # UsdUtils refuses to overwrite
        if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(layer_path)), str(tmp)):
            raise MinwarpError(f"{usdz_path}: UsdUtils.CreateNewUsdzPackage failed for {layer_path}")

    _commit(usdz_path.parent.resolve(), [(usdz_path.name, pack)])
    _forget_cached(usdz_path)
    return usdz_path


# --- reading ------------------------------------------------------------------------------------

def _open_plan(path):
    """(stage, plan prim, flow prim) of a plan layer; MinwarpError naming the file otherwise."""
    from pxr import Tf, Usd

    path = Path(path)
    if not path.is_file():
        raise MinwarpError(f"{path}: no such file")
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    except Tf.ErrorException as err:
        detail = str(err).strip().splitlines()[-1][:160]
        raise MinwarpError(f"{path}: not a readable USD layer ({detail})") from None
    plan = stage.GetDefaultPrim() or stage.GetPrimAtPath(PLAN_PATH)
    if not plan or plan.GetTypeName() != reg.PLAN_TYPE:
        what = f"{plan.GetPath()} is a {plan.GetTypeName() or 'typeless prim'!r}" if plan else "no default prim"
        raise MinwarpError(f"{path}: not a minwarp plan layer: {what}, not a {reg.PLAN_TYPE}")
    version = _req(plan, "minwarp:schemaVersion", path)
    if not isinstance(version, int) or version < 1:
        raise MinwarpError(f"{path}: {plan.GetPath()}.minwarp:schemaVersion is {version!r}, not a version number")
    if version > reg.SCHEMA_VERSION:
        raise MinwarpError(
            f"{path}: {plan.GetPath()}.minwarp:schemaVersion is {version}, newer than this minwarp "
            f"supports ({reg.SCHEMA_VERSION}); upgrade minwarp"
        )
    flows = [c for c in plan.GetChildren() if c.GetTypeName() == reg.FLOW_TYPE]
    if len(flows) != 1:
        raise MinwarpError(f"{path}: {plan.GetPath()} has {len(flows)} {reg.FLOW_TYPE} children, expected 1")
    return stage, plan, flows[0]


def _req(prim, name, path):
    value = authored(prim, name)
    if value is None:
        raise MinwarpError(f"{path}: {prim.GetPath()}.{name} is not authored")
    return value


def _side_car(prim, name, path) -> str:
    asset = _req(prim, name, path)
    if not asset.resolvedPath:
        raise MinwarpError(f"{path}: {prim.GetPath()}.{name}: side-car '{asset.path}' not found")
    return asset.resolvedPath


def _domain(plan, path) -> SampleDomain:
    names = tuple(_req(plan, "minwarp:domain:names", path))
    ranges = _req(plan, "minwarp:domain:ranges", path)
    skipped = tuple(zip(_req(plan, "minwarp:domain:skippedNames", path),
                        _req(plan, "minwarp:domain:skippedReasons", path)))
    try:
        return SampleDomain(names, tuple(r[0] for r in ranges), tuple(r[1] for r in ranges), skipped)
    except ValueError as err:
        raise MinwarpError(f"{path}: {plan.GetPath()}.minwarp:domain:names: {err}") from None


def read_flow(path) -> tuple[Ldi, FlowModel, dict]:
    """Read a layer written by :func:`write_flow` (also a .usdz): ``(ldi, flow, meta)``.

    ``meta`` is :func:`info`. ``ldi.scene_path`` is the scene resolved against the layer.
    MinwarpError (one line naming the file and attribute) for anything wrong.
    """
    _, plan, model = _open_plan(path)
    meta = _info(path, plan, model)
    layers = ldi_layer_names(plan)
    files = {_side_car(plan, f"{reg.LDI_LAYER_PREFIX}:{n}:file", path) for n in layers}
    if len(files) != 1:
        raise MinwarpError(f"{path}: {plan.GetPath()}: LDI layers must share one side-car file, found {len(files)}")
    ldi = _read_side_car(files.pop(), Ldi.read_exr)
    w, h = meta["resolution"]
    if (ldi.layer_count, ldi.width, ldi.height) != (len(layers), w, h):
        raise MinwarpError(f"{path}: LDI side-car holds {ldi.layer_count} layers of {ldi.width}x{ldi.height}, "
                           f"the layer promises {len(layers)} of {w}x{h}")
    ldi = dataclasses.replace(ldi, scene_path=meta["scene_path"])
    flow = _read_flow_model(path, plan, model, meta, ldi.depth.shape)
    return ldi, flow, meta


def _read_side_car(resolved: str, read):
    """``read(local_path)`` on a side-car, messages naming the resolved asset instead of a temp copy."""
    with asset_as_file(resolved) as local:
        try:
            return read(local)
        except MinwarpError as err:
            raise MinwarpError(str(err).replace(local, resolved)) from None


def _read_flow_model(path, plan, model, meta, lhw) -> FlowModel:
    domain = _domain(plan, path)
    k = meta["n_pilots"]
    pilots = np.array(_req(model, "minwarp:flow:pilots", path), np.float64)
    if pilots.size != k * domain.n_d:
        raise MinwarpError(f"{path}: {model.GetPath()}.minwarp:flow:pilots has {pilots.size} values, "
                           f"expected {k} x {domain.n_d}")
    degree = int(_req(model, "minwarp:flow:polyDegree", path))
    n_poly = 0 if degree == 0 else 1 + domain.n_d
    resolved = _side_car(model, "minwarp:flow:file", path)
    parts, side_meta = _read_side_car(resolved, exr_io.read_parts)
    if side_meta.get("format") != FLOW_SIDE_CAR_FORMAT:
        raise MinwarpError(f"{resolved}: not a minwarp flow side-car (format {side_meta.get('format')!r})")
    if int(side_meta.get("version", 0)) > reg.SCHEMA_VERSION:
        raise MinwarpError(f"{resolved}: flow side-car version {side_meta['version']} is newer than this "
                           f"minwarp supports ({reg.SCHEMA_VERSION}); upgrade minwarp")
    by_name = dict(parts)
    names = ["root"] + [f"rbf{i}" for i in range(k)] + [f"poly{j}" for j in range(n_poly)]
    try:
        ch = [by_name[f"layer{layer}"] for layer in range(lhw[0])]
        xyz = np.stack([np.stack([np.stack([c[f"{n}.{x}"] for x in "XYZ"], -1) for n in names], -2) for c in ch])
        valid = np.stack([c["valid"] != 0 for c in ch])
    except KeyError as err:
        raise MinwarpError(f"{resolved}: flow side-car lacks part or channel {err.args[0]}") from None
    if xyz.shape[:3] != tuple(lhw):
        raise MinwarpError(f"{resolved}: flow side-car is {xyz.shape[1:3]}, the LDI is {tuple(lhw[1:])}")
    return FlowModel(
        domain=domain,
        pilots=pilots.reshape(k, domain.n_d),
        root=xyz[..., 0, :].astype(np.float32),
        weights=xyz[..., 1:, :].astype(np.float32),
        valid=valid,
        kernel_scale=float(_req(model, "minwarp:flow:kernelScale", path)),
        poly_degree=degree,
        condition_number=float(_req(model, "minwarp:flow:conditionNumber", path)),
        kernel=str(_req(model, "minwarp:flow:kernel", path)),
    )


def info(path) -> dict:
    """What a plan layer holds, from the USD layer alone (side-cars are not opened); JSON-ready.

    Keys: ``file, schema_version, contents, scene, scene_path, camera, frame, time_code,
    resolution [w, h], domain [{name, lo, hi}], skipped_dimensions [{name, reason}], n_pilots,
    kernel, kernel_scale, poly_degree, condition_number (None if NaN), precision,
    lights [{path, kind}], ldi_layers [{name, file, part, coverage, depth_range}]``.
    """
    _, plan, model = _open_plan(path)
    return _info(path, plan, model)


_PLAN_KEYS = {"schema_version": ("minwarp:schemaVersion", int), "contents": ("minwarp:contents", str),
              "camera": ("minwarp:cameraPath", str), "frame": ("minwarp:frame", float),
              "time_code": ("minwarp:timeCode", float)}
_FLOW_KEYS = {"n_pilots": ("minwarp:flow:pilotCount", int), "kernel": ("minwarp:flow:kernel", str),
              "kernel_scale": ("minwarp:flow:kernelScale", float), "poly_degree": ("minwarp:flow:polyDegree", int),
              "condition_number": ("minwarp:flow:conditionNumber", float), "precision": ("minwarp:flow:precision", str)}


def _info(path, plan, model) -> dict:
    r = lambda prim, name: _req(prim, name, path)  # noqa: E731
    out = {"file": str(path), **{k: t(r(plan, a)) for k, (a, t) in _PLAN_KEYS.items()}}
    scene = r(plan, "minwarp:scene")
    here = os.path.dirname(os.path.abspath(path))
    out["scene"], out["scene_path"] = scene.path, scene.resolvedPath or os.path.normpath(os.path.join(here, scene.path))
    out["resolution"] = [int(v) for v in r(plan, "minwarp:resolution")]
    out.update(_domain(plan, path).to_json())
    out.update({k: t(r(model, a)) for k, (a, t) in _FLOW_KEYS.items()})
    if math.isnan(out["condition_number"]):
        out["condition_number"] = None  # JSON has no NaN
    out["lights"] = [{"path": p, "kind": str(k)}
                     for p, k in zip(r(plan, "minwarp:lights:paths"), r(plan, "minwarp:lights:kinds"))]
    out["ldi_layers"] = []
    for name in ldi_layer_names(plan):
        pre = f"{reg.LDI_LAYER_PREFIX}:{name}:"
        out["ldi_layers"].append({"name": name, "file": r(plan, pre + "file").path, "part": str(r(plan, pre + "part")),
                                  "coverage": float(r(plan, pre + "coverage")),
                                  "depth_range": [float(v) for v in r(plan, pre + "depthRange")]})
    return out
