"""Caustic layers of the root LDI (paper §4.2.3): a caustic joins the LDI as a light of its own.

Every light that casts a caustic through the scene's dielectrics (:mod:`planner.caustics`) gets a
*caustic light* appended to the LDI's lights, kind ``caustic`` and path ``<light>:caustic``, so
the executors shade and move it exactly as a shadow (``radiance = C + albedo/pi sum_l E_l
(w_l V'_l - V_l)``, gpu/cpu.py) and need no change:

- ``E`` (irradiance channel) is the light's radiance times the caustic's peak irradiance per unit
  radiance, the same on every covered texel of a diffuse surface (0 on glass), so the caustic
  can move to any texel of its receiver;
- ``V`` (visibility channel) is the caustic's irradiance at the root sample divided by that
  peak: in [0, 1] like a visibility, so every store of it (EXR float, GL float32) keeps it;
- its flow layer ``shadow:k:<caustic light>`` is the caustic flow (:mod:`planner.flow.caustic`);
- the LDI colour gains ``albedo/pi E V``: the root sample's caustic.

The root caustic is photon-traced at the light's centre (``light_u = light_v = 0``) and the
centre wavelength (550 nm, the root sample), ``--photons`` photons per light (``extra``:
``caustic_photons``, ``caustic_seed``, read again by the flow). A photon deposits on the texel
of the layer whose surface it landed on (same object, depth within :data:`DEPTH_TOLERANCE`) at
the pixel it projects to; the pixel's irradiance is the footprint density
(:func:`planner.caustics.footprint_density`): the box-filtered mean over the pixel, as the
reference's pixel filter.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flowschema.ldi import Ldi
from planner.camera import ThinLensCamera
from planner.caustics import CAUSTIC_LIGHT_KINDS, DEFAULT_PHOTONS, dielectric_items, footprint_density, photon_numbers, trace_photons
from planner.lights import elliptical_weight
from planner.raytrace import RayScene
from planner.shading import shaded_lights
from usd_plugin.snapshot import SceneSnapshot

CAUSTIC_KIND = "caustic"
CAUSTIC_SUFFIX = ":caustic"
#: a photon lands on the texel whose depth is within this fraction of its own
DEPTH_TOLERANCE = 0.01


def caustic_source(ldi: Ldi, light_index: int) -> str:
    """Prim path of the light whose caustic LDI light ``light_index`` is."""
    path = ldi.light_paths[light_index]
    if ldi.light_kinds[light_index] != CAUSTIC_KIND or not path.endswith(CAUSTIC_SUFFIX):
        raise ValueError(f"LDI light {light_index} ({path}) is not a caustic")
    return path[: -len(CAUSTIC_SUFFIX)]


def photon_texels(ldi: Ldi, snapshot: SceneSnapshot, landing) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The texel each landed photon deposits on: (layer (n,) int, -1 none; flat pixel (n,) int;
    irradiance weight (n,) float64 per unit radiance, :func:`planner.caustics.footprint_density`)."""
    cam = ThinLensCamera(ldi.camera, ldi.width, ldi.height)
    q, weight, ok = footprint_density(landing, cam)
    n = ok.size
    layer = np.full(n, -1, np.int64)
    flat = np.full(n, -1, np.int64)
    idx = np.nonzero(ok)[0]
    px = np.floor(q[idx, 0]).astype(np.int64)
    py = np.floor(q[idx, 1]).astype(np.int64)
    inside = (px >= 0) & (px < ldi.width) & (py >= 0) & (py < ldi.height)
    idx, px, py = idx[inside], px[inside], py[inside]
    oid = np.asarray([m.object_id for m in snapshot.meshes], np.int32)[landing.item[idx]]
    todo = np.ones(idx.size, bool)
    for k in range(ldi.layer_count):
        same = todo & (ldi.object_id[k, py, px] == oid) & (
            np.abs(ldi.depth[k, py, px] - q[idx, 2]) <= DEPTH_TOLERANCE * np.abs(q[idx, 2]))
        layer[idx[same]] = k
        flat[idx[same]] = py[same] * ldi.width + px[same]
        todo &= ~same
    return layer, flat, np.where(layer >= 0, weight, 0.0)


