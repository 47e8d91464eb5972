"""UsdValidation validators for minwarp plan layers, and :func:`validate` that runs them.

Validators (registered with ``pxr.UsdValidation.ValidationRegistry`` by
:func:`register_validators`, keyword ``minwarp``):

=============================  ===================  ==========================================
name                           runs on              checks
=============================  ===================  ==========================================
``minwarp:SchemaVersion``      MinwarpPlan_1        ``minwarp:schemaVersion`` authored, 1..SCHEMA_VERSION
``minwarp:PlanShapes``         MinwarpPlan_1        array lengths against n_d, n_s, tiles, clusters, n_o
``minwarp:FlowShapes``         MinwarpFlowModel_1   parent is a plan; pilots K x n_d, pilot 0 = 0;
                                                    layerSources well-formed, unique, LDI layer
                                                    and light indices in range
``minwarp:SideCars``           plan and flow prims  EXR side-cars resolve, open, have the parts,
                                                    channels and resolution the prims promise
                                                    (flow: flow<f> per layerSources entry with
                                                    root, valid, pilot<i> for i < K; header
                                                    metadata agrees with layerSources and K)
``minwarp:LdiLayerAppliesTo``  every prim           MinwarpLdiLayerAPI_1 only on MinwarpPlan_1
                                                    (``ApplyAPI`` does not enforce
                                                    ``apiSchemaCanOnlyApplyTo``), names layer<k>
=============================  ===================  ==========================================

Every message is one line starting with the layer file, then the prim or attribute.
This module sits below :mod:`flowschema` and does not import it; the side-car layout it checks
is the one documented in ``flowschema/usd_io.py`` and ``flowschema/ldi.py``.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import re
import tempfile

import numpy as np

from usd_plugin import register as reg

KEYWORD = "minwarp"
_EXR_MAGIC = b"\x76\x2f\x31\x01"
_LAYER_NAME = re.compile(r"layer(0|[1-9][0-9]*)$")
_INDEX = r"(0|[1-9][0-9]*)"
_LAYER_SOURCE = re.compile(rf"(?:surface:{_INDEX}|shadow:{_INDEX}:{_INDEX})")
_validators = None

#: ``format`` in the flow side-car's header metadata
FLOW_SIDE_CAR_FORMAT = "minwarp.flow"
LAYER_SOURCE_FORMS = "'surface:<k>' or 'shadow:<k>:<light>'"


# --- shared helpers (also used by flowschema.usd_io) -------------------------------------------

def read_asset_bytes(resolved_path: str) -> bytes:
    """Bytes of a resolved asset, also inside a .usdz (``pkg.usdz[inner.exr]``); OSError if unreadable."""
    from pxr import Ar

    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(str(resolved_path)))
    buffer = asset.GetBuffer() if asset is not None else None
    if buffer is None:
        raise OSError(f"cannot open asset {resolved_path}")
    return bytes(buffer)


@contextlib.contextmanager
def asset_as_file(resolved_path: str):
    """Yield a filesystem path holding the asset: the file itself, or a temporary copy of a packaged one."""
    from pxr import Ar

    if not Ar.IsPackageRelativePath(str(resolved_path)) and os.path.isfile(resolved_path):
        yield str(resolved_path)
        return
    data = read_asset_bytes(resolved_path)
    suffix = os.path.splitext(str(resolved_path).rstrip("]"))[1]
    fd, tmp = tempfile.mkstemp(prefix="minwarp-asset-", suffix=suffix)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        yield tmp
    finally:
        os.unlink(tmp)


def layer_file(prim) -> str:
    """The file a prim's stage was opened from (for messages)."""
    layer = prim.GetStage().GetRootLayer()
    return layer.realPath or layer.identifier


def authored(prim, name):
    """The authored value of attribute ``name`` of ``prim``, or None when it is not authored."""
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return None
    return attr.Get()


def ldi_layer_names(prim) -> list[str]:
    """Instance names of MinwarpLdiLayerAPI_1 applied to ``prim``, in authored order."""
    head = reg.LDI_LAYER_API + ":"
    return [s[len(head):] for s in prim.GetAppliedSchemas() if s.startswith(head)]


