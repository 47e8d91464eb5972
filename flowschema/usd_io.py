"""Plan layers: an :class:`Ldi` + :class:`FlowModel` (later a Plan) as ``flow.usdc`` + EXR side-cars.

Layout of ``DIR/flow.usdc`` (the schema is ``usd_plugin/schema.usda``)::

    /MinwarpPlan            MinwarpPlan_1, default prim; scene (relative asset path), camera,
                            frame, resolution, sample domain, lights; plan attributes (empty
                            while ``minwarp:contents = "flow"``); MinwarpLdiLayerAPI_1:layer<k>
    /MinwarpPlan/FlowModel  MinwarpFlowModel_1: kernel, a, degree, K pilots, condition number,
                            layerSources (one string per flow layer f < F)
    DIR/flow.ldi.exr        the LDI, exactly as :meth:`Ldi.write_exr` writes it (always FLOAT /
                            UINT: the LDI ignores ``precision``); one part per LDI layer
                            (``layer<k>``)
    DIR/flow.flow.exr       the flow model (cardinal form, see flowschema/flow.py) per pixel, one
                            part per *flow* layer, ``flow<f>`` for f < F (named ``flow`` so they
                            are never mistaken for the LDI's ``layer<k>``: F may exceed L), ZIP:

    ======================  ============  ==============================================
    channels                type          meaning
    ======================  ============  ==============================================
    root.X, root.Y, root.Z  FLOAT         flow at s = 0: screen x, y (pixels), depth (scene units)
    valid                   UINT          1 where the pixel carries flow, else 0
    pilot<i>.X, .Y, .Z      HALF | FLOAT  pilot offset f(0, s_i) - root, i < K (``precision``)
    ======================  ============  ==============================================

    No polynomial channels: ``poly_degree`` only changes the K cardinal coefficients c(s),
    which are computed from the pilots. The header metadata (JSON, every part) holds
    ``format = "minwarp.flow"``, ``version``, ``pilots`` (K), ``precision`` and
    ``layer_sources`` (the same list as ``minwarp:flow:layerSources``).

Flow layer sources (``FlowModel.layer_sources``, F entries): ``surface:<k>`` (geometric flow of
LDI layer k) or ``shadow:<k>:<light>`` (shadow flow of LDI layer k's visibility of light index
``light`` in ``minwarp:lights:paths``); indices plain decimal, k < L, light < n_lights, no
repeats. Writing and reading refuse anything else with a MinwarpError.

A plan layer and its side-cars share a content id (:func:`content_id`, SHA-256 of the side-cars'
pixels): ``customData["minwarp:contentId"]`` on ``/MinwarpPlan`` and ``minwarp:contentId`` in each
side-car's metadata. Reading compares them, so a side-car of another plan is refused, and
recomputes the id from the pixels read, so a corrupt pixel (an uncompressed EXR chunk has no
checksum) is refused too (~1 s per megapixel of plan at SHA-256's ~0.7 GB/s here). Reading
also refuses attributes whose authored type is not the schema's, and non-finite values where
the format gives them no meaning (plan samples, bounds and weights; flow of valid pixels; the
LDI of covered texels); last, it compares ``customData["minwarp:digest"]`` (:func:`values_digest`)
with the values read, so a corrupt value that still reads as a valid number is refused too.

Every schema attribute is authored explicitly (stock USD without the plugin reads all of it);
asset paths are relative to the layer; the layer sublayers and references nothing, and the
scene file is only read. All files of one write go to temporary names first and are renamed
into place together at the end (side-cars first, the layer last); on failure the temporaries
are removed and earlier files stay as they were. Round trips are exact, except the pilot
offsets with ``precision="half"`` (relative error <= 2^-11). ``.usdz`` packages come from
``UsdUtils.CreateNewUsdzPackage`` and hold the layer, its side-cars and the scene with its own
dependencies (``minwarp:scene`` is an asset dependency); side-cars are read from inside them.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import re
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from flowschema import atomic, exr_io
from flowschema.captured import captured_output
from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from flowschema.ldi import UNREAD_FIELDS, Ldi, unread_channels
from flowschema.plan_io import (LEVELS_KEY, check_schema_types, finite_or_error, plan_info, plan_values,
                                read_plan_prim, read_timings, schema_value, timings_path)
from usd_plugin import register as reg
from usd_plugin.errors import MinwarpError
from usd_plugin.validators import (FLOW_SIDE_CAR_FORMAT, asset_as_file, flow_channel_names,
                                   flow_part_name, layer_source_problems, ldi_layer_names)

CONTENT_ID = "minwarp:contentId"
"""Key of :func:`content_id` in the plan prim's customData and in each side-car's metadata."""
DIGEST = "minwarp:digest"
"""Key of :func:`values_digest` in the plan prim's customData."""
PLAN_PATH = "/MinwarpPlan"
FLOW_PATH = "/MinwarpPlan/FlowModel"
PRECISIONS = {"half": np.float16, "float": np.float32}
HALF_MAX = 65504.0
_LAYER_SUFFIXES = (".usdc", ".usda", ".usd")


# --- writing ------------------------------------------------------------------------------------

def write_plan(path, ldi: Ldi, flow: FlowModel, plan, scene_path, precision: str = "half") -> Path:
    """:func:`write_flow` plus the :class:`flowschema.plan.Plan` on the same prim (``contents = plan``)."""
    return write_flow(path, ldi, flow, scene_path, precision, plan=plan)


