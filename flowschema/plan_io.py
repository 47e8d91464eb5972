"""The plan part of the ``MinwarpPlan_1`` prim: :class:`Plan` ↔ ``minwarp:plan:*`` attributes.

The layout (every value authored, so stock USD reads it without the plugin):

- ``minwarp:plan:samples`` double[] n_s x n_d row-major, samples in traversal order (0 = root);
- ``minwarp:plan:treeParent`` / ``treeChild`` int[] n_s - 1 edges, step i = edge (parent[i], i);
  separate ``int[]`` arrays because usdc compresses them and not ``int2[]``;
  ``minwarp:plan:order`` int[] is the identity (the samples are stored in traversal order);
- ``minwarp:plan:stackPops`` / ``stackPushes`` int[] n_s (see :mod:`flowschema.plan`);
- ``minwarp:plan:tileClusters`` int[] n_ty x n_tx row-major (-1 = skipped);
  ``clusterBounds`` double[] k x n_d; ``clusterUpdates`` int[] n_s x k (0/1);
- ``minwarp:plan:aggregation:*`` CSR over samples; ``values`` has nnz or 3 nnz entries (RGB
  weights when the domain has a wavelength dimension);
- nested levels (issue 12; only a plan made with a tolerance > 0 has them, so a fixed plan's
  layer is byte for byte what it was): ``customData["minwarp"]["levels"]`` on the plan prim, a
  dictionary ``{tolerance: double, levelP: double[] (L,), sampleLevel: int[] (n_s,)}``
  (:data:`LEVELS_KEY`, :func:`levels_value`; checked on reading: levels rising along the
  traversal from 0, every p finite and > 0);
- ``minwarp:outputs:names/kinds/params`` (params as JSON); ``minwarp:plan:stages/stageSeconds``
  are authored empty: planning times go to ``<layer stem>.timings.json`` beside the layer
  (:func:`timings_path`), so plan layers are byte-identical for the same inputs and seed.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from flowschema.domain import SampleDomain
from flowschema.plan import OutputSpec, Plan
from usd_plugin.errors import MinwarpError
from usd_plugin.validators import check_plan_shapes


def schema_value(prim, name: str, where: str, missing: str = "is not authored"):
    """The authored value of ``prim.name``; MinwarpError ``where: /Prim.name is not authored``.

    Types are checked for the whole prim when the layer is opened (:func:`check_schema_types`).
    """
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        raise MinwarpError(f"{where}: {prim.GetPath()}.{name} {missing}")
    value = attr.Get()
    if value is None:  # authored with a value USD could not read back (a block, a bad crate entry)
        raise MinwarpError(f"{where}: {prim.GetPath()}.{name} has no readable value")
    return value


def check_schema_types(prim, where: str) -> None:
    """MinwarpError for the first authored attribute of ``prim`` that is not what its schema says.

    Three ways a layer can disagree with the schema, each checked:

    - the *authored* type (the strongest spec's ``typeName``) is another one:
      ``UsdAttribute.GetTypeName`` reports the schema's type even then, and ``Get`` returns the
      authored value of the other type;
    - the value held is of another type than the spec claims (a corrupt crate entry), or there
      is none;
    - the attribute has time samples: every plan attribute is a single default value.
    """
    from pxr import Sdf

    definition = prim.GetPrimDefinition()
    for attr in prim.GetAuthoredAttributes():
        declared = definition.GetAttributeDefinition(attr.GetName())
        if not declared:
            continue
        what = f"{where}: {prim.GetPath()}.{attr.GetName()}"
        expected = declared.GetTypeName()
        specs = attr.GetPropertyStack()
        if specs and specs[0].typeName != expected:
            raise MinwarpError(f"{what} is a {specs[0].typeName}, the schema says {expected}")
        if attr.GetNumTimeSamples():
            raise MinwarpError(f"{what} has time samples; plan attributes hold one default value")
        value = attr.Get()
        if value is None:
            raise MinwarpError(f"{what} has no readable value")
        if not _holds(value, expected, Sdf):
            raise MinwarpError(f"{what} holds a {type(value).__name__}, the schema says {expected}")


def _holds(value, expected, Sdf) -> bool:
    """Whether a value read from USD is of the declared ``Sdf.ValueTypeName`` (Python hands back
    ``str`` for token and string, ``float`` for half, float and double)."""
    if isinstance(value, str):
        return expected in (Sdf.ValueTypeNames.String, Sdf.ValueTypeNames.Token)
    if isinstance(value, float):
        return expected in (Sdf.ValueTypeNames.Half, Sdf.ValueTypeNames.Float, Sdf.ValueTypeNames.Double)
    held = Sdf.GetValueTypeNameForValue(value)
    return bool(held) and held.type == expected.type


def finite_or_error(values: np.ndarray, where: str, what: str) -> np.ndarray:
    """``values`` if every entry is finite, else MinwarpError naming ``what`` and the first bad entry."""
    bad = ~np.isfinite(values)
    if bad.any():
        first = int(np.flatnonzero(bad.ravel())[0])
        raise MinwarpError(f"{where}: {what} has {int(bad.sum())} non-finite values "
                           f"(entry {first} is {values.ravel()[first]})")
    return values


#: the plan prim's customData key of the nested levels (``SetCustomDataByKey`` nests at ':')
LEVELS_KEY = "minwarp:levels"


def levels_value(plan: Plan) -> dict | None:
    """The :data:`LEVELS_KEY` customData of ``plan``, None for a fixed plan (tolerance 0)."""
    from pxr import Vt

    if plan.sample_level is None and not plan.tolerance:
        return None
    value = {"tolerance": float(plan.tolerance)}
    if plan.sample_level is not None:
        value["levelP"] = Vt.DoubleArray.FromNumpy(np.ascontiguousarray(plan.level_p, np.float64))
        value["sampleLevel"] = Vt.IntArray.FromNumpy(np.ascontiguousarray(plan.sample_level, np.int32))
    return value


def read_levels(prim, n_s: int, where: str) -> dict:
    """``{tolerance, sample_level, level_p}`` for :class:`Plan` from :data:`LEVELS_KEY`; MinwarpError
    naming the prim when the levels are malformed."""
    value = prim.GetCustomDataByKey(LEVELS_KEY)
    if value is None:
        return {}
    what = f"{where}: {prim.GetPath()} customData {LEVELS_KEY}"
    if not isinstance(value, dict) or not set(value) <= {"tolerance", "levelP", "sampleLevel"}:
        raise MinwarpError(f"{what} is {value!r}, not tolerance, levelP and sampleLevel: the file is corrupt")
    try:
        tolerance = float(value.get("tolerance", 0.0))
        level_p = np.asarray(value["levelP"], np.float64) if "levelP" in value else None
        sample_level = np.asarray(value["sampleLevel"], np.int64) if "sampleLevel" in value else None
    except (AttributeError, TypeError, ValueError) as err:
        raise MinwarpError(f"{what} is not a dictionary of numbers ({err})") from None
    if not (np.isfinite(tolerance) and tolerance >= 0.0):
        raise MinwarpError(f"{what}: tolerance {tolerance} is not a number >= 0")
    if (level_p is None) != (sample_level is None):
        raise MinwarpError(f"{what}: needs both levelP and sampleLevel")
    if level_p is None:
        return {"tolerance": tolerance}
    if (sample_level.shape != (n_s,) or level_p.ndim != 1 or level_p.size < 1 or not np.all(np.isfinite(level_p))
            or np.any(level_p <= 0) or sample_level[0] != 0 or np.any(np.diff(sample_level) < 0)
            or sample_level[-1] >= level_p.size):
        raise MinwarpError(f"{what}: sampleLevel must hold {n_s} levels rising from 0 below {level_p.size} "
                           "and levelP finite p > 0")
    return {"tolerance": tolerance, "sample_level": sample_level.astype(np.int32), "level_p": level_p}


def plan_values(plan: Plan) -> dict:
    """The ``minwarp:plan:*`` / ``minwarp:outputs:*`` attribute values of ``plan``."""
    from pxr import Vt

    n_s = plan.n_samples
    indptr, indices, values = plan.aggregation
    ints = lambda a: Vt.IntArray.FromNumpy(np.ascontiguousarray(a, np.int32).ravel())  # noqa: E731
    doubles = lambda a: Vt.DoubleArray.FromNumpy(np.ascontiguousarray(a, np.float64).ravel())  # noqa: E731
    return {
        "minwarp:contents": "plan",
        "minwarp:plan:p": float(plan.p),
        "minwarp:plan:b": doubles(plan.b),
        "minwarp:plan:seed": int(plan.seed),
        "minwarp:plan:sampleCount": n_s,
        "minwarp:plan:samples": doubles(plan.samples),
        "minwarp:plan:treeParent": ints(plan.parent[1:]),
        "minwarp:plan:treeChild": ints(np.arange(1, n_s)),
        "minwarp:plan:order": ints(np.arange(n_s)),
        "minwarp:plan:stackPops": ints(plan.stack_pops),
        "minwarp:plan:stackPushes": ints(plan.stack_pushes),
        "minwarp:plan:tileSize": int(plan.tile_size),
        "minwarp:plan:clusterCount": int(plan.cluster_bounds.shape[0]),
        "minwarp:plan:tileClusters": ints(plan.tile_clusters),
        "minwarp:plan:clusterBounds": doubles(plan.cluster_bounds),
        "minwarp:plan:clusterUpdates": ints(plan.cluster_updates),
        "minwarp:plan:aggregation:indptr": ints(indptr),
        "minwarp:plan:aggregation:indices": ints(indices),
        "minwarp:plan:aggregation:values": doubles(values),
        "minwarp:outputs:names": [o.name for o in plan.outputs],
        "minwarp:outputs:kinds": [o.kind for o in plan.outputs],
        "minwarp:outputs:params": [json.dumps(o.params, sort_keys=True) for o in plan.outputs],
        # timings differ from run to run: they live in the ``.timings.json`` side-car, so the same
        # inputs and seed give byte-identical plan layers
        "minwarp:plan:stages": [],
        "minwarp:plan:stageSeconds": doubles([]),
        **({LEVELS_KEY: levels} if (levels := levels_value(plan)) is not None else {}),
    }


def read_plan_prim(prim, domain: SampleDomain, resolution: tuple[int, int], where: str) -> Plan:
    """The :class:`Plan` stored on a plan prim; MinwarpError naming ``where`` and the attribute."""

    def get(name, dtype=None):
        value = schema_value(prim, name, where, "is missing")
        return np.asarray(value, dtype) if dtype is not None else value

    if get("minwarp:contents") != "plan":
        raise MinwarpError(f"{where}: holds a flow model but no plan (minwarp:contents = 'flow'); run minwarp plan")
    for name in ("minwarp:plan:samples", "minwarp:plan:clusterBounds", "minwarp:plan:aggregation:values",
                 "minwarp:plan:b", "minwarp:plan:p"):
        finite_or_error(get(name, np.float64), f"{where}: {prim.GetPath()}", name)
    problems = check_plan_shapes(prim)  # lengths and index ranges: a corrupt plan never reaches an executor
    if problems:
        raise MinwarpError(problems[0] + (f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""))
    n_s, n_d = int(get("minwarp:plan:sampleCount")), domain.n_d
    tile = int(get("minwarp:plan:tileSize"))
    k = int(get("minwarp:plan:clusterCount"))
    width, height = resolution
    n_ty, n_tx = -(-height // max(tile, 1)), -(-width // max(tile, 1))
    shapes = {
        "minwarp:plan:samples": n_s * n_d,
        "minwarp:plan:treeParent": max(n_s - 1, 0),
        "minwarp:plan:stackPops": n_s,
        "minwarp:plan:stackPushes": n_s,
        "minwarp:plan:tileClusters": n_ty * n_tx,
        "minwarp:plan:clusterBounds": k * n_d,
        "minwarp:plan:clusterUpdates": n_s * k,
        "minwarp:plan:aggregation:indptr": n_s + 1,
    }
    arrays = {}
    for name, size in shapes.items():
        a = get(name, np.float64 if name.endswith(("samples", "Bounds")) else np.int64)
        if a.size != size:
            raise MinwarpError(f"{where}: {prim.GetPath()}.{name} has {a.size} values, expected {size}")
        arrays[name] = a
    indices = get("minwarp:plan:aggregation:indices", np.int64)
    values = get("minwarp:plan:aggregation:values", np.float64)
    if values.size not in (indices.size, 3 * indices.size):
        raise MinwarpError(f"{where}: {prim.GetPath()}.minwarp:plan:aggregation:values has {values.size} values "
                           f"for {indices.size} indices")
    names, kinds = list(get("minwarp:outputs:names")), list(get("minwarp:outputs:kinds"))
    try:
        params = [json.loads(p) for p in get("minwarp:outputs:params")]
    except ValueError as err:
        raise MinwarpError(f"{where}: {prim.GetPath()}.minwarp:outputs:params holds text that is not JSON ({err})") from None
    if not all(isinstance(p, dict) for p in params):
        raise MinwarpError(f"{where}: {prim.GetPath()}.minwarp:outputs:params must hold JSON objects")
    stages = list(get("minwarp:plan:stages"))
    seconds = get("minwarp:plan:stageSeconds", np.float64)
    parent = np.concatenate([[-1], arrays["minwarp:plan:treeParent"]]).astype(np.int32)
    return Plan(
        domain=domain,
        p=float(get("minwarp:plan:p")),
        b=get("minwarp:plan:b", np.float64),
        samples=arrays["minwarp:plan:samples"].reshape(n_s, n_d),
        parent=parent,
        stack_pops=arrays["minwarp:plan:stackPops"].astype(np.int32),
        stack_pushes=arrays["minwarp:plan:stackPushes"].astype(np.uint8),
        tile_size=tile,
        tile_clusters=arrays["minwarp:plan:tileClusters"].reshape(n_ty, n_tx).astype(np.int32),
        cluster_bounds=arrays["minwarp:plan:clusterBounds"].reshape(k, n_d),
        cluster_updates=arrays["minwarp:plan:clusterUpdates"].reshape(n_s, k).astype(np.uint8),
        aggregation=(
            arrays["minwarp:plan:aggregation:indptr"].astype(np.int64),
            indices,
            values.reshape(indices.size, -1) if values.size == 3 * indices.size and indices.size else values,
        ),
        outputs=tuple(OutputSpec(n, kd, pr) for n, kd, pr in zip(names, kinds, params)),
        seed=int(get("minwarp:plan:seed")),
        planning_seconds=dict(zip(stages, seconds.tolist())),
        **read_levels(prim, n_s, where),
    )


def plan_info(plan: Plan, file_bytes: int | None = None) -> dict:
    """The plan keys of ``minwarp info --json``."""
    return {
        "p": plan.p,
        "b": [float(v) for v in plan.b],
        "n_samples": plan.n_samples,
        "tree_depth": plan.tree_depth,
        "max_stack_depth": plan.max_stack_depth,
        "tiles": {
            "size": plan.tile_size,
            "count": int(plan.tile_clusters.size),
            "skipped_fraction": plan.skipped_tile_fraction,
        },
        "clusters": int(plan.cluster_bounds.shape[0]),
        "outputs": [{"name": o.name, "kind": o.kind} for o in plan.outputs],
        "tolerance": float(plan.tolerance),
        "levels": plan.level_summary(),
        "planning_seconds": dict(plan.planning_seconds),
        **({"file_bytes": file_bytes} if file_bytes is not None else {}),
    }


def timings_path(layer_path) -> Path:
    """The planning-times side-car of a plan layer: ``plan.usdc`` → ``plan.timings.json``."""
    layer_path = Path(layer_path)
    return layer_path.with_name(layer_path.name[: -len(layer_path.suffix)] + ".timings.json")


def read_timings(layer_path) -> dict[str, float]:
    """Planning seconds per stage from :func:`timings_path`, {} when absent or unreadable."""
    try:
        return {str(k): float(v) for k, v in json.loads(timings_path(layer_path).read_text()).items()}
    except (OSError, ValueError, AttributeError):
        return {}