def deposit(ldi: Ldi, snapshot: SceneSnapshot, landing) -> np.ndarray:
    """(L, H, W) float64 irradiance per unit radiance of landed photons on the LDI's texels."""
    layer, flat, weight = photon_texels(ldi, snapshot, landing)
    ok = layer >= 0
    size = ldi.height * ldi.width
    out = np.bincount(layer[ok] * size + flat[ok], weights=weight[ok], minlength=ldi.layer_count * size)
    return out.reshape(ldi.depth.shape)


def add_caustic_lights(ldi: Ldi, snapshot: SceneSnapshot, photons: int = DEFAULT_PHOTONS, seed: int = 0,
                       ray_scene: RayScene | None = None) -> Ldi:
    """``ldi`` with one caustic light per light that casts a caustic (module docstring); the LDI
    itself when there is no dielectric, no such light or no photon reaches a texel.
    ``snapshot``: the root snapshot the LDI was rendered from (widened like it)."""
    glass = dielectric_items(snapshot)
    if not glass.any() or ldi.shading == "albedo":
        return ldi
    if photons < 1:
        raise ValueError("photons must be >= 1")
    rs = ray_scene or RayScene(snapshot)
    xi = photon_numbers(photons, seed)
    oid_glass = {m.object_id for m, g in zip(snapshot.meshes, glass) if g}
    receiver = ldi.coverage & ~np.isin(ldi.object_id, list(oid_glass))
    albedo = ldi.albedo.astype(np.float64)
    color = ldi.color.astype(np.float64)
    irr, vis, paths, kinds = [ldi.irradiance], [ldi.visibility], list(ldi.light_paths), list(ldi.light_kinds)
    for light in shaded_lights(snapshot):
        if light.kind not in CAUSTIC_LIGHT_KINDS:
            continue
        e = deposit(ldi, snapshot, trace_photons(rs, light, 0.0, 0.0, 0.0, xi))
        if light.kind in ("disk", "sphere"):  # the centre sample's elliptical-map weight 4/pi is not
            e /= float(elliptical_weight(0.0, 0.0))  # the light's mean 1: the executors weigh caustics 1
        scale = float(e.max(initial=0.0))
        if scale <= 0.0:
            continue
        radiance = np.asarray(light.radiance, np.float64)
        irr.append(np.where(receiver[..., None], radiance * scale, 0.0)[..., None, :].astype(np.float32))
        vis.append((e / scale)[..., None].astype(np.float32))
        color += albedo / np.pi * radiance * e[..., None]
        paths.append(light.prim_path + CAUSTIC_SUFFIX)
        kinds.append(CAUSTIC_KIND)
    if len(paths) == len(ldi.light_paths):
        return ldi
    return dataclasses.replace(
        ldi, color=color.astype(np.float32), irradiance=np.concatenate(irr, axis=3),
        visibility=np.concatenate(vis, axis=3), light_paths=tuple(paths), light_kinds=tuple(kinds),
        extra=dict(ldi.extra, caustic_photons=int(photons), caustic_seed=int(seed)))


def caustic_layers_needed(ldi: Ldi, domain=None) -> list[tuple[int, int]]:
    """(layer, caustic light index) pairs whose caustic can move: the layer holds some of it and
    the domain has a dimension that moves caustics (``light_u``, ``light_v``, ``wavelength``)."""
    if domain is not None and not {"light_u", "light_v", "wavelength"} & set(domain.names):
        return []
    return [(k, li) for li, kind in enumerate(ldi.light_kinds) if kind == CAUSTIC_KIND
            for k in range(ldi.layer_count) if np.any(ldi.visibility[k, ..., li] > 0.0)]
