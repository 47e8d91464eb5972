"""Ground truth: distribution ray tracing of the USD scene with embree (paper §6, DESIGN.md).

Every pixel averages ``spp`` stratified samples over the active sample domain (DESIGN.md
conventions): ``time`` over the shutter interval (object and camera motion), ``lens_u, lens_v``
over the thin-lens aperture, ``light_u, light_v`` over every area light, ``wavelength`` (chromatic aberration: the ray leaves through the
undistorted pixel position and the sample is tinted by the wavelength's RGB response), plus the pixel area
(box filter) and, with a dome light, one cosine-weighted ambient-occlusion ray per sample.
Shading is the same function the LDI uses (:func:`planner.shading.shade`), so the reference
differs from a warped result only by what warping gets wrong.

Sampling: times are ``n_t = min(spp, max_time_steps)`` jittered strata of the shutter shared
by all pixels (embree has no motion blur: one embree scene per time); pixel ``k``'s sample
``j`` uses stratum ``(j + o_k) mod n_t`` with a random per-pixel offset ``o_k``. The other
dimensions use one scrambled Sobol' set of ``spp`` points, Cranley–Patterson rotated per pixel.
Deterministic for a given seed. Precision: rays and shading float64, output float32.
"""

from __future__ import annotations

import sys
import time as _time
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from planner.camera import ThinLensCamera, concentric_disk
from planner.effects import Effects
from planner.flow.aberration import undistort, wavelength_tint
from planner.raytrace import RayScene
from planner.shading import albedo_at, shade, shaded_lights

#: most distinct shutter times (embree scenes) a reference builds
MAX_TIME_STEPS = 64
#: primary rays traced and shaded per batch (memory ~1 KB per ray with several lights)
BATCH_RAYS = 1 << 19


@dataclass
class ReferenceResult:
    """(H, W, 4) float32 premultiplied RGBA (alpha = coverage) and what it cost."""

    rgba: np.ndarray
    seconds: float
    rays: int
    time_steps: int


def render_reference(
    scene,
    camera: str | None,
    frame: float,
    width: int,
    height: int,
    spp: int,
    effects: Effects,
    shading: str = "lit",
    seed: int = 0,
    pixel_filter: str = "box",
    max_time_steps: int = MAX_TIME_STEPS,
    progress=None,
) -> ReferenceResult:
    """Render ``frame`` of ``scene`` with ``spp`` samples per pixel over ``effects``' domain."""
    if spp < 1:
        raise ValueError("spp must be >= 1")
    start = _time.perf_counter()
    n_pix = width * height
    rng = np.random.default_rng(seed)
    times = _shutter_times(effects, spp, max_time_steps, rng)
    n_t = times.size
    offsets = rng.integers(0, n_t, n_pix)
    layout = _dimension_layout(effects, pixel_filter, scene, camera, frame, shading)
    points = _sobol(layout.size, spp, seed)
    rotation = rng.random((n_pix, layout.size))
    accum = np.zeros((n_pix, 4))
    rays = 0
    report = progress or _Progress(n_t)
    for tid, t in enumerate(times):
        snap = scene.snapshot(float(t), camera, base_time=frame)
        rs = RayScene(snap)
        cam = ThinLensCamera(snap.camera, width, height)
        lights = shaded_lights(snap) if shading == "lit" else ()
        pixel, j = _stratum_samples(offsets, tid, n_t, spp)
        for s in range(0, pixel.size, BATCH_RAYS):
            pk, jk = pixel[s : s + BATCH_RAYS], j[s : s + BATCH_RAYS]
            u = np.mod(points[jk] + rotation[pk], 1.0)
            accum_batch = _trace_batch(rs, cam, snap, lights, shading, layout, pk, u)
            for c in range(4):
                accum[:, c] += np.bincount(pk, weights=accum_batch[:, c], minlength=n_pix)
            rays += pk.size
        report.step(tid + 1)
    report.close()
    rgba = (accum / spp).reshape(height, width, 4).astype(np.float32)
    return ReferenceResult(rgba, _time.perf_counter() - start, rays, n_t)


@dataclass(frozen=True)
class _Layout:
    """Column of each sampled dimension in the Sobol' set (-1: not sampled)."""

    pixel: int
    lens: int
    light: int
    dome: int
    wavelength: int
    size: int