# --- the flow side-car layout (also used by flowschema.usd_io) ----------------------------------

def flow_part_name(f: int) -> str:
    """Name of flow layer ``f``'s part in the flow side-car."""
    return f"flow{f}"


def flow_channel_names(n_pilots: int) -> list[str]:
    """Channels of every flow side-car part: root.X/Y/Z, valid, pilot<i>.X/Y/Z for i < K."""
    return [f"root.{c}" for c in "XYZ"] + ["valid"] + [f"pilot{i}.{c}" for i in range(n_pilots) for c in "XYZ"]


def parse_layer_source(source) -> tuple[str, int, int | None]:
    """``('surface', k, None)`` or ``('shadow', k, light)`` of a flow-layer source; ValueError if malformed.

    Indices are plain decimal (no sign, no leading zeros), so each source has one spelling.
    """
    m = _LAYER_SOURCE.fullmatch(source) if isinstance(source, str) else None
    if m is None:
        raise ValueError(f"{source!r} is not {LAYER_SOURCE_FORMS}")
    if m.group(1) is not None:
        return "surface", int(m.group(1)), None
    return "shadow", int(m.group(2)), int(m.group(3))


def layer_source_problems(sources, n_ldi_layers: int, n_lights: int) -> list[str]:
    """One phrase per bad entry of ``sources`` (malformed, LDI layer or light out of range, repeated)."""
    out, seen = [], {}
    for i, source in enumerate(sources):
        try:
            kind, k, light = parse_layer_source(source)
        except ValueError as err:
            out.append(f"entry {i}: {err}")
            continue
        if k >= n_ldi_layers:
            out.append(f"entry {i} {source!r}: LDI layer {k} out of range (the LDI has {n_ldi_layers} layers)")
        if light is not None and light >= n_lights:
            out.append(f"entry {i} {source!r}: light {light} out of range (the LDI has {n_lights} lights)")
        if source in seen:
            out.append(f"entry {i} {source!r} repeats entry {seen[source]}")
        seen.setdefault(source, i)
    return out


# --- the checks: each returns a list of one-line messages ---------------------------------------

def check_schema_version(prim) -> list[str]:
    where = f"{layer_file(prim)}: {prim.GetPath()}.minwarp:schemaVersion"
    v = authored(prim, "minwarp:schemaVersion")
    if v is None:
        return [f"{where} is not authored"]
    if not isinstance(v, int) or v < 1:
        return [f"{where} is {v!r}, not a version number >= 1"]
    if v > reg.SCHEMA_VERSION:
        return [f"{where} is {v}, newer than this minwarp supports ({reg.SCHEMA_VERSION}); upgrade minwarp"]
    return []


def _length(prim, name) -> int | None:
    v = authored(prim, name)
    return None if v is None else len(v)


def _expect_len(msgs, prim, name, expected, what):
    n = _length(prim, name)
    if n is None:
        msgs.append(f"{layer_file(prim)}: {prim.GetPath()}.{name} is not authored")
    elif n != expected:
        msgs.append(f"{layer_file(prim)}: {prim.GetPath()}.{name} has {n} entries, expected {expected} ({what})")


def _in_range(msgs, prim, name, lo, hi):
    v = authored(prim, name)
    if v is not None and len(v):
        a = np.asarray(v)
        if a.min() < lo or a.max() >= hi:
            msgs.append(f"{layer_file(prim)}: {prim.GetPath()}.{name} has values outside [{lo}, {hi})")


