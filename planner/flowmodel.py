"""Build the distribution-flow model of a shot (paper §4.3): pilots → exact flow → FlowModel.

The exact flow (:mod:`planner.flow.compose` for surface layers, :mod:`planner.flow.shadow` for
shadow layers) is evaluated at ``K + 1`` pilot samples (s = 0 and K leaped-Halton points) and
stored as pilot offsets in cardinal form (:mod:`planner.rbf`). :func:`model_error` measures the
model against the exact flow at other samples, in float64 and in float32 (the GPU's precision).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from flowschema.domain import SampleDomain
from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from planner.flow.compose import FlowContext, exact_flow
from planner.pilots import pilot_samples
from planner.progress import EVERY_SECONDS, QUIET_SECONDS, Progress
from planner.rbf import factor_pilots, time_kinks
from usd_plugin.errors import MinwarpError

DEFAULT_PILOTS = 12
#: most pilots K (``--pilots``). The flow data (layers x H x W x (K + 1) x 3 floats, in memory,
#: in the side-car and read by every replayed sample's request pass) and the fit grow with K:
#: 256 pilots hold 20x the default's data (at 1024^2 with 4 layers: 13 GB of float32).
MAX_PILOTS = 256
#: pilots whose exact flow is evaluated in the first batch (the root and one more); the rest
#: follow in one call, or in batches with progress lines when the first batch predicts a long
#: stage (:mod:`planner.progress`; measured: ~1 s per pilot at 512^2 with 4 layers, ~4 s at 1024^2)
FIRST_PILOT_BATCH = 2


@dataclass
class FlowBuild:
    """A fitted model and what building it cost (seconds per stage)."""

    model: FlowModel
    seconds: dict[str, float] = field(default_factory=dict)


def flow_layer_sources(ldi: Ldi, shadow_layers: list[tuple[int, int]]) -> tuple[str, ...]:
    """``surface:k`` for every LDI layer, then ``shadow:k:light`` for each (layer, light)."""
    return tuple(f"surface:{k}" for k in range(ldi.layer_count)) + tuple(
        f"shadow:{k}:{light}" for k, light in shadow_layers
    )


def exact_layer_flow(ldi: Ldi, domain: SampleDomain, samples: np.ndarray, ctx: FlowContext, sources,
                     cache: dict | None = None) -> np.ndarray:
    """(n_s, F, H, W, 3) float64 exact flow of every flow layer (``sources``) at samples (n_s, n_d).
    ``cache``: :func:`planner.flow.compose.exact_flow`'s, kept across batches of one build."""
    from planner.caustic_layers import CAUSTIC_KIND
    from planner.flow.caustic import caustic_flow
    from planner.flow.shadow import shadow_flow

    surface = None
    layers = []
    if tuple(sources) == tuple(f"surface:{k}" for k in range(ldi.layer_count)):
        return exact_flow(ldi, domain, samples, ctx, cache)  # the surfaces in order: no copy
    for src in sources:
        kind, *idx = src.split(":")
        if kind == "surface":
            if surface is None:
                surface = exact_flow(ldi, domain, samples, ctx, cache)
            layers.append(surface[:, int(idx[0])])
        elif ldi.light_kinds[int(idx[1])] == CAUSTIC_KIND:  # a caustic light's flow (§4.2.3)
            layers.append(caustic_flow(ldi, int(idx[0]), int(idx[1]), domain, samples, ctx)[0])
        else:
            layers.append(shadow_flow(ldi, int(idx[0]), int(idx[1]), domain, samples, ctx)[0])
    return np.stack(layers, axis=1)


def check_pilots(k) -> int:
    """``--pilots`` as an int in [1, :data:`MAX_PILOTS`], else a one-line MinwarpError."""
    if not k >= 1:
        raise MinwarpError(f"--pilots {k}: must be >= 1")
    if k > MAX_PILOTS:
        raise MinwarpError(
            f"--pilots {k}: at most {MAX_PILOTS} (the flow data, its fit and every replayed sample's request "
            f"grow with the pilot count: {MAX_PILOTS} is {(MAX_PILOTS + 1) / (DEFAULT_PILOTS + 1):.0f}x the default "
            f"{DEFAULT_PILOTS}'s)")
    return int(k)


