"""Everything ``minwarp view`` shows, without a window: the shot, its progressive replay, the
output modes and the viewport image (tested headless; :mod:`tools.view.window` draws it).

Replay. The plan is replayed progressively in a worker thread: prefixes of the traversal of
1/16, 1/8, 1/4, 1/2 and all of the samples (``--progressive`` semantics, each a valid preview,
:func:`gpu.executor.n_progressive_steps`), each shown as it completes, so a first image comes
after ~1/16 of the work and the whole replay costs under twice a single one. A change
(refocus, f-stop) cancels the replay in flight between two steps and starts a new one.

Viewport. The image of the current mode, times ``2 ** exposure``, sRGB-encoded and clamped to
8 bits exactly as the PNG previews (:func:`flowschema.images.srgb_encode`), or through an OCIO
display / view (``--ocio-display`` / ``--ocio-view``, :mod:`tools.view.display`; the 'o' key
switches between the two), 1:1 in pixels, the frame without the LDI's guard band. Modes (what the plan's outputs allow):
``beauty`` (single or the upsampled frame / light-field view the scrubber selects),
``left`` / ``right`` / ``anaglyph`` (stereo: red from the left eye, green and blue from the
right), ``layer`` (LDI layer k's shaded colour), ``depth`` (LDI layer 0's camera depth, near
white to far black, log scale) and ``flow`` (the flow model at the scrubbed sample: hue = the
direction of the screen motion against the root, value = its length, 1 at ``FLOW_FULL`` px).

Refocus. ``focus_at(x, y)`` sets the focus distance to the camera depth of the front surface
under frame pixel (x, y) (the focal plane is planar, so camera depth is the focus distance),
then refits the flow model from the *same* LDI (pilot flows are geometry, no shading) and
re-plans: nothing is re-shaded, unless the new lens blurs sources from further outside the
frame than the LDI's guard band holds (:mod:`planner.guard`'s probe decides); then the LDI is
shaded again with the wider band (the whole frame: shading only the added ring is not done).
"""

from __future__ import annotations

import dataclasses
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usd_plugin.errors import MinwarpError

#: prefixes of the traversal replayed one after another (fractions of the plan's samples)
PROGRESSIVE_FRACTIONS = (1 / 16, 1 / 8, 1 / 4, 1 / 2, 1.0)
#: screen motion (pixels) shown at full brightness in the flow mode
FLOW_FULL = 8.0
MODES = ("beauty", "left", "right", "anaglyph", "layer", "depth", "flow")


class Cancelled(Exception):
    """A replay superseded by a newer one (raised from the executor's step callback)."""


@dataclass
class Status:
    """What the status line says: samples replayed of the plan's, ms per sample of the last
    replay, the stop rule's estimated error of the image shown and its tolerance (a plan with
    nested levels, :class:`gpu.executor.StopRule`; NaN otherwise, or before its first level
    ends), and the last refocus / re-plan time (seconds)."""

    done: int = 0
    total: int = 0
    ms_per_sample: float = 0.0
    estimated_error: float = float("nan")
    tolerance: float = 0.0
    replan_seconds: float | None = None
    message: str = ""


