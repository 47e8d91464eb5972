"""Ground truth: distribution ray tracing of the USD scene with embree (paper §6, DESIGN.md).

Every pixel averages ``spp`` stratified samples over the active sample domain (DESIGN.md
conventions): ``time`` over the shutter interval (object and camera motion), ``lens_u, lens_v``
over the thin-lens aperture, ``light_u, light_v`` over every area light, ``wavelength`` (chromatic aberration: the ray leaves through the
undistorted pixel position and the sample is tinted by the wavelength's RGB response), plus the pixel area
(box filter) and, with a dome light, one cosine-weighted ambient-occlusion ray per sample; with
``--shading gi`` one path of ``--bounces`` diffuse bounces per sample (:mod:`planner.gi`).
Primary rays see only depths inside the camera's clippingRange, as the LDI
(:meth:`planner.camera.ThinLensCamera.clip_distances`); shadow and dome rays are not clipped.
Shading is the same function the LDI uses (:func:`planner.shading.shade`), so the reference
differs from a warped result only by what warping gets wrong.

Sampling: times are ``n_t = min(spp, max_time_steps)`` jittered strata of the shutter shared
by all pixels (embree has no motion blur: one embree scene per time); pixel ``k``'s sample
``j`` uses stratum ``(j + o_k) mod n_t`` with a random per-pixel offset ``o_k``. The other
dimensions use one scrambled Sobol' set of ``spp`` points, Cranley–Patterson rotated per pixel.
Deterministic for a given seed. Precision: rays and shading float64, output float32.

One output of a plan (planner/aggregation.py's module doc) is rendered by narrowing the domain:

``view = (view_u, view_v)`` in [-1, 1]²
    a stereo / light-field view: the centre of projection moves by ``(0.5 view_u baseline,
    0.5 view_v baseline)`` in camera X, Y (scene units), off-axis with zero parallax at the
    focus distance — exactly the view flow (:func:`planner.flow.compose.exact_flow`,
    :meth:`planner.camera.ThinLensCamera.camera_rays`). ``baseline`` defaults to
    :func:`tools.bake.default_baseline` of the camera at the shutter centre. ``left`` is
    ``view_u = -1``, ``right`` ``+1``; light-field view (i, j) of N x M is ``(-1 + 2 i / (N - 1),
    -1 + 2 j / (M - 1))`` (the reference is the exact view: the plan's inter-view tent prefilter
    is not applied).
``time_window = (T0, T1)`` and ``time_filter``
    shutter coordinates s in [-1, 1] (-1 open, +1 close; time code as
    :meth:`planner.flow.compose.FlowContext.time_of`). Times follow a density over
    [T0, T1]: ``"box"`` (uniform, the default), ``"tent"`` (``1 - |s - c| / h`` centred on the
    window with half its width — over the whole shutter the aggregation's ``tent`` shutter), or
    ``("tent", c, h)`` with an explicit centre and half-width (an ``upsample:K`` frame j is
    ``c = -1 + 2 (j + 1) / (K + 1)``, ``h = 2 / (K + 1)``), clipped to the window and
    renormalised. The density is importance-sampled: the stratified uniform times above go
    through its inverse CDF, every sample keeps weight 1. Without motion blur there is no time
    dimension and the one time is the tent centre (or the window centre), clipped to the window.
The defaults (view 0, window [-1, 1], box) are the plain reference, bit for bit.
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
from planner.gi import DIMS_PER_BOUNCE, GiSettings, path_radiance
from planner.raytrace import RayScene
from planner.shading import albedo_at, shade, shaded_lights
from usd_plugin.errors import MinwarpError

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
    view: tuple[float, float] = (0.0, 0.0),
    baseline: float | None = None,
    time_window: tuple[float, float] = (-1.0, 1.0),
    time_filter="box",
    gi: GiSettings | None = None,
    photons: int | None = None,
    wavelength_bins: int | None = None,
) -> ReferenceResult:
    """Render ``frame`` of ``scene`` with ``spp`` samples per pixel over ``effects``' domain.

    ``view``, ``baseline``, ``time_window`` and ``time_filter`` narrow it to one output of a
    plan (module doc); bad values raise :class:`MinwarpError` naming the command-line flag.
    ``shading="gi"`` adds one path of ``gi.bounces`` diffuse bounces per sample
    (:func:`planner.gi.path_radiance`; default :class:`planner.gi.GiSettings`).
    With ``effects.caustics`` the caustics through the dielectrics are added by light tracing
    (:mod:`tools.reference_caustics`: ``photons`` per light, ``wavelength_bins`` strata of the
    wavelength; their defaults there).
    """
    if spp < 1:
        raise ValueError("spp must be >= 1")
    view, density = check_reference_options(view, baseline, time_window, time_filter)
    bounces = (gi or GiSettings()).check().bounces if shading == "gi" else 0
    start = _time.perf_counter()
    n_pix = width * height
    rng = np.random.default_rng(seed)
    times = _shutter_times(effects, spp, max_time_steps, rng, density)
    n_t = times.size
    offsets = rng.integers(0, n_t, n_pix)
    layout = _dimension_layout(effects, pixel_filter, scene, camera, frame, shading, bounces)
    points = _sobol(layout.size, spp, seed)
    rotation = rng.random((n_pix, layout.size))
    view_offset = (0.0, 0.0)
    if any(view):
        if baseline is None:
            from tools.bake import default_baseline

            baseline = default_baseline(scene.snapshot(effects.root_time, camera, base_time=frame).camera)
        view_offset = (0.5 * view[0] * baseline, 0.5 * view[1] * baseline)
    accum = np.zeros((n_pix, 4))
    rays = 0
    report = progress or _Progress(n_t)
    for tid, t in enumerate(times):
        snap = scene.snapshot(float(t), camera, base_time=frame)
        rs = RayScene(snap)
        cam = ThinLensCamera(snap.camera, width, height)
        lights = shaded_lights(snap) if shading in ("lit", "gi") else ()
        pixel, j = _stratum_samples(offsets, tid, n_t, spp)
        for s in range(0, pixel.size, BATCH_RAYS):
            pk, jk = pixel[s : s + BATCH_RAYS], j[s : s + BATCH_RAYS]
            u = np.mod(points[jk] + rotation[pk], 1.0)
            accum_batch = _trace_batch(rs, cam, snap, lights, shading, layout, pk, u, view_offset)
            for c in range(4):
                accum[:, c] += np.bincount(pk, weights=accum_batch[:, c], minlength=n_pix)
            rays += pk.size
        report.step(tid + 1)
    report.close()
    accum /= spp
    if getattr(effects, "caustics", False) and shading in ("lit", "gi"):
        accum[:, :3] += _caustics(scene, camera, frame, effects, width, height, photons, wavelength_bins, seed)
    rgba = accum.reshape(height, width, 4).astype(np.float32)
    return ReferenceResult(rgba, _time.perf_counter() - start, rays, n_t)


def _caustics(scene, camera, frame, effects: Effects, width, height, photons, bins, seed) -> np.ndarray:
    """(H * W, 3) radiance of the caustics at the shutter centre (:mod:`tools.reference_caustics`)."""
    from planner.caustics import DEFAULT_PHOTONS
    from planner.spectral import DEFAULT_WAVELENGTH_BINS
    from tools.reference_caustics import caustic_image

    snap = scene.snapshot(effects.root_time, camera, base_time=frame)
    return caustic_image(snap, width, height, effects.shadows, "wavelength" in effects.dimensions,
                         DEFAULT_PHOTONS if photons is None else photons,
                         DEFAULT_WAVELENGTH_BINS if bins is None else bins, seed)


@dataclass(frozen=True)
class _Layout:
    """Column of each sampled dimension in the Sobol' set (-1: not sampled)."""

    pixel: int
    lens: int
    light: int
    dome: int
    wavelength: int
    size: int
    gi: int = -1  # DIMS_PER_BOUNCE x bounces columns of the indirect path
    bounces: int = 0


