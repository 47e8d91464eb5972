"""Caustic flow (paper §4.2.3): where the caustic on an LDI texel moves at sample s.

"We simply send the same photon for a different light, time and spectral component and
reproject it ... every photon does not splat its color, but the change of position ... we
robustify it by, first, setting flow with a magnitude larger than a threshold to zero, and
second, by performing median filtering. The flow is finally densified using pull-push."

For caustic light ``l`` (:mod:`planner.caustic_layers`) on LDI layer k, at each sample s:

1. *Re-send*: the first :data:`FLOW_PHOTONS` photons of the root caustic (the same Sobol' rows,
   :mod:`planner.caustics`) are traced again from the light sample ``(light_u, light_v)`` of s at
   the wavelength sample of s. A photon that landed on layer k at the root and lands on the same
   receiver object at s moves by ``D_i = x_i(s) - x_i(0)`` (world, scene units).
2. *Density estimate of the flow*: per texel of layer k, the mean of the ``D_i`` of the photons
   deposited there at the root, weighted by their irradiance weight.
3. *Robustify*: a texel whose ``|D|`` exceeds :data:`OUTLIER_FACTOR` times the median ``|D|``
   of the layer's texels (a photon whose path changed: another face, total internal reflection)
   gets ``D = 0``; then each component is median-filtered over the supported neighbours
   (:data:`MEDIAN_WINDOW`). Texels of fewer than :data:`MIN_TEXEL_PHOTONS` re-sent photons
   are not supported (their mean is noise).
4. *Densify*: pull-push per receiver object (:func:`planner.flow.shadow.densify`).
5. *Camera*: project ``r'(t) + D`` with the camera of the sample (lens, view; the lens aberrates
   only with ``ctx.aberration``) and make it root exact, as shadow flow (steps 5-6 of
   :mod:`planner.flow.shadow`): at s = 0 the flow is the root bit for bit.

Limits: photons are traced in the root snapshot (moving glass or lights over the shutter are
not followed; the receiver's own motion is); the caustic's brightness is kept from the root
sample (the warp moves it; focusing or spreading with s does not change its irradiance).
Units: world space in scene units, screen in pixels, depth ``-z_camera``; float64; NaN where
the layer is empty.
"""

from __future__ import annotations

import numpy as np

from flowschema.domain import SampleDomain
from flowschema.ldi import Ldi
from planner.caustic_layers import caustic_source, photon_texels
from planner.caustics import photon_numbers, trace_photons
from planner.flow.compose import FlowContext
from planner.flow.object import surface_points
from planner.flow.shadow import _camera_flow, _light, densify, flow_from_root
from planner.raytrace import RayScene

#: photons re-sent per sample for the flow (the first ones of the root caustic's set): the flow
#: is smooth, so it needs fewer photons than the caustic's irradiance
FLOW_PHOTONS = 1 << 17
#: a texel's displacement larger than this multiple of the layer's median is an outlier (set to 0)
OUTLIER_FACTOR = 4.0
#: fewest re-sent photons that make a texel's displacement known (fewer: densified instead); on
#: the Prism at 64^2 the caustic's fringe texels of 1-7 photons made the flow 3x faster than
#: its body and the sample bound followed them
MIN_TEXEL_PHOTONS = 8
#: side of the median filter's window (texels)
MEDIAN_WINDOW = 5


