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
from planner.rbf import factor_pilots, pilot_offsets, time_kinks

DEFAULT_PILOTS = 12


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


def build_flow_model(
    ldi: Ldi,
    domain: SampleDomain,
    ctx: FlowContext,
    k: int = DEFAULT_PILOTS,
    poly_degree: int = 1,
    shadow_layers: list[tuple[int, int]] | None = None,
    kinks: bool = True,
) -> FlowBuild:
    """Fit the model of ``ldi``'s flow over ``domain`` from ``k`` pilots plus s = 0.

    ``kinks``: add hinge terms at the authored time samples inside the shutter (:func:`time_kinks`).
    """
    t0 = time.perf_counter()
    pilots = pilot_samples(domain.n_d, k if domain.n_d else 0)
    kink_values = time_kinks(ctx.shot, ctx.shutter) if (kinks and "time" in domain.names and poly_degree) else ()
    hinges = tuple((domain.index("time"), v) for v in kink_values)
    basis = factor_pilots(pilots, poly_degree, hinges=hinges)
    sources = flow_layer_sources(ldi, shadow_layers or [])
    flows = exact_layer_flow(ldi, domain, pilots, ctx, sources)  # (K, F, H, W, 3)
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