def _dimension_layout(effects: Effects, pixel_filter: str, scene, camera, frame, shading, bounces=0) -> _Layout:
    col = 0
    cols = {}
    for name, on in (
        ("pixel", pixel_filter == "box"),
        ("lens", effects.dof),
        ("light", effects.shadows),
        ("dome", shading in ("lit", "gi") and _has_dome(scene, camera, effects.root_time, frame)),
        ("wavelength", effects.aberration),
    ):
        cols[name] = col if on else -1
        col += (1 if name == "wavelength" else 2) if on else 0
    if bounces:
        cols["gi"], cols["bounces"] = col, bounces
        col += DIMS_PER_BOUNCE * bounces
    return _Layout(size=max(col, 1), **cols)


def _has_dome(scene, camera, t, frame) -> bool:
    snap = scene.snapshot(t, camera, base_time=frame)
    return any(l.kind == "dome" for l in shaded_lights(snap))


def check_reference_options(view, baseline, time_window, time_filter):
    """Validate :func:`render_reference`'s output options; MinwarpError naming the flag if bad.

    Returns (view as (u, v) floats, the time density)."""
    view = _check_view(view)
    if baseline is not None:
        _check_baseline(baseline)
    return view, _time_density(time_window, time_filter)


def _check_view(view) -> tuple[float, float]:
    """(view_u, view_v) as floats; one number is (view_u, 0)."""
    values = np.atleast_1d(np.asarray(view, np.float64)).ravel()
    if values.size not in (1, 2):
        raise MinwarpError(f"--view {view!r}: expected U or U,V")
    view = (float(values[0]), float(values[1]) if values.size == 2 else 0.0)
    if not all(np.isfinite(v) and abs(v) <= 1.0 for v in view):
        raise MinwarpError(f"--view {','.join(f'{v:g}' for v in view)}: view_u, view_v must be in [-1, 1]")
    return view