@dataclass
class ViewSession:
    """A shot in the viewer: ``ldi``, ``flow``, ``plan`` and, for refocusing, the ``shot`` and
    the bake ``settings`` it came from (:func:`open_session`)."""

    ldi: object
    flow: object
    plan: object
    shot: object | None
    settings: object
    effects: object | None = None
    reference: np.ndarray | None = None
    backend: str = "cpu"
    mode: str = "beauty"
    index: int = 0  # light-field view / upsampled frame, LDI layer, or flow sample
    exposure: float = 0.0
    display: object | None = None  # tools.view.display.OcioDisplay, None: the previews' sRGB encoding
    use_display: bool = True  # the 'o' key: the OCIO display (when there is one) or the sRGB encoding
    show_reference: bool = False
    status: Status = field(default_factory=Status)
    images: dict = field(default_factory=dict)
    _generation: int = 0
    _thread: threading.Thread | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    # -- replay -----------------------------------------------------------------------------
    def start_replay(self, on_update=None, fractions=PROGRESSIVE_FRACTIONS) -> None:
        """Replay progressively in a worker thread (module doc); ``on_update()`` after each prefix."""
        self._generation += 1
        generation = self._generation
        self._thread = threading.Thread(target=self._replay, args=(generation, on_update, fractions), daemon=True)
        self._thread.start()

    def wait(self, timeout: float | None = None) -> None:
        """Until the replay in flight is done."""
        if self._thread is not None:
            self._thread.join(timeout)

    def stop(self) -> None:
        """Cancel the replay in flight (it ends at its next step) and wait for it."""
        self._generation += 1
        self.wait(30.0)

    @property
    def replaying(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _replay(self, generation, on_update, fractions) -> None:
        from gpu.executor import n_progressive_steps
        from gpu.outputs import crop_guard_band
        from tools.bake import make_executor

        def step(done: int) -> None:
            if generation != self._generation:
                raise Cancelled()

        plan = self.plan
        counts = sorted({n_progressive_steps(plan.n_samples, f) for f in fractions})
        try:
            executor = make_executor(self.backend, on_step=step)
            try:
                for n in counts:
                    t = time.perf_counter()
                    stats: dict = {}
                    images = executor.replay(self.ldi, self.flow, plan, progressive=n / plan.n_samples, stats=stats)
                    seconds = time.perf_counter() - t
                    if generation != self._generation:
                        return
                    with self._lock:
                        self.images = crop_guard_band(images, self.ldi.guard_band)
                        self.status.done, self.status.total = n, plan.n_samples
                        self.status.ms_per_sample = 1000.0 * seconds / n
                        self.status.estimated_error = float(stats.get("estimated_error", float("nan")))
                        self.status.tolerance = float(stats.get("tolerance", 0.0))
                    if on_update:
                        on_update()
            finally:
                release = getattr(executor, "release", None)
                if release:
                    release()
        except Cancelled:
            return
        except MinwarpError as err:
            self.status.message = str(err)
            if on_update:
                on_update()

    # -- what the viewport shows ------------------------------------------------------------
    def modes(self) -> list[str]:
        """The modes this plan's outputs allow (module doc), in key order."""
        kinds = {o.kind for o in self.plan.outputs}
        out = ["beauty"] if kinds & {"single", "lightfield", "upsample"} else []
        if "stereo" in kinds:
            out += ["left", "right", "anaglyph"]
        return out + ["layer", "depth", "flow"]

    def scrub_count(self) -> int:
        """How many values the scrubber has in this mode (views, frames, layers or samples)."""
        if self.mode == "beauty":
            return max(1, len(self._beauty_names()))
        if self.mode == "layer":
            return self.ldi.layer_count
        if self.mode == "flow":
            return self.plan.n_samples
        return 1

    def _beauty_names(self) -> list[str]:
        return [o.name for o in self.plan.outputs if o.kind in ("single", "lightfield", "upsample")]

    def current_image(self) -> np.ndarray | None:
        """(H, W, 3) float linear RGB (premultiplied, over black) of the mode, or None before the
        first prefix of the replay is done."""
        if self.show_reference and self.reference is not None:
            return self.reference[..., :3]
        g = self.ldi.guard_band
        crop = (slice(g, self.ldi.height - g), slice(g, self.ldi.width - g)) if g else (slice(None), slice(None))
        if self.mode == "layer":
            k = min(self.index, self.ldi.layer_count - 1)
            return self.ldi.color[k][crop] * self.ldi.coverage[k][crop][..., None]
        if self.mode == "depth":
            return np.repeat(_depth_shade(self.ldi.depth[0][crop], self.ldi.coverage[0][crop])[..., None], 3, axis=-1)
        if self.mode == "flow":
            return _flow_colours(self.flow, self.plan.samples[min(self.index, self.plan.n_samples - 1)])[crop]
        with self._lock:
            images = self.images
        if not images:
            return None
        if self.mode == "beauty":
            names = self._beauty_names()
            return images[names[min(self.index, len(names) - 1)]][..., :3]
        left, right = _stereo(images, self.plan.outputs)
        if self.mode == "left":
            return left[..., :3]
        if self.mode == "right":
            return right[..., :3]
        return np.concatenate([left[..., :1], right[..., 1:3]], axis=-1)  # anaglyph: red from the left eye

    def viewport(self) -> np.ndarray:
        """(H, W, 3) uint8: the current image, exposed, and sRGB-encoded as the PNG previews or
        through the OCIO display (module doc). The depth and flow modes are pictures, not
        radiance: they are always shown as they are encoded."""
        from flowschema.images import srgb_encode

        w, h = self.ldi.frame_size
        img = self.current_image()
        if img is None:
            return np.zeros((h, w, 3), np.uint8)
        exposed = np.asarray(img, np.float64) * 2.0 ** self.exposure
        if self.display is not None and self.use_display and self.mode not in ("depth", "flow"):
            return self.display.encode(exposed)
        return np.round(srgb_encode(exposed) * 255.0).astype(np.uint8)

    @property
    def display_label(self) -> str:
        """What the viewport's encoding is, for the status line."""
        return self.display.label if self.display is not None and self.use_display else "sRGB"

    def metrics(self) -> tuple[float, float] | None:
        """(SSIM, PSNR dB) of the current beauty image against the reference, when there is one."""
        from tools.quality import ssim_psnr

        if self.reference is None or self.show_reference or self.mode not in ("beauty", "left"):
            return None
        img = self.current_image()
        if img is None or img.shape[:2] != self.reference.shape[:2]:
            return None
        return ssim_psnr(img, self.reference)

    # -- changes ------------------------------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        if mode not in self.modes():
            raise MinwarpError(f"mode {mode!r}: this plan offers {', '.join(self.modes())}")
        self.mode, self.index = mode, 0

    def scrub(self, delta: int) -> None:
        self.index = int(np.clip(self.index + delta, 0, self.scrub_count() - 1))

    def depth_at(self, x: int, y: int) -> float | None:
        """Camera depth (scene units) of the front surface under frame pixel (x, y), None on a
        pixel that shows no surface."""
        g = self.ldi.guard_band
        w, h = self.ldi.frame_size
        if not (0 <= x < w and 0 <= y < h):
            return None
        covered = self.ldi.coverage[:, y + g, x + g]
        if not covered.any():
            return None
        k = int(np.argmax(covered))
        return float(self.ldi.depth[k, y + g, x + g])

    def focus_at(self, x: int, y: int, on_update=None) -> float | None:
        """Refocus on frame pixel (x, y) (module doc); the seconds the re-plan took, None when the
        pixel shows no surface (nothing changes)."""
        depth = self.depth_at(x, y)
        if depth is None or not np.isfinite(depth) or depth <= 0.0:
            return None
        return self.replan(focus_distance=depth, on_update=on_update)

    def replan(self, focus_distance: float | None = None, fstop: float | None = None, on_update=None) -> float:
        """A new flow model and plan for a changed lens, from the same LDI (no shading); starts the
        replay. Seconds taken (fit + plan)."""
        if self.shot is None:
            raise MinwarpError("refocus needs the shot's scene (it could not be opened)")
        from planner.aggregation import output_views
        from planner.domain import build_domain
        from planner.effects import resolve_effects
        from planner.flow.compose import FlowContext
        from planner.flow.shadow import shadow_layers_needed
        from planner.flowmodel import build_flow_model
        from planner.guard import choose_guard_band
        from planner.ldi import render_ldi
        from planner.plan import DEFAULT_MAX_SAMPLES, make_plan
        from tools.bake import default_baseline

        t = time.perf_counter()
        self._generation += 1  # cancel the replay in flight
        s = self.settings
        shot = dataclasses.replace(self.shot, guard_band=None,
                                   focus_distance=focus_distance if focus_distance is not None else self.shot.focus_distance,
                                   fstop=fstop if fstop is not None else self.shot.fstop)
        effects = resolve_effects(shot, shot.camera, shot.frame, s.effects, s.shading)
        domain = build_domain(effects, output_views(s.outputs))
        w, h = self.ldi.frame_size
        snap = shot.snapshot(effects.root_time)
        baseline = s.baseline if s.baseline is not None else default_baseline(snap.camera)
        ctx = FlowContext(shot, effects.shutter, baseline=(baseline, baseline))
        guard = choose_guard_band(ctx, domain, snap, w, h, s.layers, shot.frame)  # planner.guard
        ldi, reshaded = self.ldi, False
        if guard.pixels > ldi.guard_band:  # the new blur reaches further out: shade the wider frame
            ldi = render_ldi(guard.widen(snap), *guard.extended, s.layers, s.shading, shot.frame,
                             str(shot.scene.path), seed=s.seed, ray_scene=guard.ray_scene)
            ldi.extra["guard_band"] = guard.pixels
            reshaded = True
        ctx = dataclasses.replace(ctx, shot=shot.guarded(w, h, ldi.guard_band))
        shadows = shadow_layers_needed(ldi, domain) if effects.shadows else []
        flow = build_flow_model(ldi, domain, ctx, s.pilots, shadow_layers=shadows).model
        plan = make_plan(flow, p=s.p, tile=s.tile, clusters=s.clusters, outputs=s.outputs,
                         max_samples=DEFAULT_MAX_SAMPLES if s.max_samples is None else s.max_samples,
                         raise_p=True, seed=s.seed, shutter=s.shutter, tolerance=s.tolerance)
        seconds = time.perf_counter() - t
        self.shot, self.effects, self.ldi, self.flow, self.plan = shot, effects, ldi, flow, plan
        self.status = Status(total=plan.n_samples, replan_seconds=seconds,
                             message=f"guard band {guard.pixels} px: LDI re-shaded" if reshaded else "")
        self.index = 0
        self.start_replay(on_update)
        return seconds

    def camera_text(self) -> str:
        """``f/2.8, focus 12.3`` of the shot's camera now (overrides applied)."""
        if self.shot is None:
            cam = self.ldi.camera
        else:
            cam = self.shot.camera_at(self.shot.frame)
        fstop = "pinhole" if cam.f_stop <= 0 else f"f/{cam.f_stop:g}"
        return f"{fstop}, focus {cam.focus_distance:.4g}"


def open_session(source: Path, settings, backend: str = "cpu", reference: Path | None = None, log=None,
                 display=None) -> ViewSession:
    """A session on a scene (baked in memory with ``settings``: :class:`tools.bake.BakeSettings`)
    or on a plan layer (its scene opened for refocusing when it can be); ``display``: an
    :class:`tools.view.display.OcioDisplay` for the viewport (None: the previews' sRGB encoding)."""
    from flowschema import usd_io
    from flowschema.images import read_rgba
    from planner.aggregation import output_views
    from planner.plan import DEFAULT_MAX_SAMPLES, make_plan
    from tools.bake import build_flow
    from tools.shot import Shot

    source = Path(source)
    if not source.is_file():
        raise MinwarpError(f"{source}: no such file")
    ref = None
    if reference is not None:
        if not Path(reference).is_file():
            raise MinwarpError(f"--reference {reference}: no such file")
        ref = read_rgba(reference)
    if _is_plan(source):
        ldi, flow, plan, meta = usd_io.read_plan(source)
        settings = dataclasses.replace(settings, res=ldi.frame_size, layers=ldi.layer_count, shading=ldi.shading,
                                       p=plan.p, pilots=flow.n_pilots, outputs=_outputs_text(plan.outputs))
        try:
            shot = Shot.open(meta["scene_path"], ldi.camera.prim_path, ldi.frame)
        except MinwarpError as err:
            shot = None
            if log:
                log(f"minwarp: warning: refocus is off: {err}")
        session = ViewSession(ldi, flow, plan, shot, settings, backend=backend)
    else:
        shot, effects, domain, ldi, flow, _ = build_flow(source, settings, output_views(settings.outputs),
                                                         log=log or (lambda m: None))
        plan = make_plan(flow, p=settings.p, tile=settings.tile, clusters=settings.clusters, outputs=settings.outputs,
                         max_samples=DEFAULT_MAX_SAMPLES if settings.max_samples is None else settings.max_samples,
                         raise_p=settings.raise_p, seed=settings.seed, shutter=settings.shutter,
                         tolerance=settings.tolerance)
        session = ViewSession(ldi, flow, plan, shot, settings, effects=effects, backend=backend)
    if ref is not None and ref.shape[:2] != (session.ldi.frame_size[1], session.ldi.frame_size[0]):
        w, h = session.ldi.frame_size
        raise MinwarpError(f"--reference {reference}: {ref.shape[1]}x{ref.shape[0]}, the shot is {w}x{h}")
    session.reference = ref
    session.display = display
    session.status.total = session.plan.n_samples
    return session


def _is_plan(path: Path) -> bool:
    if path.suffix.lower() not in (".usd", ".usda", ".usdc", ".usdz"):
        return False
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(path))
    return layer is not None and bool(layer.GetPrimAtPath("/MinwarpPlan"))


