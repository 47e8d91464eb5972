"""Spectral caustics against the ground truth (issue 17): the Prism shot warped and ray traced.

:func:`measure` bakes a shot with caustics in memory (:func:`tools.bake.build_flow`: root LDI,
photon-traced caustic lights, caustic flow, plan), replays it on the CPU executor and renders the
reference (:func:`tools.reference.render_reference`, light-traced caustic), then reports

- the time of each stage (photon tracing of the root caustic, flow, plan, replay, reference);
- SSIM / PSNR of the warp against the reference (:func:`tools.quality.ssim_psnr`);
- per wavelength bin b of ``bins`` over 400-700 nm, the caustic's centroid (irradiance-weighted
  mean pixel position) in the warp and in the reference, and their distance in pixels. The warp's
  bin image is the replay of the same plan with the aggregation narrowed to the samples whose
  wavelength lies in bin b (equal weights, untinted) on an LDI that holds the caustic alone (the
  direct light's irradiance and the root colour's direct part set to 0); the reference's is the
  light-traced caustic (:func:`tools.reference_caustics.caustic_image`) at ``BIN_WAVELENGTHS``
  wavelengths spread over the bin, untinted.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

#: wavelengths per bin of the reference's per-bin caustic (midpoints of equal sub-bins)
BIN_WAVELENGTHS = 4


def centroid(image: np.ndarray) -> np.ndarray:
    """(x, y) pixel centre-weighted mean position of an (H, W, >=3) image's channel mean."""
    lum = np.clip(np.asarray(image, np.float64)[..., :3].mean(axis=-1), 0.0, None)
    h, w = lum.shape
    ys, xs = np.mgrid[0:h, 0:w] + 0.5
    return np.array([(xs * lum).sum(), (ys * lum).sum()]) / max(lum.sum(), 1e-300)


def caustic_only(ldi):
    """``ldi`` lit by its caustic lights alone (the other lights' irradiance and colour 0)."""
    from planner.caustic_layers import CAUSTIC_KIND

    caustic = np.asarray([k == CAUSTIC_KIND for k in ldi.light_kinds])
    irr = np.where(caustic[None, None, None, :, None], ldi.irradiance, 0.0).astype(np.float32)
    e = (irr * ldi.visibility[..., None]).sum(axis=3)
    color = (ldi.albedo.astype(np.float64) / np.pi * e).astype(np.float32)
    return dataclasses.replace(ldi, color=color, irradiance=irr)


def bin_plan(plan, lo: float, hi: float):
    """``plan`` with one untinted output averaging its samples whose wavelength is in [lo, hi)."""
    w = plan.samples[:, plan.domain.index("wavelength")]
    rows = np.flatnonzero((w >= lo) & ((w < hi) | (hi >= 1.0) & (w <= hi)))
    indptr = np.zeros(plan.n_samples + 1, np.int64)
    indptr[rows + 1] = 1
    indptr = np.cumsum(indptr)
    values = np.full((rows.size, 3), 1.0 / max(rows.size, 1))
    return dataclasses.replace(plan, aggregation=(indptr, np.zeros(rows.size, np.int64), values),
                               outputs=plan.outputs[:1])