def _check_baseline(baseline) -> None:
    if not (np.isfinite(baseline) and baseline > 0.0):
        raise MinwarpError(f"--baseline {baseline}: must be a finite number > 0 scene units")


@dataclass(frozen=True)
class _TimeDensity:
    """Where in the shutter (s in [-1, 1]) times are drawn: [lo, hi], uniform or a tent (c, h)."""

    lo: float
    hi: float
    tent: tuple[float, float] | None = None

    @property
    def default(self) -> bool:
        return self.tent is None and self.lo == -1.0 and self.hi == 1.0

    def _cdf(self, s):
        """Unnormalised tent CDF (units of h): 0 at c - h, 1 at c + h."""
        c, h = self.tent
        x = np.clip((np.asarray(s, np.float64) - c) / h, -1.0, 1.0)
        return np.where(x <= 0.0, 0.5 * (1.0 + x) ** 2, 1.0 - 0.5 * (1.0 - x) ** 2)

    def sample(self, xi: np.ndarray) -> np.ndarray:
        """Uniform ``xi`` in [0, 1) → shutter coordinates with this density (inverse CDF)."""
        if self.tent is None:
            return self.lo + (self.hi - self.lo) * xi
        c, h = self.tent
        g0, g1 = self._cdf(self.lo), self._cdf(self.hi)
        g = g0 + (g1 - g0) * xi
        x = np.where(g <= 0.5, np.sqrt(2.0 * g) - 1.0, 1.0 - np.sqrt(np.maximum(2.0 * (1.0 - g), 0.0)))
        return np.clip(c + h * x, self.lo, self.hi)

    def centre(self) -> float:
        c = 0.5 * (self.lo + self.hi) if self.tent is None else self.tent[0]
        return float(np.clip(c, self.lo, self.hi))


