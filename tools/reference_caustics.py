"""The caustic part of the ground truth (paper §4.2.3, §6): light tracing through the dielectrics.

The reference's camera rays shade direct light with glass opaque to shadow rays
(:func:`planner.shading.shade`), exactly as the LDI; what light reaches diffuse surfaces
*through* the glass (LS+D paths) is added here by light tracing with the same photon tracer as
the LDI (:func:`planner.caustics.trace_photons`) but over the whole domain instead of one root
sample and a flow:

- light samples: ``n x n`` jittered strata of ``(light_u, light_v)`` in [-1, 1]^2
  (:data:`LIGHT_STRATA`) when the render has soft shadows, else the light's centre;
- wavelengths: one jittered wavelength in each of ``wavelength_bins`` equal bins of 400-700 nm
  per light sample, weighted by its CIE RGB response (:func:`planner.spectral.wavelength_rgb`)
  divided by the mean response of all batches (per channel: a flat spectrum stays white, as
  the aggregation's per-channel normalisation keeps it), when the render has the
  ``wavelength`` dimension; else 550 nm;
- ``photons`` photons per light, split evenly over those (light sample, wavelength) batches,
  each batch its own scrambled Sobol' set.

A landed photon that the camera's lens centre sees (nothing in front of it on the ray from the
camera: :data:`VISIBLE_TOLERANCE`) adds ``albedo / pi x radiance x weight`` to the pixel it
projects to, with the footprint weight of :func:`planner.caustics.footprint_density` (flux over
the pixel's footprint area: the box-filtered irradiance, the reference's pixel filter). Depth
of field would need lens samples here: the caustic is seen through the lens centre.
The glass itself is seen as a diffuse surface of its diffuseColor (no refraction on camera
rays), as in the LDI. Float64.
"""

from __future__ import annotations

import numpy as np

from planner.camera import ThinLensCamera
from planner.caustics import CAUSTIC_LIGHT_KINDS, DEFAULT_PHOTONS, footprint_density, photon_numbers, trace_photons
from planner.raytrace import Hits, RayScene
from planner.shading import albedo_at, shaded_lights
from planner.spectral import DEFAULT_WAVELENGTH_BINS, check_bins, wavelength_rgb

#: light-sample strata per axis of the caustic's light tracing (with soft shadows)
LIGHT_STRATA = 4
#: a photon is seen when the camera ray's first hit is within this fraction of its distance
VISIBLE_TOLERANCE = 1e-4


def caustic_batches(shadows: bool, spectral: bool, bins: int, rng: np.random.Generator) -> list[tuple[float, float, float]]:
    """``[(light_u, light_v, wavelength sample)]`` of the light tracing (module docstring)."""
    bins = check_bins(bins)
    if shadows:
        g = np.arange(LIGHT_STRATA)
        uu, vv = np.meshgrid(g, g, indexing="ij")
        jitter = rng.random((uu.size, 2))
        uv = np.stack([(uu.ravel() + jitter[:, 0]) / LIGHT_STRATA, (vv.ravel() + jitter[:, 1]) / LIGHT_STRATA], -1) * 2 - 1
    else:
        uv = np.zeros((1, 2))
    out = []
    for u, v in uv:
        if spectral:
            w = (np.arange(bins) + rng.random(bins)) / bins * 2.0 - 1.0
            out.extend((float(u), float(v), float(x)) for x in w)
        else:
            out.append((float(u), float(v), 0.0))
    return out


def caustic_image(snapshot, width: int, height: int, shadows: bool, spectral: bool,
                  photons: int = DEFAULT_PHOTONS, bins: int = DEFAULT_WAVELENGTH_BINS, seed: int = 0,
                  ray_scene: RayScene | None = None, wavelengths=None) -> np.ndarray:
    """(H * W, 3) float64 linear RGB radiance of the caustics seen by ``snapshot``'s camera.

    ``wavelengths``: wavelength samples to average instead (untinted: the caustic of those
    wavelengths in the light's colour; per-bin checks)."""
    rs = ray_scene or RayScene(snapshot)
    cam = ThinLensCamera(snapshot.camera, width, height)
    eye = snapshot.camera.world_from_camera[:3, 3]
    rng = np.random.default_rng([seed, 17])
    out = np.zeros((width * height, 3))
    lights = [l for l in shaded_lights(snapshot) if l.kind in CAUSTIC_LIGHT_KINDS]
    batches = caustic_batches(shadows, spectral, bins, rng)
    if wavelengths is not None:
        spectral = False
        batches = [(u, v, float(w)) for u, v, _ in caustic_batches(shadows, False, 1, rng) for w in wavelengths]
    per = max(1, photons // len(batches))
    # CIE weights of the batches' wavelengths, normalised over the batches (as the aggregation
    # normalises its samples' per channel): a caustic the same at every wavelength stays white
    tint = wavelength_rgb(np.array([w for _, _, w in batches]))
    tint = tint / np.maximum(tint.mean(axis=0), 1e-300)
    for li, light in enumerate(lights):
        radiance = np.asarray(light.radiance, np.float64)
        for b, (u, v, w) in enumerate(batches):
            land = trace_photons(rs, light, u, v, w, photon_numbers(per, seed + 7919 * (li * len(batches) + b + 1)))
            q, weight, ok = footprint_density(land, cam)
            idx = np.nonzero(ok)[0]
            px, py = np.floor(q[idx, 0]).astype(np.int64), np.floor(q[idx, 1]).astype(np.int64)
            inside = (px >= 0) & (px < width) & (py >= 0) & (py < height)
            idx, px, py = idx[inside], px[inside], py[inside]
            if idx.size == 0:
                continue
            delta = land.position[idx] - eye
            dist = np.linalg.norm(delta, axis=-1)
            hits = rs.intersect(np.broadcast_to(eye, delta.shape).copy(), delta / dist[:, None])
            seen = hits.hit & (hits.t >= dist * (1.0 - VISIBLE_TOLERANCE))
            idx, px, py = idx[seen], px[seen], py[seen]
            sub = Hits(np.zeros(idx.size), land.item[idx], land.prim[idx], land.bary[idx])
            rgb = albedo_at(snapshot, sub) / np.pi * radiance * weight[idx, None]
            if spectral:
                rgb = rgb * tint[b]
            for c in range(3):
                out[:, c] += np.bincount(py * width + px, weights=rgb[:, c], minlength=width * height)
    return out / len(batches)
