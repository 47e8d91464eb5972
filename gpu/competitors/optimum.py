"""The "theoretical optimum" pass (paper §6.2, DESIGN.md "Performance model"): the forward flow
read as if it were the inverse flow, one lookup per pixel, no search.

Per sample and flow layer, output pixel x reads the requested flow at x and takes the source
``round(2 x - f(0, s)(x))`` (x moved back by the displacement that x's own root pixel has);
the NNF so formed is shaded and aggregated exactly as by the CPU executor (:mod:`gpu.cpu`:
layer pick, sub-pixel fetch off, shadow layers, environment, renormalisation). It is the cost
floor of any warp that must touch every pixel once: minimal warping replaces the lookup by
the Jacobian and the occlusion-aware search, and the benchmark reports the two side by side.
The image is right only where the flow is locally constant (no occlusion order, no
magnification): its error is reported beside its time, not hidden.

Units: pixels; float32 flow, int32 NNF, float64 accumulators (as the CPU executor).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import prange

from flowschema.flow import FlowModel
from flowschema.ldi import Ldi
from flowschema.plan import Plan
from gpu import executor as ex
from gpu.cpu import _accumulate, _request_flow, _shade, offsets_for_kernels
from gpu.jit import njit


@njit(parallel=True)
def _lookup(flow, valid, h, w, out_nnf):
    """out_nnf (F, N) int32: the source ``round(2 x - f(x))`` of each flow layer, -1 where x's own
    pixel is invalid on the layer or the source falls outside the image or is invalid."""
    n_f = valid.shape[0]
    for fy in prange(n_f * h):
        f = fy // h
        y = fy % h
        for x in range(w):
            i = y * w + x
            out_nnf[f, i] = -1
            if not valid[f, i]:
                continue
            sx = int(math.floor(2.0 * (x + 0.5) - flow[f, i, 0]))
            sy = int(math.floor(2.0 * (y + 0.5) - flow[f, i, 1]))
            if 0 <= sx < w and 0 <= sy < h and valid[f, sy * w + sx]:
                out_nnf[f, i] = sy * w + sx


class OptimumPass:
    """The optimum pass with the executor protocol of :class:`gpu.cpu.CpuExecutor`."""

    name = "optimum"

    def __init__(self, premultiplied: bool = False):
        self.premultiplied = premultiplied

    def replay(self, ldi: Ldi, flow: FlowModel, plan: Plan, progressive: float = 1.0,
               stats: dict | None = None) -> dict[str, np.ndarray]:
        t_start = time.perf_counter()
        ex.check_plan(plan, flow)
        scene = ex.prepare(ldi, flow)
        n_steps = ex.n_progressive_steps(plan.n_samples, progressive)
        h, w, n_f, n_px = scene.height, scene.width, scene.n_flow_layers, scene.height * scene.width
        coeffs = flow.basis().coefficients(plan.samples[:n_steps]) if flow.n_pilots else np.zeros((n_steps, 0))
        flat = lambda a: np.ascontiguousarray(a).reshape((a.shape[0], n_px) + a.shape[3:])  # noqa: E731
        root_f, valid_f = flat(scene.root), flat(scene.valid)
        weights_f = offsets_for_kernels(scene.weights).reshape(n_f, n_px, -1)
        ldi_f = [flat(a) for a in (scene.color, scene.albedo, scene.irradiance, scene.visibility,
                                   scene.depth, scene.coverage)]
        flow_f = np.empty((n_f, n_px, 3), np.float32)
        jac = np.zeros((n_f, n_px, 4), np.float32)  # unused: the sub-pixel fetch is off
        nnf = np.empty((n_f, n_px), np.int32)
        rgb = np.empty((n_px, 3), np.float32)
        defined = np.empty(n_px, np.bool_)
        covered = np.empty(n_px, np.bool_)
        layer = np.empty(n_px, np.int32)
        src = np.empty(n_px, np.int32)
        n_o = plan.n_outputs
        n_c = 3 if np.ndim(plan.aggregation[2]) == 2 else 1
        acc_rgb = np.zeros((n_o, n_px, 3))
        acc_w = np.zeros((n_o, n_px, n_c))
        acc_cov = np.zeros((n_o, n_px))
        total = np.zeros((n_o, n_c))
        escapes = scene.escapes.reshape(n_px)
        timing = dict.fromkeys(("request", "lookup", "shade", "aggregate"), 0.0)
        for i in range(n_steps):
            t0 = time.perf_counter()
            _request_flow(root_f, weights_f, coeffs[i].astype(np.float32), valid_f, flow_f)
            t1 = time.perf_counter()
            _lookup(flow_f, valid_f, h, w, nnf)
            t2 = time.perf_counter()
            lw = ex.light_weights(ldi, flow.domain, plan.samples[i])[: scene.n_lights]
            _shade(flow_f, jac, nnf, h, w, scene.n_layers, scene.shadow_index, *ldi_f,
                   np.ascontiguousarray(lw, np.float64), scene.lit, False, float(ex.DISTANCE_WEIGHT),
                   float(ex.SUBPIXEL_DEPTH_TOLERANCE), escapes, rgb, defined, covered, layer, src)
            t3 = time.perf_counter()
            outs, vals = ex.aggregation_row(plan, i)
            if outs.size:
                _accumulate(rgb, defined, covered, h, w, outs, vals, acc_rgb, acc_w, acc_cov)
                np.add.at(total, outs, vals)
            t4 = time.perf_counter()
            for key, a, b in (("request", t0, t1), ("lookup", t1, t2), ("shade", t2, t3), ("aggregate", t3, t4)):
                timing[key] += b - a
        images = ex.finalize(acc_rgb.reshape(n_o, h, w, 3), acc_w.reshape(n_o, h, w, n_c), total,
                             self.premultiplied, acc_cov=acc_cov.reshape(n_o, h, w))
        if stats is not None:
            stats.update({"executor": self.name, "steps": n_steps, "n_samples": plan.n_samples,
                          "flow_layers": n_f, "seconds": time.perf_counter() - t_start,
                          **{f"{k}_ms_per_sample": 1e3 * v / n_steps for k, v in timing.items()}})
        return {spec.name: images[o] for o, spec in enumerate(plan.outputs)}