def check_plan_shapes(prim) -> list[str]:
    msgs: list[str] = []
    f, p = layer_file(prim), prim.GetPath()
    names = authored(prim, "minwarp:domain:names")
    n_d = 0 if names is None else len(names)
    _expect_len(msgs, prim, "minwarp:domain:ranges", n_d, "n_d")
    ranges = authored(prim, "minwarp:domain:ranges") or []
    if any(not lo < hi for lo, hi in ranges):
        msgs.append(f"{f}: {p}.minwarp:domain:ranges has a range with lo >= hi")
    if names is not None and len(set(names)) != n_d:
        msgs.append(f"{f}: {p}.minwarp:domain:names repeats a dimension")
    n_skipped = _length(prim, "minwarp:domain:skippedNames") or 0
    _expect_len(msgs, prim, "minwarp:domain:skippedReasons", n_skipped, "skippedNames")
    _expect_len(msgs, prim, "minwarp:lights:kinds", _length(prim, "minwarp:lights:paths") or 0, "lights:paths")
    res = authored(prim, "minwarp:resolution")
    if res is None or res[0] < 1 or res[1] < 1:
        msgs.append(f"{f}: {p}.minwarp:resolution is {res}, expected (width, height) >= (1, 1)")
    layers = ldi_layer_names(prim)
    if layers != [f"layer{k}" for k in range(len(layers))]:
        msgs.append(f"{f}: {p} LDI layers {layers} are not layer0 .. layer{len(layers) - 1} in order")
    for name in layers:
        cov = authored(prim, f"{reg.LDI_LAYER_PREFIX}:{name}:coverage")
        if cov is None or not 0.0 <= cov <= 1.0:
            msgs.append(f"{f}: {p}.{reg.LDI_LAYER_PREFIX}:{name}:coverage is {cov}, expected in [0, 1]")
    if not any(c.GetTypeName() == reg.FLOW_TYPE for c in prim.GetChildren()):
        msgs.append(f"{f}: {p} has no {reg.FLOW_TYPE} child prim")
    if authored(prim, "minwarp:contents") == "plan" and res is not None:
        msgs += _check_plan_arrays(prim, n_d, res)
    return msgs


def _check_plan_arrays(prim, n_d, res) -> list[str]:
    msgs: list[str] = []
    n_s = authored(prim, "minwarp:plan:sampleCount") or 0
    if n_s < 1:
        msgs.append(f"{layer_file(prim)}: {prim.GetPath()}.minwarp:plan:sampleCount is {n_s}, expected >= 1")
        return msgs
    k = authored(prim, "minwarp:plan:clusterCount") or 0
    ts = authored(prim, "minwarp:plan:tileSize") or 0
    n_tiles = math.ceil(res[0] / ts) * math.ceil(res[1] / ts) if ts > 0 else -1
    n_o = _length(prim, "minwarp:outputs:names") or 0
    nnz = _length(prim, "minwarp:plan:aggregation:indices") or 0
    for name, expected, what in (
        ("minwarp:plan:b", n_d, "n_d"),
        ("minwarp:plan:samples", n_s * n_d, "n_s x n_d"),
        ("minwarp:plan:treeParent", n_s - 1, "n_s - 1 edges"),
        ("minwarp:plan:treeChild", n_s - 1, "n_s - 1 edges"),
        ("minwarp:plan:order", n_s, "n_s"),
        ("minwarp:plan:stackPops", n_s, "n_s"),
        ("minwarp:plan:stackPushes", n_s, "n_s"),
        ("minwarp:plan:tileClusters", n_tiles, "tiles of minwarp:plan:tileSize"),
        ("minwarp:plan:clusterBounds", k * n_d, "clusterCount x n_d"),
        ("minwarp:plan:clusterUpdates", n_s * k, "n_s x clusterCount"),
        ("minwarp:plan:aggregation:indptr", n_s + 1, "n_s + 1"),
        ("minwarp:plan:aggregation:values", 3 * nnz if _length(prim, "minwarp:plan:aggregation:values") == 3 * nnz
         and nnz else nnz, "aggregation:indices (or 3 x for RGB weights)"),
        ("minwarp:outputs:kinds", n_o, "outputs:names"),
        ("minwarp:outputs:params", n_o, "outputs:names"),
        ("minwarp:plan:stageSeconds", _length(prim, "minwarp:plan:stages") or 0, "plan:stages"),
    ):
        _expect_len(msgs, prim, name, expected, what)
    for name, lo, hi in (
        ("minwarp:plan:treeParent", 0, n_s),
        ("minwarp:plan:treeChild", 1, n_s),
        ("minwarp:plan:order", 0, n_s),
        ("minwarp:plan:tileClusters", -1, k),
        ("minwarp:plan:aggregation:indices", 0, n_o),
    ):
        _in_range(msgs, prim, name, lo, hi)
    indptr = authored(prim, "minwarp:plan:aggregation:indptr")
    if indptr is not None and len(indptr) == n_s + 1:
        a = np.asarray(indptr)
        if a[0] != 0 or a[-1] != nnz or np.any(np.diff(a) < 0):
            where = f"{layer_file(prim)}: {prim.GetPath()}.minwarp:plan:aggregation:indptr"
            msgs.append(f"{where} is not a CSR row index for {nnz} entries")
    return msgs