def _dimension_layout(effects: Effects, pixel_filter: str, scene, camera, frame, shading) -> _Layout:
    col = 0
    cols = {}
    for name, on in (
        ("pixel", pixel_filter == "box"),
        ("lens", effects.dof),
        ("light", effects.shadows),
        ("dome", shading == "lit" and _has_dome(scene, camera, effects.root_time, frame)),
        ("wavelength", effects.aberration),
    ):
        cols[name] = col if on else -1
        col += (1 if name == "wavelength" else 2) if on else 0
    return _Layout(size=max(col, 1), **cols)


def _has_dome(scene, camera, t, frame) -> bool:
    snap = scene.snapshot(t, camera, base_time=frame)
    return any(l.kind == "dome" for l in shaded_lights(snap))


def _shutter_times(effects: Effects, spp: int, max_steps: int, rng) -> np.ndarray:
    if not effects.mb:
        return np.array([effects.root_time])
    n_t = int(min(spp, max_steps))
    t0, t1 = effects.shutter
    return t0 + (t1 - t0) * (np.arange(n_t) + rng.random(n_t)) / n_t


def _sobol(dims: int, n: int, seed: int) -> np.ndarray:
    m = int(np.ceil(np.log2(max(n, 2))))
    return qmc.Sobol(dims, scramble=True, seed=seed).random_base2(m)[:n]


def _stratum_samples(offsets: np.ndarray, tid: int, n_t: int, spp: int):
    """(pixel, sample index) pairs whose time stratum is ``tid``."""
    first = np.mod(tid - offsets, n_t)
    per = -(-spp // n_t)
    j = first[:, None] + n_t * np.arange(per)[None, :]
    pixel = np.broadcast_to(np.arange(offsets.size)[:, None], j.shape)
    keep = j < spp
    return pixel[keep], j[keep]


def _trace_batch(rs, cam, snap, lights, shading, layout: _Layout, pixel, u) -> np.ndarray:
    """(n, 4) RGBA of one sample per (pixel, Sobol' row)."""
    n = pixel.size
    px = (pixel % cam.width).astype(np.float64)
    py = (pixel // cam.width).astype(np.float64)
    if layout.pixel >= 0:
        px += u[:, layout.pixel]
        py += u[:, layout.pixel + 1]
    else:
        px += 0.5
        py += 0.5
    wavelength = None
    if layout.wavelength >= 0:
        wavelength = 2.0 * u[:, layout.wavelength] - 1.0
        px, py = undistort(np.stack([px, py], axis=-1), cam.width, cam.height, wavelength).T
    lens_u = lens_v = 0.0
    if layout.lens >= 0:  # stratified square → uniform disk (the lens domain)
        lens_u, lens_v = concentric_disk(2.0 * u[:, layout.lens] - 1.0, 2.0 * u[:, layout.lens + 1] - 1.0)
    origins, dirs = cam.world_rays(px, py, lens_u, lens_v)
    hits = rs.intersect(origins, dirs)
    out = np.zeros((n, 4))
    idx = np.nonzero(hits.hit)[0]
    if idx.size == 0:
        return out
    sub = type(hits)(hits.t[idx], hits.item[idx], hits.prim[idx], hits.bary[idx])
    position, normal = rs.surface(sub, origins[idx], dirs[idx])
    albedo = albedo_at(snap, sub)
    if shading == "lit":
        light_uv = None
        if layout.light >= 0:
            light_uv = 2.0 * u[idx, layout.light : layout.light + 2] - 1.0
        dome_xi = u[idx, None, layout.dome : layout.dome + 2] if layout.dome >= 0 else None
        radiance = shade(rs, position, normal, dirs[idx], albedo, light_uv, dome_xi, lights).radiance("lit")
    else:
        radiance = albedo
    if wavelength is not None:
        radiance = radiance * wavelength_tint(wavelength[idx])
    out[idx, :3] = radiance
    out[idx, 3] = 1.0
    return out


class _Progress:
    """A tqdm bar on a terminal, else one line per step on stderr."""

    def __init__(self, total: int, label: str = "reference"):
        self.total, self.label = total, label
        self.bar = None
        if sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=label, unit="time step", leave=False)

    def step(self, done: int) -> None:
        if self.bar is not None:
            self.bar.update(done - self.bar.n)
        elif self.total > 1 and (done == self.total or done % max(1, self.total // 10) == 0):
            print(f"{self.label}: time step {done}/{self.total}", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