def caustic_flow(ldi: Ldi, layer: int, light_index: int, domain: SampleDomain, samples: np.ndarray,
                 ctx: FlowContext) -> tuple[np.ndarray, np.ndarray]:
    """Caustic flow of caustic light ``light_index`` on LDI ``layer`` at samples (n_s, n_d).

    Returns ``(flow (n_s, H, W, 3) float64, support (H, W) bool)``: the flow as
    :func:`planner.flow.shadow.shadow_flow`'s; support: the texels where root photons landed
    (the flow there is the photons' own, elsewhere pull-push densified)."""
    samples = np.atleast_2d(np.asarray(samples, np.float64))
    h, w = ldi.height, ldi.width
    snap0 = ctx.shot.snapshot(ctx.time_of(0.0), None, base_time=ldi.frame)
    rs = RayScene(snap0)
    light = _light(snap0, caustic_source(ldi, light_index))
    n = int(min(FLOW_PHOTONS, ldi.extra.get("caustic_photons", FLOW_PHOTONS)))
    xi = photon_numbers(int(ldi.extra.get("caustic_photons", n)), int(ldi.extra.get("caustic_seed", 0)))[:n]
    root = trace_photons(rs, light, 0.0, 0.0, 0.0, xi)
    k_of, flat, weight = photon_texels(ldi, snap0, root)
    mine = np.nonzero(k_of == layer)[0]
    support = np.bincount(flat[mine], weights=weight[mine], minlength=h * w) > 0.0
    valid = ldi.coverage[layer].reshape(-1)
    pix = np.nonzero(valid)[0]
    receiver = (ldi.object_id[layer].reshape(-1)[pix], ldi.prim_id[layer].reshape(-1)[pix],
                ldi.bary[layer].reshape(-1, 2)[pix].astype(np.float64))
    object_map = ldi.object_id[layer]
    snapshots = {}

    def project_sample(v: dict) -> np.ndarray:
        t = ctx.time_of(v["time"])
        if t not in snapshots:
            snapshots[t] = ctx.shot.snapshot(t, None, base_time=ldi.frame)
        snap = snapshots[t]
        r_t = surface_points(snap, *receiver)
        if mine.size and (v["light_u"] or v["light_v"] or v["wavelength"]):
            moved = trace_photons(rs, light, v["light_u"], v["light_v"], v["wavelength"], xi[mine])
            disp, has = texel_displacement(root, moved, mine, flat[mine], weight[mine], h, w)
            r_t = r_t + densify(disp, has.astype(np.float64), object_map).reshape(-1, 3)[pix]
        return _camera_flow(snap, r_t, v, ctx, w, h, ldi.frame_size)

    return flow_from_root(project_sample, domain, samples, ldi, layer, pix), support.reshape(h, w)


def texel_displacement(root, moved, index: np.ndarray, flat: np.ndarray, weight: np.ndarray,
                       h: int, w: int) -> np.ndarray:
    """Robust per-texel world displacement of re-sent photons (steps 2-3 of the module):
    ((H, W, 3) float64, scene units; (H, W) bool where it is known).

    root: the root :class:`planner.caustics.Landing`; moved: the same photons ``index`` re-sent
    (in that order); flat (m,) their root texels, weight (m,) their irradiance weights.
    Texels without a photon that lands again on its receiver are 0."""
    same = moved.landed & (moved.item == root.item[index]) & (moved.path == root.path[index])
    d = np.where(same[:, None], moved.position - root.position[index], 0.0)
    wt = np.where(same, weight, 0.0)
    mass = np.bincount(flat, weights=wt, minlength=h * w)
    count = np.bincount(flat, weights=same.astype(np.float64), minlength=h * w)
    disp = np.stack([np.bincount(flat, weights=wt * d[:, c], minlength=h * w) for c in range(3)], axis=-1)
    has = (mass > 0.0) & (count >= MIN_TEXEL_PHOTONS)
    disp[has] /= mass[has, None]
    mag = np.linalg.norm(disp, axis=-1)
    if has.any():
        limit = OUTLIER_FACTOR * float(np.median(mag[has]))
        disp[has & (mag > limit)] = 0.0
    has = has.reshape(h, w)
    return median_filter_supported(disp.reshape(h, w, 3), has), has


def median_filter_supported(values: np.ndarray, support: np.ndarray, window: int = MEDIAN_WINDOW) -> np.ndarray:
    """(H, W, C) per-component median over the ``window`` x ``window`` neighbours inside
    ``support`` (H, W) bool; 0 outside the support."""
    h, w, c = values.shape
    r = window // 2
    pad = np.pad(np.where(support[..., None], values, np.nan), ((r, r), (r, r), (0, 0)), constant_values=np.nan)
    stack = np.stack([pad[dy : dy + h, dx : dx + w] for dy in range(window) for dx in range(window)], axis=0)
    out = np.zeros_like(values)
    if support.any():
        out[support] = np.nanmedian(stack[:, support], axis=0)
    return out