def check_flow_shapes(prim) -> list[str]:
    msgs: list[str] = []
    f, p = layer_file(prim), prim.GetPath()
    parent = prim.GetParent()
    if not parent or parent.GetTypeName() != reg.PLAN_TYPE:
        return [f"{f}: {p} is a {reg.FLOW_TYPE} whose parent is not a {reg.PLAN_TYPE}"]
    n_d = len(authored(parent, "minwarp:domain:names") or [])
    k = authored(prim, "minwarp:flow:pilotCount")
    if k is None or k < 1:
        return [f"{f}: {p}.minwarp:flow:pilotCount is {k}, expected >= 1"]
    _expect_len(msgs, prim, "minwarp:flow:pilots", k * n_d, "pilotCount x n_d")
    pilots = authored(prim, "minwarp:flow:pilots")
    if pilots is not None and n_d and len(pilots) == k * n_d and any(pilots[i] != 0.0 for i in range(n_d)):
        msgs.append(f"{f}: {p}.minwarp:flow:pilots: pilot 0 is not s = 0")
    a = authored(prim, "minwarp:flow:kernelScale")
    if a is None or not a > 0:
        msgs.append(f"{f}: {p}.minwarp:flow:kernelScale is {a}, expected > 0")
    if authored(prim, "minwarp:flow:polyDegree") not in (0, 1):
        msgs.append(f"{f}: {p}.minwarp:flow:polyDegree must be 0 or 1")
    if authored(prim, "minwarp:flow:precision") not in ("half", "float"):
        msgs.append(f"{f}: {p}.minwarp:flow:precision must be half or float")
    sources = authored(prim, "minwarp:flow:layerSources")
    if sources is None:
        msgs.append(f"{f}: {p}.minwarp:flow:layerSources is not authored")
    else:
        n_lights = len(authored(parent, "minwarp:lights:paths") or [])
        for problem in layer_source_problems(list(sources), len(ldi_layer_names(parent)), n_lights):
            msgs.append(f"{f}: {p}.minwarp:flow:layerSources {problem}")
    return msgs


def _exr_header(prim, attr_name):
    """(parts {name: (width, height, channel names)}, metadata, None) or (None, None, message) for an
    asset attribute; metadata is the JSON ``minwarp:metadata`` of the first part, None if absent."""
    where = f"{layer_file(prim)}: {prim.GetPath()}.{attr_name}"
    asset = authored(prim, attr_name)
    if asset is None or not asset.path:
        return None, None, f"{where} is not authored"
    if not asset.resolvedPath:
        return None, None, f"{where}: side-car '{asset.path}' not found"
    try:
        import OpenEXR

        from pxr import Ar

        resolved = asset.resolvedPath
        if Ar.IsPackageRelativePath(resolved):  # inside a .usdz: parse the header from memory
            data = read_asset_bytes(resolved)
            source = io.BytesIO(data)
        else:
            with open(resolved, "rb") as f:
                data = f.read(len(_EXR_MAGIC))
            source = resolved
        if not data.startswith(_EXR_MAGIC):
            return None, None, f"{where}: side-car '{asset.path}' is not an OpenEXR file"
        exr = OpenEXR.File(source, header_only=True)
        parts = {}
        for part in exr.parts:
            lo, hi = part.header["dataWindow"]
            channels = {c.name for c in part.header["channels"]}
            parts[part.name()] = (int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1), channels)
        raw = exr.parts[0].header.get("minwarp:metadata") if exr.parts else None
    except Exception as err:  # OpenEXR raises RuntimeError; Ar may give None
        return None, None, f"{where}: side-car '{asset.path}' is not a readable EXR ({' '.join(str(err).split())})"
    try:
        meta = json.loads(raw) if raw is not None else None
    except ValueError:
        meta = None
    return parts, meta if isinstance(meta, dict) else None, None