def pilot_flow_batches(ldi: Ldi, domain: SampleDomain, pilots: np.ndarray, ctx: FlowContext, sources, log=None,
                       max_batch_bytes: int | None = None):
    """:func:`exact_layer_flow` at ``pilots`` (K, n_d) in consecutive batches: yields
    ``(first pilot index, (b, F, H, W, 3) float64)``.

    The first :data:`FIRST_PILOT_BATCH` pilots go first; when they predict the rest to take
    longer than :data:`planner.progress.QUIET_SECONDS`, the rest follow in batches of about
    :data:`planner.progress.EVERY_SECONDS` / 2 each with progress lines to ``log``. No batch
    holds more than ``max_batch_bytes`` (default :data:`MAX_BATCH_BYTES`) of flow, at least one
    pilot. Every pilot's flow is computed on its own, so any batching gives the same values."""
    n = pilots.shape[0]
    per_pilot_bytes = 24 * len(sources) * ldi.depth[0].size
    cap = max(1, int((MAX_BATCH_BYTES if max_batch_bytes is None else max_batch_bytes) // max(per_pilot_bytes, 1)))
    first = min(n, FIRST_PILOT_BATCH, cap)
    cache: dict = {}  # snapshots and world positions per time code, shared by the batches
    t0 = time.perf_counter()
    yield 0, exact_layer_flow(ldi, domain, pilots[:first], ctx, sources, cache)
    if first == n:
        return
    per_pilot = (time.perf_counter() - t0) / first
    progress = None
    batch = cap
    if per_pilot * (n - first) > QUIET_SECONDS:
        progress = Progress("flow", n, log, unit="pilots")
        progress.start = t0
        progress.update(first)
        batch = min(cap, max(1, int(0.5 * EVERY_SECONDS / max(per_pilot, 1e-9))))
    for a in range(first, n, batch):
        yield a, exact_layer_flow(ldi, domain, pilots[a : a + batch], ctx, sources, cache)
        if progress is not None:
            progress.update(min(n, a + batch))
    if progress is not None:
        progress.close()


def pilot_flows(ldi: Ldi, domain: SampleDomain, pilots: np.ndarray, ctx: FlowContext, sources, log=None) -> np.ndarray:
    """All of :func:`pilot_flow_batches` at once: (K, F, H, W, 3) float64 (tests and tools; the
    model build streams the batches instead)."""
    return np.concatenate([b for _, b in pilot_flow_batches(ldi, domain, pilots, ctx, sources, log)], axis=0)


def build_flow_model(
    ldi: Ldi,
    domain: SampleDomain,
    ctx: FlowContext,
    k: int = DEFAULT_PILOTS,
    poly_degree: int = 1,
    shadow_layers: list[tuple[int, int]] | None = None,
    kinks: bool = True,
    log=None,
    precision: str = "half",
) -> FlowBuild:
    """Fit the model of ``ldi``'s flow over ``domain`` from ``k`` pilots plus s = 0.

    ``kinks``: add hinge terms at the authored time samples inside the shutter (:func:`time_kinks`).
    ``k`` is at most :data:`MAX_PILOTS`. ``log``: where progress lines of a long stage go.
    ``precision``: of the pilot offsets in memory, ``"half"`` (float16, what the plan's side-car
    stores by default; float32 when an offset exceeds the half range) or ``"float"`` (float32).

    Memory: the exact flow is streamed pilot batch by pilot batch (at most
    :data:`MAX_BATCH_BYTES` of float64) into the offsets, whose float64 differences are taken
    :data:`FIT_CHUNK` pixels at a time; the values are those of the whole-array fit.
    """
    k = check_pilots(k)
    if precision not in WEIGHT_DTYPES:
        raise MinwarpError(f"--precision {precision!r}: expected one of {', '.join(WEIGHT_DTYPES)}")
    t0 = time.perf_counter()
    pilots = pilot_samples(domain.n_d, k if domain.n_d else 0)
    kink_values = time_kinks(ctx.shot, ctx.shutter) if (kinks and "time" in domain.names and poly_degree) else ()
    hinges = tuple((domain.index("time"), v) for v in kink_values)
    basis = factor_pilots(pilots, poly_degree, hinges=hinges)
    sources = flow_layer_sources(ldi, shadow_layers or [])
    batches = pilot_flow_batches(ldi, domain, pilots, ctx, sources, log)
    fit_s = 0.0
    try:
        root, weights, valid, fit_s = _fit_offsets(batches, pilots.shape[0], WEIGHT_DTYPES[precision])
    except _HalfOverflow:  # an offset beyond the half range: the float32 model (the write then asks for float)
        batches = pilot_flow_batches(ldi, domain, pilots, ctx, sources, log)
        root, weights, valid, fit_s = _fit_offsets(batches, pilots.shape[0], np.float32)
    model = FlowModel(
        domain=domain,
        pilots=pilots,
        root=root,
        weights=weights,
        valid=valid,
        kernel_scale=basis.kernel_scale,
        poly_degree=poly_degree,
        condition_number=basis.condition_number,
        layer_sources=sources,
        time_kinks=kink_values,
    )
    total = time.perf_counter() - t0
    return FlowBuild(model, {"flow_pilots": total - fit_s, "flow_fit": fit_s})


#: in-memory dtype of the pilot offsets per ``--precision`` (:func:`build_flow_model`)
WEIGHT_DTYPES = {"half": np.float16, "float": np.float32}
#: largest finite float16
HALF_MAX = 65504.0
#: most bytes of float64 exact flow computed in one pilot batch
MAX_BATCH_BYTES = 256 * 2**20
#: pixel-layers per float64 difference chunk of the fit
FIT_CHUNK = 1 << 16


class _HalfOverflow(Exception):
    pass


def _fit_offsets(batches, n_pilots: int, dtype) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The model's per-pixel data from the pilot batches (pilot 0 first, the root ``s = 0``):
    ``(root (F, H, W, 3) float32, offsets (F, H, W, K, 3) dtype, valid (F, H, W) bool, seconds)``.

    ``valid``: finite at every pilot (a surface that vanishes at a pilot drops out); root and
    offsets are 0 elsewhere. Offsets are ``f(0, s_i) - root`` in float64 (:func:`planner.rbf.pilot_offsets`),
    rounded to float32 (and from there to float16 for a half model: the values a float32 model
    written with ``--precision half`` stores); :class:`_HalfOverflow` when one exceeds float16's range."""
    root = weights = valid = None
    seconds = 0.0
    for a, flows in batches:
        t = time.perf_counter()
        if root is None:
            root64 = flows[0].reshape(-1, 3)
            shape = flows.shape[1:4]
            valid = np.all(np.isfinite(root64), axis=1)
            root = np.where(valid[:, None], root64, 0.0)  # float64, flat
            weights = np.zeros((root.shape[0], n_pilots, 3), dtype)
        for j in range(flows.shape[0]):
            f = flows[j].reshape(-1, 3)
            for c0 in range(0, f.shape[0], FIT_CHUNK):
                c1 = min(f.shape[0], c0 + FIT_CHUNK)
                d = f[c0:c1] - root[c0:c1]  # float64
                ok = np.all(np.isfinite(d), axis=1)
                valid[c0:c1] &= ok
                d[~ok] = 0.0
                if dtype is np.float16:  # through float32, as a float model written at half precision
                    d = d.astype(np.float32)
                    if np.abs(d).max(initial=0.0) > HALF_MAX:
                        raise _HalfOverflow
                weights[c0:c1, a + j] = d
        seconds += time.perf_counter() - t
    t = time.perf_counter()
    weights[~valid] = 0
    root_f = np.where(valid[:, None], root, 0.0).astype(np.float32)
    out = (root_f.reshape(shape + (3,)), weights.reshape(shape + (n_pilots, 3)), valid.reshape(shape))
    return (*out, seconds + time.perf_counter() - t)


@dataclass
class ModelError:
    """Screen-space error of the model against the exact flow, pixels (x, y jointly)."""

    max_px_f64: float
    mean_px_f64: float
    max_px_f32: float
    mean_px_f32: float
    max_depth_rel_f64: float
    max_motion_px: float  # largest |f(0, s) - root| in x, y over the tested samples
    samples: int
    condition_number: float


def model_error(model: FlowModel, ldi: Ldi, ctx: FlowContext, samples: np.ndarray) -> ModelError:
    """Evaluate ``model`` at ``samples`` (n, n_d) against the exact flow of the same layers."""
    exact = exact_layer_flow(ldi, model.domain, samples, ctx, model.layer_sources)
    basis = model.basis()
    errs64, errs32, depth_rel = [], [], []
    motion = 0.0
    for s, ref in zip(samples, exact):
        c = basis.coefficients(s[None, :])[0]
        ok = model.valid & np.all(np.isfinite(ref), axis=-1)
        if np.any(ok):
            motion = max(motion, float(np.linalg.norm(ref[..., :2][ok] - model.root[..., :2][ok], axis=-1).max()))
        for dtype, errs in ((np.float64, errs64), (np.float32, errs32)):
            f = model.evaluate(s, dtype, coefficients=c)
            errs.append(np.linalg.norm(f[..., :2][ok].astype(np.float64) - ref[..., :2][ok], axis=-1))
            if dtype is np.float64:
                depth_rel.append(np.abs(f[..., 2][ok] - ref[..., 2][ok]) / np.abs(ref[..., 2][ok]))
    e64, e32, dr = (np.concatenate(e) if e else np.zeros(1) for e in (errs64, errs32, depth_rel))
    return ModelError(
        float(e64.max(initial=0.0)), float(e64.mean()) if e64.size else 0.0,
        float(e32.max(initial=0.0)), float(e32.mean()) if e32.size else 0.0,
        float(dr.max(initial=0.0)), motion, int(samples.shape[0]), model.condition_number,
    )