def write_flow(path, ldi: Ldi, flow: FlowModel, scene_path, precision: str = "half", plan=None) -> Path:
    """Write ``ldi`` and ``flow`` as the plan layer ``path`` (.usdc/.usda/.usd/.usdz) with side-cars.

    ``scene_path`` is the USD scene the LDI was rendered from; it must exist and is recorded
    relative to the layer. ``precision`` ("half" | "float") is the EXR pixel type of the pilot
    offsets (``flow.weights``). ``flow.layer_sources`` must name LDI layers and lights of ``ldi``.
    Returns ``path``. MinwarpError for bad arguments; nothing is left half-written.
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
        raise MinwarpError(f"{path}: flow pilot offsets (FlowModel.weights) exceed the half range ({HALF_MAX}); "
                           f"write with --precision float")
    if plan is not None and plan.domain.names != flow.domain.names:
        raise MinwarpError(f"{path}: the plan's domain {plan.domain.names} is not the flow's {flow.domain.names}")
    if path.suffix == ".usdz":
        return _write_usdz(path, ldi, flow, scene.resolve(), precision, plan)
    weights = flow.weights.astype(PRECISIONS[precision])
    out_dir = path.parent.resolve()
    scene_rel = _relative(scene.resolve(), out_dir)
    stem = path.name[: -len(path.suffix)]
    ldi_name, flow_name = f"{stem}.ldi.exr", f"{stem}.flow.exr"
    ldi_rel = dataclasses.replace(ldi, scene_path=scene_rel)
    ldi_parts, flow_parts = ldi_rel.exr_parts(), _flow_parts(flow, weights)
    ldi_meta = ldi_rel.metadata()
    flow_meta = {"format": FLOW_SIDE_CAR_FORMAT, "version": reg.SCHEMA_VERSION, "pilots": flow.n_pilots,
                 "precision": precision, "layer_sources": list(flow.layer_sources)}
    cid = content_id((ldi_parts, ldi_meta), (flow_parts, flow_meta))
    ldi_meta[CONTENT_ID] = flow_meta[CONTENT_ID] = cid
    writers = []
    if plan is not None:
        timings = json.dumps(plan.planning_seconds, sort_keys=True, indent=1)
        writers.append((timings_path(path).name, lambda tmp: tmp.write_text(timings)))
    _commit(out_dir, writers + [
        (ldi_name, lambda tmp: exr_io.encode_parts(tmp, ldi_parts, ldi_meta)),
        (flow_name, lambda tmp: exr_io.encode_parts(tmp, flow_parts, flow_meta)),
        (path.name, lambda tmp: _export(_stage(ldi, flow, scene_rel, precision, (ldi_name, flow_name),
                                               plan_values(plan) if plan else None, cid,
                                               layer_info=scene_layer_info(scene)), tmp)),
    ])
    _forget_cached(path)
    return path


def _check_layer_sources(sources, n_ldi_layers: int, n_lights: int, where: str) -> None:
    """MinwarpError naming ``where`` and the first bad entry (and how many more) of ``sources``."""
    problems = layer_source_problems(sources, n_ldi_layers, n_lights)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise MinwarpError(f"{where} {problems[0]}{more}")


def _check_shapes(ldi: Ldi, flow: FlowModel) -> None:
    sources = flow.layer_sources
    if isinstance(sources, str) or not all(isinstance(x, str) for x in sources):
        raise MinwarpError(f"FlowModel.layer_sources must be a sequence of strings, got {sources!r}")
    _check_layer_sources(list(sources), ldi.layer_count, len(ldi.light_paths), "FlowModel.layer_sources")
    if flow.time_kinks and "time" not in flow.domain.names:
        raise MinwarpError(f"FlowModel.time_kinks {tuple(flow.time_kinks)} without a time dimension")
    fhw = (len(sources), *ldi.depth.shape[1:])
    k, n_d = flow.n_pilots, flow.domain.n_d
    expect = {"root": (*fhw, 3), "weights": (*fhw, k, 3), "valid": fhw, "pilots": (k, n_d)}
    for name, shape in expect.items():
        if tuple(getattr(flow, name).shape) != shape:
            got = getattr(flow, name).shape
            raise MinwarpError(f"FlowModel.{name} has shape {got}, expected {shape} "
                               f"({len(sources)} flow layers of this LDI, K = {k})")


def _relative(target: Path, start: Path) -> str:
    """Asset path of ``target`` relative to directory ``start``, always anchored (./ or ../)."""
    rel = Path(os.path.relpath(target, start)).as_posix()
    return rel if rel.startswith("../") else "./" + rel


def _flow_parts(flow: FlowModel, weights: np.ndarray) -> list:
    """One part ``flow<f>`` per flow layer, channels in :func:`flow_channel_names` order."""
    parts = []
    for layer in range(len(flow.layer_sources)):
        ch = {f"root.{c}": np.ascontiguousarray(flow.root[layer, ..., i], np.float32)
              for i, c in enumerate("XYZ")}
        ch["valid"] = flow.valid[layer].astype(np.uint32)
        for t in range(flow.n_pilots):
            for i, c in enumerate("XYZ"):
                ch[f"pilot{t}.{c}"] = np.ascontiguousarray(weights[layer, ..., t, i])
        assert list(ch) == flow_channel_names(flow.n_pilots)
        parts.append((flow_part_name(layer), ch))
    return parts


def content_id(*side_cars: tuple[list, dict]) -> str:
    """32 hex digits of SHA-256 over each side-car ``(parts, metadata)``: its header metadata
    (JSON, sorted keys, without the scene path, which is relative to wherever the layer is) and
    every part name, channel name, dtype, shape and pixel, in order: the id that ties a plan layer
    to the side-cars written with it.

    Two plans of the same shot with different settings (or any changed pixel) get different
    ids; a side-car copied in from another plan is then one clear line instead of a silently
    wrong image. SHA-256 runs at ~0.7 GB/s here (hardware SHA): ~1 s for a 1-megapixel plan.
    """
    digest = hashlib.sha256()
    for parts, metadata in side_cars:
        _hash_side_car(digest, parts, metadata)
    return digest.hexdigest()[:32]


def _hash_side_car(digest, parts: list, metadata: dict) -> None:
    """Feed one side-car ``(parts, metadata)`` to ``digest`` as :func:`content_id` does."""
    header = {k: v for k, v in metadata.items() if k not in ("scene_path", CONTENT_ID)}
    digest.update(json.dumps(header, sort_keys=True, default=str).encode() + b"\0")
    for name, channels in parts:
        digest.update(name.encode() + b"\0")
        for cname, arr in sorted(channels.items()):  # OpenEXR reads channels back sorted by name
            arr = np.ascontiguousarray(arr)
            digest.update(f"{cname}:{arr.dtype.str}:{arr.shape}".encode() + b"\0")
            digest.update(memoryview(arr).cast("B"))


def values_digest(*prims) -> str:
    """32 hex digits of SHA-256 over the applied API schemas and every authored attribute of ``prims``: name, authored type
    and value (arrays as their bytes; asset paths by their file name, since a usdz package
    rewrites their folders), in name order.

    Stored in the plan prim's customData when the layer is written and checked when it is read,
    so a value changed by a corrupt byte (a flipped bit in the samples or the aggregation
    weights reads as a valid number) is a clear error instead of a silently different image. A
    tool that edits a plan layer on purpose removes ``customData["minwarp:digest"]`` (then
    nothing is checked) or writes the layer again with :func:`write_plan`.
    """
    digest = hashlib.sha256()
    for prim in prims:
        digest.update(str(prim.GetPath()).encode() + b"\0")
        digest.update(" ".join(prim.GetAppliedSchemas()).encode() + b"\0")  # the LDI layers
        for attr in sorted(prim.GetAuthoredAttributes(), key=lambda a: a.GetName()):
            specs = attr.GetPropertyStack()
            type_name = str(specs[0].typeName) if specs else str(attr.GetTypeName())
            digest.update(f"{attr.GetName()}:{type_name}".encode() + b"\0")
            digest.update(_value_bytes(attr.Get()))
        levels = prim.GetCustomDataByKey(LEVELS_KEY)  # a plan's nested levels (issue 12), when it has them
        if isinstance(levels, dict):
            for key in sorted(levels):
                digest.update(f"{LEVELS_KEY}:{key}".encode() + b"\0" + _value_bytes(levels[key]))
    return digest.hexdigest()[:32]


def _value_bytes(value) -> bytes:
    if value is None:
        return b"<none>"
    if hasattr(value, "path") and hasattr(value, "resolvedPath"):  # Sdf.AssetPath
        return b"asset:" + os.path.basename(value.path).encode()  # a usdz package rewrites the folders
    if isinstance(value, str):
        return b"str:" + value.encode()
    if isinstance(value, (bool, int, float)):
        return f"{type(value).__name__}:{value!r}".encode()
    try:
        arr = np.asarray(value)
    except Exception:  # noqa: BLE001 - anything USD hands back has a text form
        arr = None
    if arr is not None and arr.dtype.kind in "biuf":
        return f"{arr.dtype.str}{arr.shape}:".encode() + np.ascontiguousarray(arr).tobytes()
    return b"repr:" + repr(list(value) if hasattr(value, "__len__") else value).encode()


def _export(stage, tmp: Path) -> None:
    try:
        ok = stage.GetRootLayer().Export(str(tmp))
    except RuntimeError as err:  # pxr.Tf.ErrorException, e.g. on a full disk
        raise MinwarpError(f"USD could not write the layer ({' '.join(str(err).split())})") from None
    if not ok:
        raise MinwarpError("USD could not write the layer")


def scene_layer_info(scene) -> dict:
    """The stage metadata a plan layer copies from its scene's root layer so that a DCC opening the
    plan sees the scene's conventions: ``upAxis``, ``metersPerUnit``, ``timeCodesPerSecond`` and
    ``framesPerSecond`` (USD's fallbacks Y, 0.01, 24, 24 where the scene authors none)."""
    from pxr import Sdf, UsdGeom

    layer = Sdf.Layer.FindOrOpen(str(scene))
    root = layer.pseudoRoot if layer is not None else None
    fallbacks = {"upAxis": str(UsdGeom.GetFallbackUpAxis()), "metersPerUnit": UsdGeom.LinearUnits.centimeters,
                 "timeCodesPerSecond": 24.0, "framesPerSecond": 24.0}
    return {key: (root.GetInfo(key) if root is not None and root.HasInfo(key) else value)
            for key, value in fallbacks.items()}


def _stage(ldi: Ldi, flow: FlowModel, scene_rel: str, precision: str, side_cars, plan_values=None,
           cid: str | None = None, layer_info: dict | None = None):
    """An in-memory stage with the plan and flow prims, every schema attribute authored.

    The layer carries the scene's stage metadata (``layer_info``, :func:`scene_layer_info`), the
    plan's frame as its start and end time code, and ``customLayerData["minwarp:version"]`` (the
    minwarp release that wrote it), so UsdValidation's stage-metadata checkers pass and a DCC
    knows the units, axis and frame.

    ``side_cars`` = (LDI file name, flow file name). ``plan_values`` ({attribute: value}, with
    ``minwarp:contents = "plan"``) fills the minwarp:plan:* / minwarp:outputs:* attributes, which
    otherwise get their (empty) schema fallbacks. ``cid`` (:func:`content_id`) goes to the plan
    prim's ``customData["minwarp:contentId"]``.
    """
    ldi_name, flow_name = side_cars
    from pxr import Gf, Sdf, Usd, Vt

    stage = Usd.Stage.CreateInMemory()
    stage.GetRootLayer().documentation = "minwarp plan layer: per-pixel data in the EXR side-cars beside it"
    for key, value in (layer_info or {}).items():
        stage.SetMetadata(key, value)
    stage.SetStartTimeCode(float(ldi.frame))
    stage.SetEndTimeCode(float(ldi.frame))
    stage.GetRootLayer().customLayerData = {"minwarp:version": minwarp_version()}
    plan = stage.DefinePrim(PLAN_PATH, reg.PLAN_TYPE)
    stage.SetDefaultPrim(plan)
    if cid is not None:
        plan.SetCustomDataByKey(CONTENT_ID, cid)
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
    levels = values.pop(LEVELS_KEY, None)  # nested levels: customData (flowschema.plan_io)
    _author(plan, values, defaults=("minwarp:plan:", "minwarp:outputs:"))
    if levels is not None:
        plan.SetCustomDataByKey(LEVELS_KEY, levels)
    model = stage.DefinePrim(FLOW_PATH, reg.FLOW_TYPE)
    _author(model, {
        "minwarp:flow:kernel": flow.kernel,
        "minwarp:flow:kernelScale": float(flow.kernel_scale),
        "minwarp:flow:polyDegree": int(flow.poly_degree),
        "minwarp:flow:timeKinks": Vt.DoubleArray([float(k) for k in flow.time_kinks]),
        "minwarp:flow:pilotCount": flow.n_pilots,
        "minwarp:flow:pilots": Vt.DoubleArray.FromNumpy(np.ascontiguousarray(flow.pilots, np.float64).ravel()),
        "minwarp:flow:conditionNumber": float(flow.condition_number),
        "minwarp:flow:layerSources": list(flow.layer_sources),
        "minwarp:flow:file": Sdf.AssetPath("./" + flow_name),
        "minwarp:flow:precision": precision,
    })
    plan.SetCustomDataByKey(DIGEST, values_digest(plan, model))
    return stage


def minwarp_version() -> str:
    """The installed minwarp release (``unknown`` when run from a tree that is not installed)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("minwarp")
    except PackageNotFoundError:
        return "unknown"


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
    """Write each ``(name, write(tmp_path))`` in ``out_dir`` together (:func:`flowschema.atomic.commit`)."""
    atomic.commit([(out_dir / name, write) for name, write in writers])


def _forget_cached(path: Path) -> None:
    """Make USD re-read ``path`` if a layer of that name is still open in this process."""
    from pxr import Sdf

    layer = Sdf.Layer.Find(str(path))
    if layer is not None:
        layer.Reload(force=True)


def _write_usdz(path: Path, ldi, flow, scene: Path, precision, plan=None) -> Path:
    """write_flow into a temporary directory beside ``path``, then pack it into ``path``."""
    work = atomic.temp_folder(path)
    try:
        layer = work / (path.stem + ".usdc")
        write_flow(layer, ldi, flow, scene, precision, plan=plan)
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
        if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(layer_path)), str(tmp)):
            raise MinwarpError(f"{usdz_path}: UsdUtils.CreateNewUsdzPackage failed for {layer_path}")

    _commit(usdz_path.parent.resolve(), [(usdz_path.name, pack)])
    _forget_cached(usdz_path)
    return usdz_path


# --- reading ------------------------------------------------------------------------------------

PROBE_SECONDS = 120.0
"""How long :func:`probe_layer` lets USD read a layer before it calls the layer unreadable."""
PROBE_MEMORY = 4 << 30
"""Bytes of address space :func:`probe_layer`'s child may add to what it inherited."""


def probe_layer(path) -> None:
    """Read the plan layer once in a child process, so that a corrupt file which makes usd-core's
    C++ crash (seen: SIGSEGV in ``UsdStage::Open`` on a .usdc with 24 bytes set to 0xFF), allocate
    without end or hang is one MinwarpError line here instead of killing the command.

    The child runs :func:`info` (the stage, every value, the digest) under an address-space limit
    (:data:`PROBE_MEMORY` more than it inherited) and is killed after :data:`PROBE_SECONDS`. Any
    ordinary error is left to the caller's own read, which reports it. A process that has started no
    thread since this module was imported (a command that probes first, as ``minwarp`` does; numpy's
    BLAS threads exist from the start and stay idle) forks: about 20-50 ms. A process that has
    (USD's TBB workers, OpenImageIO's pool, numba's) must not fork: its child can wait forever on a
    pool whose threads were not copied (seen in the test suite: a 1 kB usda "hung" for 120 s); it
    starts a fresh interpreter instead (~1 s). A no-op without ``os.fork``.
    """
    path = Path(path)
    if not hasattr(os, "fork") or not path.is_file():
        return
    if _thread_count() > _THREADS_AT_IMPORT:
        code, reason = _probe_spawned(path)
    else:
        code, reason = _probe_forked(path)
    if code is None:
        raise MinwarpError(f"{path}: USD did not finish reading this layer in {PROBE_SECONDS:.0f} s: "
                           f"the file is corrupt")
    if code < 0:
        import signal

        raise MinwarpError(f"{path}: usd-core crashed reading this layer ({signal.Signals(-code).name}): "
                           f"the file is corrupt")
    if code == 3:
        raise MinwarpError(f"{path}: reading this layer needs more than {PROBE_MEMORY >> 30} GiB: the file is corrupt")
    if code == 4:
        raise MinwarpError(f"{path}: the layer could not be read ({reason}): the file is corrupt")


def _thread_count() -> int:
    """Native threads of this process (Linux /proc; 1 where unknown)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Threads:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 1


#: native threads when this module was imported (numpy's BLAS pool among them)
_THREADS_AT_IMPORT = 0


def _probe_child(path: Path) -> tuple[int, bytes]:
    """In the probing child: the exit code and reason of reading ``path`` (0 ok, 2 an ordinary
    MinwarpError, 3 out of memory, 4 anything else)."""
    import resource

    try:
        inherited = int(Path("/proc/self/statm").read_text().split()[0]) * os.sysconf("SC_PAGE_SIZE")
        _, hard = resource.getrlimit(resource.RLIMIT_AS)
        limit = inherited + PROBE_MEMORY if hard == resource.RLIM_INFINITY else min(hard, inherited + PROBE_MEMORY)
        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
        info(path)
    except MemoryError:
        return 3, b""
    except MinwarpError:
        return 2, b""  # an ordinary bad input: the caller's own read says what is wrong
    except BaseException as err:  # noqa: BLE001 - what would be a traceback in the caller
        return 4, " ".join(f"{type(err).__name__}: {err}".split())[:300].encode()
    return 0, b""


def _probe_main(path: str) -> None:
    """Entry of the spawned probe (``python -c``): the reason on stdout, the code as exit status."""
    import faulthandler

    faulthandler.disable()  # a crash is the parent's to report, in one line
    code, reason = _probe_child(Path(path))
    sys.stdout.buffer.write(reason)
    sys.stdout.flush()
    os._exit(code)


def _probe_spawned(path: Path) -> tuple[int | None, str]:
    import subprocess

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    try:
        proc = subprocess.run([sys.executable, "-c", "import sys; from flowschema.usd_io import _probe_main; "
                               "_probe_main(sys.argv[1])", str(path)],
                              capture_output=True, timeout=PROBE_SECONDS, env=env)
    except subprocess.TimeoutExpired:
        return None, ""
    return proc.returncode, proc.stdout.decode("utf-8", "replace")


def _probe_forked(path: Path) -> tuple[int | None, str]:
    import faulthandler
    import signal

    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: no output, no cleanup handlers, just an exit status (and a reason)
        os.close(read_end)
        code, reason = 4, b""
        try:
            faulthandler.disable()
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(devnull, 2)
            code, reason = _probe_child(path)
            os.write(write_end, reason)
        finally:
            os._exit(code)
    os.close(write_end)
    deadline = time.monotonic() + PROBE_SECONDS
    try:
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() > deadline:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return None, ""
            time.sleep(0.005)
        reason = os.read(read_end, 4096).decode("utf-8", "replace")
    finally:
        os.close(read_end)
    if os.WIFSIGNALED(status):
        return -os.WTERMSIG(status), reason
    return os.WEXITSTATUS(status), reason


def _one_line_usd_errors(read):
    """A public reader whose USD errors (``Tf.ErrorException``, e.g. a value the crate cannot
    unpack) are one MinwarpError line naming the file, like every other bad input, and which
    prints nothing: what USD prints about a corrupt layer is dropped (the checks say what is wrong)."""

    @functools.wraps(read)
    def wrapper(path, *args, **kwargs):
        from pxr import Tf

        try:
            with captured_output():  # USD prints warnings of corrupt layers (schema composition, madvise)
                return read(path, *args, **kwargs)
        except Tf.ErrorException as err:
            raise MinwarpError(f"{path}: corrupt USD layer ({tf_error_message(err)})") from None
        except UnicodeDecodeError as err:
            raise MinwarpError(f"{path}: corrupt USD layer (text that is not UTF-8: {err.reason})") from None

    return wrapper


def _open_plan(path):
    """(stage, plan prim, flow prim) of a plan layer; MinwarpError naming the file otherwise."""
    from pxr import Tf, Usd

    path = Path(path)
    if path.is_dir():
        raise MinwarpError(f"{path}: is a folder, not a plan layer")
    if not path.is_file():
        raise MinwarpError(f"{path}: no such file")
    with captured_output():  # usda parser and crate warnings: the checks below say what is wrong
        try:
            stage, error = Usd.Stage.Open(str(path), Usd.Stage.LoadNone), None
        except Tf.ErrorException as err:
            stage, error = None, tf_error_message(err)
    if error is not None:
        raise MinwarpError(f"{path}: not a readable USD layer ({error})")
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
    check_schema_types(plan, str(path))
    check_schema_types(flows[0], str(path))
    return stage, plan, flows[0]


def _check_digest(path, plan, model) -> None:
    """After every specific check has passed: MinwarpError when a value differs from the one
    written (:func:`values_digest`), which no range check can see."""
    ours = plan.GetCustomData().get("minwarp")
    if ours is not None and (not isinstance(ours, dict) or not set(ours) <= {"contentId", "digest", "levels"}):
        raise MinwarpError(f"{path}: {plan.GetPath()} customData 'minwarp' is {ours!r}, not a content id and "
                           f"digest: the file is corrupt")
    stray = sorted(set(plan.GetCustomData()) & {"contentId", "digest", "levels"})
    if stray:  # minwarp's keys outside its dictionary: a moved brace, which would drop the digest silently
        raise MinwarpError(f"{path}: {plan.GetPath()} customData has {', '.join(stray)} outside the 'minwarp' "
                           f"dictionary: the file is corrupt")
    stored = plan.GetCustomDataByKey(DIGEST)
    if stored is not None and stored != values_digest(plan, model):
        raise MinwarpError(f"{path}: the layer's values do not match its digest ({DIGEST}): the file is corrupt "
                           f"or was edited; bake the plan again")


def tf_error_message(err: Exception) -> str:
    """The human part of a ``pxr.Tf.ErrorException``: the quoted messages of its ``Error in ...``
    lines, without the C++ function and source file, the cause first and the
    "Failed to open layer" summary left out when there is a cause."""
    found = re.findall(r" : '(.*)'\s*$", str(err), flags=re.MULTILINE)
    causes = [m for m in found if not m.startswith("Failed to open layer")] or found
    return "; ".join(causes) if causes else " ".join(str(err).split())


def _req(prim, name, path):
    return schema_value(prim, name, path)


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


@_one_line_usd_errors
def read_flow(path) -> tuple[Ldi, FlowModel, dict]:
    """Read a layer written by :func:`write_flow` (also a .usdz): ``(ldi, flow, meta)``.

    ``meta`` is :func:`info`. ``ldi.scene_path`` is the scene resolved against the layer.
    MinwarpError (one line naming the file and attribute) for anything wrong.
    """
    stage, plan, model, ldi, flow, meta = _read_flow(path)
    _check_digest(path, plan, model)
    return ldi, flow, meta


@_one_line_usd_errors
def read_plan(path, ldi_fields: str = "all"):
    """Read a layer written by :func:`write_plan`: ``(ldi, flow, plan, meta)``.

    ``ldi_fields``: ``"all"``, or ``"replay"``: the LDI channels no executor reads
    (:data:`flowschema.ldi.UNREAD_FIELDS`: positions, normals, triangle ids, barycentrics) are
    dropped as the side-car is decoded (hashed first: the content id still covers every pixel),
    and those fields hold zeros that take no memory."""
    if ldi_fields not in ("all", "replay"):
        raise ValueError(f"ldi_fields must be 'all' or 'replay', got {ldi_fields!r}")
    stage, prim, model, ldi, flow, meta = _read_flow(path, tuple(UNREAD_FIELDS) if ldi_fields == "replay" else ())
    plan = read_plan_prim(prim, flow.domain, tuple(meta["resolution"]), str(path))
    plan.planning_seconds = read_timings(path)
    _check_digest(path, prim, model)
    del stage
    return ldi, flow, plan, meta


def _read_flow(path, unread: tuple[str, ...] = ()):
    """:func:`read_flow`'s work without the digest check: ``(stage, plan prim, flow prim, ldi, flow, meta)``.
    ``unread``: LDI fields not loaded (:meth:`flowschema.ldi.Ldi.from_parts`)."""
    stage, plan, model = _open_plan(path)
    meta = _info(path, plan, model)
    layers = ldi_layer_names(plan)
    ldi_file = _ldi_side_car(path, plan)
    expected = plan.GetCustomDataByKey(CONTENT_ID)
    digest = hashlib.sha256()  # content_id, fed side-car by side-car as they are read
    hash_ldi = (lambda parts, m: _hash_side_car(digest, parts, m)) if expected is not None else None
    ldi_parts, ldi_meta = _read_side_car(
        ldi_file, lambda local: exr_io.read_parts(local, skip=unread_channels(unread), visit=hash_ldi))
    _check_content_id(path, plan, ldi_file, ldi_meta)
    ldi = Ldi.from_parts(ldi_parts, ldi_meta, ldi_file, unread=unread)
    del ldi_parts
    w, h = meta["resolution"]
    if (ldi.layer_count, ldi.width, ldi.height) != (len(layers), w, h):
        raise MinwarpError(f"{path}: LDI side-car holds {ldi.layer_count} layers of {ldi.width}x{ldi.height}, "
                           f"the layer promises {len(layers)} of {w}x{h}")
    if (ldi.frame, ldi.time, ldi.camera.prim_path) != (meta["frame"], meta["time_code"], meta["camera"]):
        raise MinwarpError(f"{path}: LDI side-car {ldi_file} is of frame {ldi.frame} (time {ldi.time}, camera "
                           f"{ldi.camera.prim_path}), the layer's of frame {meta['frame']} (time {meta['time_code']}, "
                           f"camera {meta['camera']})")
    ldi = dataclasses.replace(ldi, scene_path=meta["scene_path"])
    _check_layer_sources(meta["flow_layers"], ldi.layer_count, len(ldi.light_paths),
                         f"{path}: {model.GetPath()}.minwarp:flow:layerSources")
    flow, flow_parts, flow_meta = _read_flow_model(path, plan, model, meta, ldi.depth.shape[1:])
    if expected is not None:
        _hash_side_car(digest, flow_parts, flow_meta)
    del flow_parts
    if expected is not None and digest.hexdigest()[:32] != expected:
        raise MinwarpError(f"{path}: the side-cars' pixels do not match the layer's content id ({CONTENT_ID}): "
                           f"a side-car is corrupt; bake the plan again")
    return stage, plan, model, ldi, flow, meta


def _read_side_car(resolved: str, read):
    """``read(local_path)`` on a side-car, messages naming the resolved asset instead of a temp copy."""
    try:
        with asset_as_file(resolved) as local:
            try:
                return read(local)
            except MinwarpError as err:
                raise MinwarpError(str(err).replace(local, resolved)) from None
    except OSError as err:
        raise MinwarpError(f"{resolved}: cannot read the side-car ({err.strerror or err})") from None


def _check_content_id(path, plan, side_car: str, side_meta: dict) -> None:
    """MinwarpError when the plan layer and a side-car were not written together (:func:`content_id`).

    Layers and side-cars written before content ids existed carry none and are not checked.
    """
    expected = plan.GetCustomDataByKey(CONTENT_ID)
    found = side_meta.get(CONTENT_ID)
    if expected is None and found is None:
        return
    if expected != found:
        raise MinwarpError(f"{path}: side-car {side_car} belongs to another plan (content id {found or 'none'}, "
                           f"the layer's is {expected or 'none'}): bake the plan again or restore its side-cars")


def _read_flow_model(path, plan, model, meta, hw) -> tuple[FlowModel, list, dict]:
    """The flow model of the layer, with the side-car's parts and metadata as read."""
    domain = _domain(plan, path)
    k, sources = meta["n_pilots"], meta["flow_layers"]
    pilots = np.array(_req(model, "minwarp:flow:pilots", path), np.float64)
    if pilots.size != k * domain.n_d:
        raise MinwarpError(f"{path}: {model.GetPath()}.minwarp:flow:pilots has {pilots.size} values, "
                           f"expected {k} x {domain.n_d}")
    resolved = _side_car(model, "minwarp:flow:file", path)
    parts, side_meta = _read_side_car(resolved, exr_io.read_parts)
    _check_content_id(path, plan, resolved, side_meta)
    if side_meta.get("format") != FLOW_SIDE_CAR_FORMAT:
        raise MinwarpError(f"{resolved}: not a minwarp flow side-car (format {side_meta.get('format')!r})")
    if int(side_meta.get("version", 0)) > reg.SCHEMA_VERSION:
        raise MinwarpError(f"{resolved}: flow side-car version {side_meta['version']} is newer than this "
                           f"minwarp supports ({reg.SCHEMA_VERSION}); upgrade minwarp")
    if side_meta.get("layer_sources") != sources or side_meta.get("pilots") != k:
        raise MinwarpError(f"{resolved}: flow side-car holds flow layers {side_meta.get('layer_sources')} with "
                           f"{side_meta.get('pilots')} pilots, the layer promises {sources} with {k}")
    by_name = dict(parts)
    f_count = len(sources)
    root = np.empty((f_count, *hw, 3), np.float32)
    pilot_type = PRECISIONS.get(meta["precision"])
    # the offsets stay in the side-car's precision: half holds them exactly, in half the bytes
    weights = np.empty((f_count, *hw, k, 3), np.float16 if pilot_type == np.float16 else np.float32)
    valid = np.empty((f_count, *hw), bool)
    for layer in range(f_count):
        name = flow_part_name(layer)
        ch = by_name.get(name)
        if ch is None:
            raise MinwarpError(f"{resolved}: flow side-car lacks part {name!r} (flow layer {sources[layer]!r})")
        missing = [c for c in flow_channel_names(k) if c not in ch]
        if missing:
            raise MinwarpError(f"{resolved}: flow side-car part {name} lacks channel {missing[0]!r}")
        if ch["valid"].shape != tuple(hw):
            raise MinwarpError(f"{resolved}: flow side-car part {name} is {ch['valid'].shape}, the LDI is {tuple(hw)}")
        for cname, values in ch.items():
            want = np.uint32 if cname == "valid" else np.float32 if cname.startswith("root.") else pilot_type
            if values.dtype != want:
                raise MinwarpError(f"{resolved}: flow side-car part {name} channel {cname} is {values.dtype}, "
                                   f"expected {np.dtype(want) if want else 'half or float'}")
        for i, c in enumerate("XYZ"):
            root[layer, ..., i] = ch[f"root.{c}"]
            for t in range(k):
                weights[layer, ..., t, i] = ch[f"pilot{t}.{c}"]
        valid[layer] = ch["valid"] != 0
    finite_or_error(root[valid], resolved, "flow root (root.X/Y/Z) of valid pixels")
    finite_or_error(weights[valid], resolved, "pilot offsets (pilot<i>.X/Y/Z) of valid pixels")
    finite_or_error(pilots, f"{path}: {model.GetPath()}", "minwarp:flow:pilots")
    scale = float(_req(model, "minwarp:flow:kernelScale", path))
    if not (math.isfinite(scale) and scale > 0.0):
        raise MinwarpError(f"{path}: {model.GetPath()}.minwarp:flow:kernelScale is {scale}, not a finite scale > 0")
    return FlowModel(
        domain=domain,
        pilots=pilots.reshape(k, domain.n_d),
        root=root,
        weights=weights,
        valid=valid,
        kernel_scale=scale,
        poly_degree=int(_req(model, "minwarp:flow:polyDegree", path)),
        condition_number=float(_req(model, "minwarp:flow:conditionNumber", path)),
        kernel=str(_req(model, "minwarp:flow:kernel", path)),
        layer_sources=tuple(sources),
        time_kinks=tuple(float(k) for k in _req(model, "minwarp:flow:timeKinks", path)),
    ), parts, side_meta


@_one_line_usd_errors
def info(path) -> dict:
    """What a plan layer holds, from the USD layer and its side-cars' headers (no pixels are read); JSON-ready.

    Keys: ``file, schema_version, contents, scene, scene_path, camera, frame, time_code,
    resolution [w, h] (of the LDI, the plan and the replay: the output frame plus the guard band),
    guard_band (pixels on each side), output_resolution [w, h] (of the images written), domain [{name, lo, hi}], skipped_dimensions [{name, reason}], n_pilots,
    kernel, kernel_scale, poly_degree, condition_number (None if NaN), precision,
    flow_layers [source string per flow layer], lights [{path, kind}],
    ldi_layers [{name, file, part, coverage, depth_range}]``.
    """
    _, plan, model = _open_plan(path)
    out = _info(path, plan, model)
    # the side-cars' headers (no pixels): they must be this layer's, and the LDI's holds the guard band
    ldi_file = _ldi_side_car(path, plan)
    ldi_meta = _read_side_car(ldi_file, exr_io.read_metadata)
    _check_content_id(path, plan, ldi_file, ldi_meta)
    flow_file = _side_car(model, "minwarp:flow:file", path)
    _check_content_id(path, plan, flow_file, _read_side_car(flow_file, exr_io.read_metadata))
    if ldi_meta.get("format") != "minwarp.ldi":
        raise MinwarpError(f"{ldi_file}: not a minwarp LDI file (format {ldi_meta.get('format')!r})")
    extra = ldi_meta.get("extra", {})
    g = extra.get("guard_band", 0) if isinstance(extra, dict) else None
    if not isinstance(g, int) or g < 0 or 2 * g >= min(out["resolution"]):
        raise MinwarpError(f"{ldi_file}: guard_band {g!r} does not fit the layer's "
                           f"{out['resolution'][0]}x{out['resolution'][1]} frame")
    out["guard_band"] = g
    out["ldi_extra"] = {k: extra[k] for k in ("ldi_spp", "layer_choice", "max_layers") if k in extra}
    out["output_resolution"] = [out["resolution"][0] - 2 * g, out["resolution"][1] - 2 * g]
    _check_digest(path, plan, model)
    return out


def _ldi_side_car(path, plan) -> str:
    """The one EXR side-car that every LDI layer of the plan prim names, resolved."""
    files = {_side_car(plan, f"{reg.LDI_LAYER_PREFIX}:{n}:file", path) for n in ldi_layer_names(plan)}
    if len(files) != 1:
        raise MinwarpError(f"{path}: {plan.GetPath()}: LDI layers must share one side-car file, found {len(files)}")
    return files.pop()


_PLAN_KEYS = {"schema_version": ("minwarp:schemaVersion", int), "contents": ("minwarp:contents", str),
              "camera": ("minwarp:cameraPath", str), "frame": ("minwarp:frame", float),
              "time_code": ("minwarp:timeCode", float)}
_FLOW_KEYS = {"n_pilots": ("minwarp:flow:pilotCount", int), "kernel": ("minwarp:flow:kernel", str),
              "kernel_scale": ("minwarp:flow:kernelScale", float), "poly_degree": ("minwarp:flow:polyDegree", int),
              "time_kinks": ("minwarp:flow:timeKinks", lambda v: [float(k) for k in v]),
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
    out["flow_layers"] = [str(v) for v in r(model, "minwarp:flow:layerSources")]
    out["lights"] = [{"path": p, "kind": str(k)}
                     for p, k in zip(r(plan, "minwarp:lights:paths"), r(plan, "minwarp:lights:kinds"))]
    out["ldi_layers"] = []
    for name in ldi_layer_names(plan):
        pre = f"{reg.LDI_LAYER_PREFIX}:{name}:"
        out["ldi_layers"].append({"name": name, "file": r(plan, pre + "file").path, "part": str(r(plan, pre + "part")),
                                  "coverage": float(r(plan, pre + "coverage")),
                                  "depth_range": [float(v) for v in r(plan, pre + "depthRange")]})
    if out["contents"] == "plan":
        p = read_plan_prim(plan, _domain(plan, path), tuple(out["resolution"]), str(path))
        p.planning_seconds = read_timings(path)
        out.update(plan_info(p, os.path.getsize(path) if os.path.isfile(path) else None))
    return out


_THREADS_AT_IMPORT = _thread_count()