def check_side_cars(prim) -> list[str]:
    msgs: list[str] = []
    f, p = layer_file(prim), prim.GetPath()
    if prim.GetTypeName() == reg.PLAN_TYPE:
        res = tuple(authored(prim, "minwarp:resolution") or (0, 0))
        for name in ldi_layer_names(prim):
            attr = f"{reg.LDI_LAYER_PREFIX}:{name}:file"
            parts, _, err = _exr_header(prim, attr)
            part = authored(prim, f"{reg.LDI_LAYER_PREFIX}:{name}:part")
            if err:
                msgs.append(err)
            elif part not in parts:
                msgs.append(f"{f}: {p}.{attr}: side-car has no part {part!r}")
            elif parts[part][:2] != res:
                msgs.append(f"{f}: {p}.{attr}: part {part} is {parts[part][:2]}, plan resolution is {res}")
        return msgs
    parent = prim.GetParent()
    attr = "minwarp:flow:file"
    parts, meta, err = _exr_header(prim, attr)
    if err:
        return [err]
    where = f"{f}: {p}.{attr}"
    if meta is None or meta.get("format") != FLOW_SIDE_CAR_FORMAT:
        fmt = None if meta is None else meta.get("format")
        return [f"{where}: side-car is not a minwarp flow side-car (format {fmt!r}, expected {FLOW_SIDE_CAR_FORMAT!r})"]
    k = authored(prim, "minwarp:flow:pilotCount") or 0
    sources = list(authored(prim, "minwarp:flow:layerSources") or [])
    if meta.get("layer_sources") != sources:
        msgs.append(f"{where}: side-car holds flow layers {meta.get('layer_sources')}, "
                    f"minwarp:flow:layerSources says {sources}")
    if meta.get("pilots") != k:
        msgs.append(f"{where}: side-car holds {meta.get('pilots')} pilots, minwarp:flow:pilotCount is {k}")
    want = set(flow_channel_names(k))
    res = tuple(authored(parent, "minwarp:resolution") or (0, 0))
    for layer in range(len(sources)):
        name = flow_part_name(layer)
        if name not in parts:
            msgs.append(f"{where}: side-car has no part {name!r} (layerSources entry {layer})")
        elif parts[name][:2] != res:
            msgs.append(f"{where}: part {name} is {parts[name][:2]}, plan resolution is {res}")
        elif want - parts[name][2]:
            missing = sorted(want - parts[name][2])
            more = " ..." if len(missing) > 4 else ""
            msgs.append(f"{where}: part {name} lacks channels {missing[:4]}{more}")
    extra = sorted(set(parts) - {flow_part_name(layer) for layer in range(len(sources))})
    if extra:
        msgs.append(f"{where}: side-car has parts {extra} beyond the {len(sources)} of layerSources")
    return msgs


def check_ldi_layer_applies_to(prim) -> list[str]:
    names = ldi_layer_names(prim)
    if not names:
        return []
    f, p = layer_file(prim), prim.GetPath()
    msgs = [f"{f}: {p} has {reg.LDI_LAYER_API}:{n}: instance names must be layer<k>"
            for n in names if not _LAYER_NAME.match(n)]
    if prim.GetTypeName() != reg.PLAN_TYPE:
        kind = prim.GetTypeName() or "typeless prim"
        msgs.append(f"{f}: {p} is a {kind}; {reg.LDI_LAYER_API} can only apply to {reg.PLAN_TYPE}")
    return msgs


# --- UsdValidation glue -------------------------------------------------------------------------

_CHECKS = (
    ("SchemaVersion", check_schema_version, (reg.PLAN_TYPE,), "minwarp:schemaVersion is authored and supported"),
    ("PlanShapes", check_plan_shapes, (reg.PLAN_TYPE,), "plan array lengths agree with n_d, n_s, tiles and outputs"),
    ("FlowShapes", check_flow_shapes, (reg.FLOW_TYPE,),
     "flow-model pilots agree with K and n_d; layerSources well-formed and in range"),
    ("SideCars", check_side_cars, (reg.PLAN_TYPE, reg.FLOW_TYPE), "EXR side-cars are present and readable"),
    ("LdiLayerAppliesTo", check_ldi_layer_applies_to, (), "MinwarpLdiLayerAPI_1 only on MinwarpPlan_1 prims"),
)