def _time_density(window, time_filter) -> _TimeDensity:
    try:
        lo, hi = (float(v) for v in window)
    except (TypeError, ValueError):
        raise MinwarpError(f"--time-window {window!r}: expected T0,T1") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and -1.0 <= lo < hi <= 1.0):
        raise MinwarpError(f"--time-window {lo:g},{hi:g}: need -1 <= T0 < T1 <= 1 (fractions of the shutter)")
    if isinstance(time_filter, str):
        if time_filter == "box":
            return _TimeDensity(lo, hi)
        if time_filter == "tent":
            return _TimeDensity(lo, hi, (0.5 * (lo + hi), 0.5 * (hi - lo)))
        raise MinwarpError(f"--shutter {time_filter!r}: expected box or tent")
    try:
        kind, c, h = time_filter
        c, h = float(c), float(h)
    except (TypeError, ValueError):
        raise MinwarpError(f"--frame-tent {time_filter!r}: expected C,H") from None
    if kind != "tent":
        raise MinwarpError(f"--shutter {kind!r}: a centre and half-width need the tent shutter")
    if not (np.isfinite(c) and -1.0 <= c <= 1.0):
        raise MinwarpError(f"--frame-tent {c:g},{h:g}: the centre C must be in [-1, 1]")
    if not (np.isfinite(h) and h > 0.0):
        raise MinwarpError(f"--frame-tent {c:g},{h:g}: the half-width H must be a finite number > 0")
    if c + h <= lo or c - h >= hi:
        raise MinwarpError(f"--frame-tent {c:g},{h:g}: the tent misses --time-window {lo:g},{hi:g}")
    return _TimeDensity(max(lo, c - h), min(hi, c + h), (c, h))


def _shutter_times(effects: Effects, spp: int, max_steps: int, rng, density: _TimeDensity | None = None) -> np.ndarray:
    density = density or _TimeDensity(-1.0, 1.0)
    t0, t1 = effects.shutter
    if not effects.mb:
        if density.default:
            return np.array([effects.root_time])
        return np.array([_time_code(effects.shutter, density.centre())])
    n_t = int(min(spp, max_steps))
    xi = (np.arange(n_t) + rng.random(n_t)) / n_t
    if density.default:
        return t0 + (t1 - t0) * xi
    return _time_code(effects.shutter, density.sample(xi))


def _time_code(shutter, s):
    """Shutter coordinate in [-1, 1] → USD time code (:meth:`FlowContext.time_of`)."""
    t0, t1 = shutter
    return 0.5 * (t0 + t1) + 0.5 * np.asarray(s, np.float64) * (t1 - t0)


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


def _trace_batch(rs, cam, snap, lights, shading, layout: _Layout, pixel, u, view_offset=(0.0, 0.0)) -> np.ndarray:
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
    origins, dirs = cam.world_rays(px, py, lens_u, lens_v, view_offset)
    t_near, t_far = cam.clip_distances(dirs)  # the camera's clippingRange, per sample
    hits = rs.intersect(origins, dirs, t_far, t_near)
    out = np.zeros((n, 4))
    idx = np.nonzero(hits.hit)[0]
    if idx.size == 0:
        return out
    sub = type(hits)(hits.t[idx], hits.item[idx], hits.prim[idx], hits.bary[idx])
    position, normal = rs.surface(sub, origins[idx], dirs[idx])
    albedo = albedo_at(snap, sub)
    if shading in ("lit", "gi"):
        light_uv = None
        if layout.light >= 0:
            light_uv = 2.0 * u[idx, layout.light : layout.light + 2] - 1.0
        dome_xi = u[idx, None, layout.dome : layout.dome + 2] if layout.dome >= 0 else None
        radiance = shade(rs, position, normal, dirs[idx], albedo, light_uv, dome_xi, lights).radiance("lit")
        if layout.bounces:
            xi = u[idx, layout.gi : layout.gi + DIMS_PER_BOUNCE * layout.bounces].reshape(-1, layout.bounces, DIMS_PER_BOUNCE)
            radiance = radiance + path_radiance(rs, position, normal, dirs[idx], albedo, lights, xi)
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
