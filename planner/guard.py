"""The guard band (issue 11 item 3): the root LDI and its flow are rendered wider than the frame.

A pixel of a sample's image is an inverse warp of an LDI texel. Near the frame border that texel
can lie outside the frame at the root sample: an object that enters the frame during the shutter,
or what a lens sample at the rim sees past the border. An LDI of the frame alone has no such
texel, and the warp leaves a ghost (a streak cut at the border) or a seam. So the whole pipeline
(LDI, flow, plan, replay) runs on the *extended frame* of ``(W + 2 g) x (H + 2 g)`` pixels for a
``W x H`` frame: the camera's film widened by g pixels on each side, same focal length, pixel
pitch and principal point (:func:`planner.camera.widen_camera`), so frame pixel ``(i, j)`` is
extended pixel ``(i + g, j + g)`` and every per-pixel flow is unchanged. The executor images are
cropped back to the frame before they are written or compared
(:func:`gpu.outputs.crop_guard_band`); g is recorded in ``Ldi.extra["guard_band"]``
(:attr:`flowschema.ldi.Ldi.guard_band`), which travels with the LDI side-car of the plan.

Choosing g (:func:`choose_guard_band`): a *probe*, a low-resolution LDI (at most
:data:`PROBE_SIZE` pixels on its longer side, albedo, every layer) of the frame widened by the cap
``max(W, H) * CAP_FRACTION``, and its exact flow (:func:`planner.flow.compose.exact_flow`) at
the extremes of the sample domain (:func:`extreme_samples`). The *reach* is the farthest any
probe texel lies outside the frame (Chebyshev distance past the border, frame pixels) among
the texels whose flow lands strictly inside the frame at some extreme sample (a texel on the
border that does not move inwards stays outside). Then ``g = ceil(reach + 1/2 + pitch)``,
capped: 1/2 from a pixel centre to its pixel's outer edge; ``pitch`` (frame pixels per probe
pixel, >= 1) for the texels between two probe pixels (``pitch - 1``) and one pixel for the
samples between the extremes and the flow model's interpolation error. ``g = 0`` when the domain
is empty (a shot without effects: no probe, output identical to a frame-only render) or nothing
from outside reaches the frame.
Independent of the pilot count (the sweep of ``--pilots`` keeps one LDI). Surface flow only:
the light dimensions move shadows on surfaces already in the LDI, not the surfaces.
Numerics: float64 positions; one probe pixel is ``pitch`` frame pixels, so thin objects
narrower than that can be missed by the probe (the margin covers the rest of the error).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from flowschema.domain import SampleDomain
from planner.camera import widen_camera
from planner.flow.compose import FlowContext, exact_flow
from usd_plugin.snapshot import SceneSnapshot

#: the probe LDI's longer side, pixels (its extended frame; smaller frames are probed at full size)
PROBE_SIZE = 96
#: the largest guard band, as a fraction of the frame's longer side
CAP_FRACTION = 0.25
#: time samples of the probe across the shutter (curved motion is followed at these)
TIME_VALUES = 5
#: lens samples on the rim of the unit disk (the flow is linear in the lens sample: its extremes
#: lie on the rim; 16 directions miss at most 1 - cos(11.25 deg) = 2 % of the blur radius)
LENS_DIRECTIONS = 16


@dataclass
class GuardBand:
    """The guard band of one frame, and why.

    ``pixels``: g, frame pixels on each side; ``reach``: the farthest outside the frame (frame
    pixels) that a probed source lies and still reaches the frame, 0 when none does; ``cap``:
    the largest g allowed; ``pitch``: frame pixels per probe pixel; ``margin``: pixels added to
    the reach (module doc); ``probe``: the probe's
    (width, height) in pixels, (0, 0) when none ran; ``sample``: the extreme sample where the
    reach was found ({dimension: value}); ``seconds``: the probe's cost.
    """

    pixels: int
    reach: float
    cap: int
    frame: tuple[int, int]
    pitch: float = 1.0
    margin: float = 0.0
    probe: tuple[int, int] = (0, 0)
    sample: dict = field(default_factory=dict)
    seconds: float = 0.0
    reason: str = ""
    ray_scene: object = field(default=None, repr=False)  # the probe's embree scene, for the LDI

    @property
    def capped(self) -> bool:
        """Whether the band the shot needs is wider than the cap (the border can keep a seam)."""
        return self.reach > 0.0 and self.reach + self.margin > self.cap

    @property
    def extended(self) -> tuple[int, int]:
        """(width, height) of the extended frame the pipeline runs on, pixels."""
        return self.frame[0] + 2 * self.pixels, self.frame[1] + 2 * self.pixels

    def widen(self, snapshot: SceneSnapshot) -> SceneSnapshot:
        """``snapshot`` through the widened camera (the root snapshot of the extended frame)."""
        return dataclasses.replace(snapshot, camera=widen_camera(snapshot.camera, *self.frame, self.pixels))

    def message(self) -> str:
        """One progress line: what was chosen and why, and what it costs in pixels."""
        (w, h), (ew, eh) = self.frame, self.extended
        cost = f"LDI {ew}x{eh} for the {w}x{h} frame (+{100.0 * (ew * eh / (w * h) - 1.0):.0f} % pixels)"
        return f"guard band: {self.pixels} px, {self.reason}; {cost}, probe {self.seconds:.2f} s"


def extreme_samples(domain: SampleDomain) -> np.ndarray:
    """(n, n_d) float64 samples at the extremes of ``domain``, the root first.

    ``time``: :data:`TIME_VALUES` values from shutter open to close; ``lens_u, lens_v``:
    :data:`LENS_DIRECTIONS` points on the rim of the unit disk; ``wavelength``, ``view_u``,
    ``view_v``: their lo and hi; ``light_u, light_v``: 0 (they do not move surfaces). The
    product of these sets, so combined effects (a moving object out of focus) reach their
    extremes together.
    """
    names = domain.names
    if not names:
        return np.zeros((1, 0))
    axes: list[tuple[tuple[int, ...], np.ndarray]] = []  # (dimension indices, (k, len) values)
    lens = [names.index(n) for n in ("lens_u", "lens_v") if n in names]
    if lens:
        a = 2.0 * np.pi * np.arange(LENS_DIRECTIONS) / LENS_DIRECTIONS
        rim = np.stack([np.cos(a), np.sin(a)], axis=-1)
        axes.append((tuple(lens), rim if len(lens) == 2 else np.array([[-1.0], [1.0]])))
    for d, name in enumerate(names):
        if name == "time":
            axes.append(((d,), np.linspace(domain.lo[d], domain.hi[d], TIME_VALUES)[:, None]))
        elif name in ("wavelength", "view_u", "view_v"):
            axes.append(((d,), np.array([[domain.lo[d]], [domain.hi[d]]])))
    samples = np.zeros((1, len(names)))
    for dims, values in axes:
        grown = np.repeat(samples, values.shape[0], axis=0)
        grown[:, list(dims)] = np.tile(values, (samples.shape[0], 1))
        samples = grown
    return np.concatenate([np.zeros((1, len(names))), samples], axis=0)


def choose_guard_band(ctx: FlowContext, domain: SampleDomain, root: SceneSnapshot, width: int, height: int,
                      layers: int, frame: float, max_fraction: float = CAP_FRACTION) -> GuardBand:
    """The guard band of a ``width x height`` frame (module doc), from a probe of the shot.

    ``ctx``: the flow context of the frame (``ctx.shot`` must offer ``guarded(width, height, g)``,
    the shot through a widened camera, as :meth:`tools.shot.Shot.guarded`); ``root``: the root
    snapshot; ``layers``: the LDI's layer budget; ``frame``: the shot's frame (the base time of
    the flow).
    """
    from planner.ldi import render_ldi
    from planner.raytrace import RayScene

    t0 = time.perf_counter()
    cap = int(max_fraction * max(width, height))
    if not any(not n.startswith("light") for n in domain.names) or cap < 1:
        why = ("no sample dimension: nothing moves" if domain.n_d == 0 else
               "only light dimensions: they move shadows, not surfaces" if cap >= 1 else
               f"the {width}x{height} frame is too small for one")
        return GuardBand(0, 0.0, cap, (width, height), reason=why)
    ext_w, ext_h = width + 2 * cap, height + 2 * cap
    probe_w = min(ext_w, int(math.ceil(ext_w * PROBE_SIZE / max(ext_w, ext_h))))
    pitch = ext_w / probe_w  # frame pixels per probe pixel, both axes (square pixels)
    probe_h = max(1, int(round(ext_h / pitch)))
    wide_shot = ctx.shot.guarded(width, height, cap)
    probe_snap = dataclasses.replace(root, camera=widen_camera(root.camera, width, height, cap))
    rs = RayScene(root)
    probe = render_ldi(probe_snap, probe_w, probe_h, layers, "albedo", frame, ray_scene=rs)
    probe_ctx = dataclasses.replace(ctx, shot=wide_shot)

    def to_frame(x, y):
        """Probe pixels → frame pixels (the frame's top-left corner is 0, 0)."""
        return (x - 0.5 * probe_w) * pitch + 0.5 * width, (y - 0.5 * probe_h) * pitch + 0.5 * height

    ys, xs = np.mgrid[0:probe_h, 0:probe_w]
    cx, cy = to_frame(xs + 0.5, ys + 0.5)
    outside = np.maximum.reduce([-cx, cx - width, -cy, cy - height])  # (h, w), > 0 outside the frame
    source = probe.coverage & (outside > 0.0)[None]  # (L, h, w)
    reach, where = 0.0, None
    samples = extreme_samples(domain)
    t_index = domain.index("time") if "time" in domain.names else None
    groups = [samples] if t_index is None else [samples[samples[:, t_index] == t] for t in np.unique(samples[:, t_index])]
    for group in groups:  # one time (one snapshot) at a time: memory (n, L, h, w, 3) per group
        if not source.any():
            break
        flow = exact_flow(probe, domain, group, probe_ctx)
        fx, fy = to_frame(flow[..., 0], flow[..., 1])
        with np.errstate(invalid="ignore"):
            lands = (fx > 0.0) & (fx < width) & (fy > 0.0) & (fy < height)  # NaN: False
        hits = lands & source[None]
        if hits.any():
            dist = np.where(hits, outside[None, None], 0.0)
            i = int(np.argmax(dist.reshape(dist.shape[0], -1).max(axis=1)))
            if dist[i].max() > reach:
                reach, where = float(dist[i].max()), group[i]
    margin = 0.5 + pitch
    band = GuardBand(0, reach, cap, (width, height), pitch, margin, (probe_w, probe_h), seconds=0.0, ray_scene=rs)
    if where is None:
        band.reason = f"no source outside the frame reaches it at {samples.shape[0]} extreme samples"
    else:
        band.sample = {n: round(float(v), 3) for n, v in zip(domain.names, where)}
        at = ", ".join(f"{n} {v:g}" for n, v in band.sample.items() if not n.startswith("light")) or "the root"
        band.pixels = min(cap, int(math.ceil(reach + margin)))
        band.reason = (f"sources up to {reach:.1f} px outside the frame reach it (at {at}) + {margin:.1f} px margin "
                       f"(pixel edge and probe pitch {pitch:.2f} px)")
        if band.capped:
            band.reason += (f", capped at {max_fraction:g} x the frame's longer side = {cap} px "
                            "(sources farther out are missing: the border can show a seam)")
    band.seconds = time.perf_counter() - t0
    return band
