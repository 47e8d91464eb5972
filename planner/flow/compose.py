"""The exact distribution flow f(0, s) of every LDI pixel (paper §4.2), components composed in
light-transport order: object motion (time) → camera and view (time, lens, view) → aberration.

This is the ground truth the RBF model (:mod:`planner.rbf`) interpolates from pilot samples.
Shadow flow acts on shadow (visibility) layers only and lives in :mod:`planner.flow.shadow`.
Float64; empty LDI pixels are NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flowschema.domain import SampleDomain
from flowschema.ldi import Ldi
from planner.camera import ThinLensCamera
from planner.flow.aberration import aberrate
from planner.flow.camera import project
from planner.flow.object import surface_points


@dataclass(frozen=True)
class FlowContext:
    """What the flow needs besides the LDI: the shot, its shutter, and the view geometry.

    shutter: absolute time codes (open, close); baseline: stereo / light-field baseline in scene
    units along camera X (view_u) and Y (view_v). ``aberration``: whether the ``wavelength``
    dimension distorts the lens (chromatic aberration, §4.2.5); False when the dimension is there
    for spectral caustics alone (§4.2.3), which move only the caustic.
    """

    shot: object  # tools.shot.Shot or any object with snapshot(time, camera, base_time)
    shutter: tuple[float, float]
    baseline: tuple[float, float] = (0.0, 0.0)
    aberration: bool = True

    def time_of(self, s_time: float) -> float:
        """Sample value in [-1, 1] → USD time code in the shutter interval."""
        t0, t1 = self.shutter
        return 0.5 * (t0 + t1) + 0.5 * s_time * (t1 - t0)


def sample_values(domain: SampleDomain, s: np.ndarray) -> dict[str, float]:
    """A sample (n_d,) as ``{dimension: value}``, absent dimensions at 0 (their root)."""
    values = dict.fromkeys(("time", "lens_u", "lens_v", "light_u", "light_v", "wavelength", "view_u", "view_v"), 0.0)
    values.update({name: float(v) for name, v in zip(domain.names, s)})
    return values


def exact_flow(ldi: Ldi, domain: SampleDomain, samples: np.ndarray, ctx: FlowContext,
               cache: dict | None = None) -> np.ndarray:
    """(n_s, L, H, W, 3) float64 flow of every LDI pixel at each sample (n_s, n_d).

    ``cache``: a dict kept across calls on the same LDI and context (pilot batches): the scene
    snapshot and the covered texels' world positions of the last time code (a static shot, or
    a lens-only domain, computes them once for all its samples)."""
    samples = np.atleast_2d(np.asarray(samples, np.float64))
    valid = ldi.coverage.reshape(-1)
    out = np.full((samples.shape[0], valid.size, 3), np.nan)
    cache = {} if cache is None else cache
    for i, s in enumerate(samples):
        v = sample_values(domain, s)
        t = ctx.time_of(v["time"])
        if t not in cache:
            snap = ctx.shot.snapshot(t, None, base_time=ldi.frame)
            oid = ldi.object_id.reshape(-1)[valid]
            world = surface_points(snap, oid, ldi.prim_id.reshape(-1)[valid], ldi.bary.reshape(-1, 2)[valid])
            cache.clear()  # one time code at a time: the world positions are 24 B per covered texel
            cache[t] = (snap, world)
        snap, world = cache[t]
        cam = ThinLensCamera(snap.camera, ldi.width, ldi.height)
        view = (0.5 * v["view_u"] * ctx.baseline[0], 0.5 * v["view_v"] * ctx.baseline[1])
        screen = project(cam, world, v["lens_u"], v["lens_v"], view)
        if v["wavelength"] != 0.0 and ctx.aberration:
            screen = aberrate(screen, ldi.width, ldi.height, v["wavelength"], frame=ldi.frame_size)
        out[i, valid] = screen
    return out.reshape((samples.shape[0],) + ldi.depth.shape + (3,))