def _task(check, types):
    from pxr import UsdValidation as V

    def task(prim, time_range=None):
        if prim.IsPseudoRoot() or (types and prim.GetTypeName() not in types):
            return []
        try:
            msgs = check(prim)
        except Exception as err:  # a validator must report, not crash the run
            msgs = [f"{layer_file(prim)}: {prim.GetPath()}: {check.__name__} failed ({' '.join(str(err).split())})"]
        site = lambda: [V.ValidationErrorSite(prim.GetStage(), prim.GetPath())]  # noqa: E731
        return [V.ValidationError("Invalid", V.ValidationErrorType.Error, site(), m) for m in msgs]

    return task


def register_validators() -> list:
    """Register the minwarp validators with UsdValidation (idempotent); returns them."""
    global _validators
    if _validators is not None:
        return _validators
    reg.register()
    from pxr import UsdValidation as V

    registry = V.ValidationRegistry()
    out = []
    for name, check, types, doc in _CHECKS:
        full = f"{KEYWORD}:{name}"
        if not registry.HasValidator(full):
            meta = V.ValidatorMetadata(name=full, doc=doc, keywords=[KEYWORD], schemaTypes=list(types))
            registry.RegisterPrimValidator(meta, _task(check, types))
        out.append(registry.GetOrLoadValidatorByName(full))
    _validators = out
    return out


def validate_all(path) -> list[tuple[str, str]]:
    """Every registered UsdValidation validator (USD's core and schema-domain ones, and minwarp's
    on a plan layer) on the stage at ``path``: ``[(severity, one-line message)]``, severity
    ``error`` or ``warning``, errors first; empty when clean. A layer whose default prim is a
    MinwarpPlan_1 also gets :func:`validate`'s checks."""
    from pxr import Tf, Usd, UsdValidation as V

    minwarp = {v.GetMetadata().name for v in register_validators()}
    if not os.path.isfile(path):
        return [("error", f"{path}: no such file")]
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    except Tf.ErrorException as err:
        return [("error", f"{path}: not a readable USD layer ({' '.join(str(err).split())[:200]})")]
    prim = stage.GetDefaultPrim()
    is_plan = bool(prim) and prim.GetTypeName() == reg.PLAN_TYPE
    core = [v for v in V.ValidationRegistry().GetOrLoadAllValidators() if v.GetMetadata().name not in minwarp]
    out = []
    for err in V.ValidationContext(core).Validate(stage):
        kind = "warning" if err.GetType() == V.ValidationErrorType.Warn else "error"
        if err.GetType() == V.ValidationErrorType.Info:
            continue
        sites = [str(site.GetPrim().GetPath()) for site in err.GetSites() if site.GetPrim()]
        where = f"{sites[0]}: " if sites and sites[0] != "/" else ""
        name = err.GetValidator().GetMetadata().name if err.GetValidator() else err.GetName()
        out.append((kind, f"{path}: {where}{' '.join(err.GetMessage().split())} ({name})"))
    if is_plan:
        out += [("error", m) for m in validate(path)]
    return sorted(out, key=lambda e: (e[0] != "error", e[1]))


def validate(path) -> list[str]:
    """Run the minwarp validators on the layer at ``path``; one-line messages, empty when valid."""
    from pxr import Tf, Usd, UsdValidation as V

    validators = register_validators()
    if not os.path.isfile(path):
        return [f"{path}: no such file"]
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    except Tf.ErrorException as err:
        return [f"{path}: not a readable USD layer ({' '.join(str(err).split())[:200]})"]
    msgs = []
    prim = stage.GetDefaultPrim()
    if not prim or prim.GetTypeName() != reg.PLAN_TYPE:
        msgs.append(f"{path}: default prim is not a {reg.PLAN_TYPE}")
    return msgs + sorted(e.GetMessage() for e in V.ValidationContext(validators).Validate(stage))