def _outputs_text(outputs) -> str:
    """``--outputs`` text that plans the same outputs (single, stereo, lightfield:NxM, upsample:K)."""
    items = []
    kinds = [o.kind for o in outputs]
    if "single" in kinds:
        items.append("single")
    if "stereo" in kinds:
        items.append("stereo")
    lf = [o.params for o in outputs if o.kind == "lightfield"]
    if lf:
        items.append(f"lightfield:{int(lf[0]['n'])}x{int(lf[0]['m'])}")
    up = [o for o in outputs if o.kind == "upsample"]
    if up:
        items.append(f"upsample:{len(up)}")
    return ",".join(items) or "single"


def _stereo(images: dict, outputs) -> tuple[np.ndarray, np.ndarray]:
    eyes = {}
    for o in outputs:
        if o.kind == "stereo":
            eyes[str(o.params.get("eye", o.name))] = images[o.name]
    return eyes["left"], eyes["right"]


def _depth_shade(depth: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """Near white to far black on a log scale over the covered depths; empty pixels black."""
    out = np.zeros(depth.shape)
    d = depth[covered & np.isfinite(depth) & (depth > 0)]
    if d.size == 0:
        return out
    lo, hi = np.log(d.min()), np.log(d.max())
    z = np.log(np.where(covered & (depth > 0), depth, 1.0))
    shade = 1.0 - (z - lo) / (hi - lo) if hi > lo else np.ones(depth.shape)
    out[covered] = np.clip(shade[covered], 0.0, 1.0) * 0.9 + 0.1
    return out


def _flow_colours(flow, sample: np.ndarray) -> np.ndarray:
    """(H, W, 3) linear RGB of layer 0's screen motion from the root at ``sample`` (module doc)."""
    from matplotlib.colors import hsv_to_rgb

    root = np.asarray(flow.root[0], np.float64)
    f = flow.evaluate(np.asarray(sample, np.float64))[0] if flow.n_pilots else root  # layer 0, (H, W, 3)
    d = (f - root)[..., :2]
    valid = np.asarray(flow.valid[0], bool) & np.all(np.isfinite(d), axis=-1)
    d = np.where(valid[..., None], d, 0.0)
    angle = (np.arctan2(d[..., 1], d[..., 0]) / (2 * np.pi)) % 1.0
    value = np.clip(np.hypot(d[..., 0], d[..., 1]) / FLOW_FULL, 0.0, 1.0)
    rgb = hsv_to_rgb(np.stack([angle, np.ones_like(angle), value], axis=-1))
    rgb[~valid] = 0.0
    return rgb ** 2.2  # displayed through the sRGB encoding: undo it roughly so hues stay saturated