def measure(scene_path, res: int = 64, photons: int = 1 << 18, p: float = 2.0, spp: int = 256, bins: int = 8,
            reference_photons: int | None = None, seed: int = 0, pilots: int = 12, log=lambda m: None) -> dict:
    """Warp against reference of ``scene_path`` at ``res`` x ``res`` (module docstring)."""
    from gpu.cpu import CpuExecutor, warmup
    from gpu.outputs import crop_guard_band
    from planner.plan import make_plan
    from planner.spectral import bin_centres
    from tools.bake import BakeSettings, build_flow
    from tools.quality import ssim_psnr
    from tools.reference import render_reference
    from tools.reference_caustics import caustic_image

    out: dict = {}
    t = time.perf_counter()
    settings = BakeSettings(res=(res, res), effects="auto", photons=photons, seed=seed, pilots=pilots)
    shot, effects, domain, ldi, model, seconds = build_flow(scene_path, settings, log=log)
    out.update(effects=effects.names, domain=domain.names, lights=ldi.light_kinds, layer_sources=model.layer_sources,
               seconds_shading=seconds["shading"], seconds_flow=seconds["flow"])
    t = time.perf_counter()
    plan = make_plan(model, p=p, tolerance=0.0, seed=seed)
    out.update(n_samples=plan.n_samples, seconds_plan=time.perf_counter() - t)
    warmup()
    t = time.perf_counter()
    warp = next(iter(crop_guard_band(CpuExecutor().replay(ldi, model, plan), ldi.guard_band).values()))
    out["seconds_replay"] = time.perf_counter() - t
    t = time.perf_counter()
    ref_photons = 4 * photons if reference_photons is None else reference_photons
    ref = render_reference(shot, shot.camera, shot.frame, res, res, spp, effects, seed=seed, photons=ref_photons,
                           wavelength_bins=bins).rgba
    out["seconds_reference"] = time.perf_counter() - t
    out["ssim"], out["psnr"] = ssim_psnr(warp, ref)
    out["warp"], out["reference"] = warp, ref
    if "wavelength" not in domain.names:
        return out
    lonely = caustic_only(ldi)
    snap = shot.snapshot(effects.root_time)
    half = 1.0 / bins
    errors, warp_c, ref_c = [], [], []
    for wb in bin_centres(bins):
        img = CpuExecutor().replay(lonely, model, bin_plan(plan, wb - half, wb + half))
        img = next(iter(crop_guard_band(img, ldi.guard_band).values()))
        sub = wb - half + (np.arange(BIN_WAVELENGTHS) + 0.5) / BIN_WAVELENGTHS * 2.0 * half
        r = caustic_image(snap, res, res, effects.shadows, False, ref_photons // bins, bins, seed,
                          wavelengths=sub).reshape(res, res, 3)
        cw, cr = centroid(img), centroid(r)
        warp_c.append(cw)
        ref_c.append(cr)
        errors.append(float(np.linalg.norm(cw - cr)))
    out.update(bin_centres=bin_centres(bins), centroid_warp=np.array(warp_c), centroid_reference=np.array(ref_c),
               centroid_error_px=np.array(errors))
    return out


def mitsuba_caustic(snapshot, width: int, height: int, spp: int, seed: int = 0) -> np.ndarray:
    """(H, W, 4) Mitsuba 3 light tracing (``ptracer``) of ``snapshot`` with its dielectric meshes
    as Mitsuba ``dielectric`` BSDFs at their ``n_d`` (no dispersion: Mitsuba's RGB variants have
    none) and the rest as in :func:`tools.mitsuba.scene_dict` (mode ``lit``). Unlike the
    reference it follows the Fresnel-reflected light and shows the glass refracting: compare
    on pixels that see a diffuse surface."""
    from tools.mitsuba import mitsuba, scene_dict

    mi = mitsuba()
    scene = scene_dict(snapshot, width, height, spp, "lit")
    for k, item in enumerate(snapshot.meshes):
        if item.dielectric is None or not item.triangle_count:
            continue
        props = mi.Properties()
        props["bsdf"] = mi.load_dict({"type": "dielectric", "int_ior": float(item.dielectric.ior), "ext_ior": 1.0})
        m = item.triangle_count
        mesh = mi.Mesh(f"glass{k}", 3 * m, m, props=props)
        params = mi.traverse(mesh)
        params["vertex_positions"] = np.asarray(item.points, np.float64)[item.triangles].astype(np.float32).ravel()
        params["faces"] = np.arange(3 * m, dtype=np.uint32)
        params.update()
        scene[f"mesh{k}"] = mesh
    scene["integrator"] = {"type": "ptracer", "max_depth": 8, "hide_emitters": True}
    return np.asarray(mi.render(mi.load_dict(scene), seed=seed, spp=spp), np.float32)
