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
from planner.rbf import factor_pilots, pilot_offsets, time_kinks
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


def exact_layer_flow(ldi: Ldi, domain: SampleDomain, samples: np.ndarray, ctx: FlowContext, sources) -> np.ndarray:
    """(n_s, F, H, W, 3) float64 exact flow of every flow layer (``sources``) at samples (n_s, n_d)."""
    from planner.flow.shadow import shadow_flow

    surface = None
    layers = []
    for src in sources:
        kind, *idx = src.split(":")
        if kind == "surface":
            if surface is None:
                surface = exact_flow(ldi, domain, samples, ctx)
            layers.append(surface[:, int(idx[0])])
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


def pilot_flows(ldi: Ldi, domain: SampleDomain, pilots: np.ndarray, ctx: FlowContext, sources, log=None) -> np.ndarray:
    """:func:`exact_layer_flow` at ``pilots`` (K, n_d): (K, F, H, W, 3) float64.

    The first :data:`FIRST_PILOT_BATCH` pilots go first; when they predict the rest to take
    longer than :data:`planner.progress.QUIET_SECONDS`, the rest follow in batches of about
    :data:`planner.progress.EVERY_SECONDS` / 2 each with progress lines to ``log``. Every
    pilot's flow is computed on its own, so the batches give the same values as one call."""
    n = pilots.shape[0]
    first = min(n, FIRST_PILOT_BATCH)
    t0 = time.perf_counter()
    parts = [exact_layer_flow(ldi, domain, pilots[:first], ctx, sources)]
    if first == n:
        return parts[0]
    per_pilot = (time.perf_counter() - t0) / first
    if per_pilot * (n - first) <= QUIET_SECONDS:
        parts.append(exact_layer_flow(ldi, domain, pilots[first:], ctx, sources))
        return np.concatenate(parts, axis=0)
    progress = Progress("flow", n, log, unit="pilots")
    progress.start = t0
    progress.update(first)
    batch = max(1, int(0.5 * EVERY_SECONDS / max(per_pilot, 1e-9)))
    for a in range(first, n, batch):
        parts.append(exact_layer_flow(ldi, domain, pilots[a : a + batch], ctx, sources))
        progress.update(min(n, a + batch))
    progress.close()
    return np.concatenate(parts, axis=0)


def build_flow_model(
    ldi: Ldi,
    domain: SampleDomain,
    ctx: FlowContext,
    k: int = DEFAULT_PILOTS,
    poly_degree: int = 1,
    shadow_layers: list[tuple[int, int]] | None = None,
    kinks: bool = True,
    log=None,
) -> FlowBuild:
    """Fit the model of ``ldi``'s flow over ``domain`` from ``k`` pilots plus s = 0.

    ``kinks``: add hinge terms at the authored time samples inside the shutter (:func:`time_kinks`).
    ``k`` is at most :data:`MAX_PILOTS`. ``log``: where progress lines of a long stage go.
    """
    k = check_pilots(k)
    t0 = time.perf_counter()
    pilots = pilot_samples(domain.n_d, k if domain.n_d else 0)
    kink_values = time_kinks(ctx.shot, ctx.shutter) if (kinks and "time" in domain.names and poly_degree) else ()
    hinges = tuple((domain.index("time"), v) for v in kink_values)
    basis = factor_pilots(pilots, poly_degree, hinges=hinges)
    sources = flow_layer_sources(ldi, shadow_layers or [])
    flows = pilot_flows(ldi, domain, pilots, ctx, sources, log)  # (K, F, H, W, 3)
    t1 = time.perf_counter()
    root = flows[0]
    valid = np.all(np.isfinite(flows), axis=(0, -1))  # surfaces that vanish at a pilot drop out
    offsets = np.zeros(root.shape[:3] + (pilots.shape[0], 3))
    offsets[valid] = pilot_offsets(flows[:, valid], root[valid])
    model = FlowModel(
        domain=domain,
        pilots=pilots,
        root=np.where(valid[..., None], root, 0.0).astype(np.float32),
        weights=offsets.astype(np.float32),
        valid=valid,
        kernel_scale=basis.kernel_scale,
        poly_degree=poly_degree,
        condition_number=basis.condition_number,
        layer_sources=sources,
        time_kinks=kink_values,
    )
    return FlowBuild(model, {"flow_pilots": t1 - t0, "flow_fit": time.perf_counter() - t1})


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
