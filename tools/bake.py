"""Bake and replay: the main job (DESIGN.md pipeline), as library calls the commands share.

``bake`` goes from a USD shot to a plan file (root LDI → flow model → plan, written beside the
untouched scene); ``replay`` executes a plan file with the GL runtime or the CPU executor and
writes the outputs. Both return the seconds of each stage, for the progress lines and the
benchmark.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from usd_plugin.errors import MinwarpError

BACKENDS = ("auto", "gl", "cpu")

#: CPU executor (numba, :mod:`gpu.warp`) replay cost model, per sample:
#: ``CPU_MS_PER_STEP + searched x (CPU_NS_PER_SEARCHED_PIXEL + (2r + 1) CPU_NS_PER_SEARCH_RADIUS)``
#: with ``searched`` the flow-layer pixels of the tiles that update at the step
#: (:func:`planner.plan.replay_work`; tiles that do not update cost nothing since the tile pass)
#: and r = ceil(p) the search radius (the occlusion-aware search scatters each parent entry to
#: the pixels it can reach: linear in r). Source: the five `make demo` replays on this machine kind
#: (2 cores, three other jobs running, December 2026): 2.7-16.3 ms per step against 19 k-142 k
#: searched pixels at r = 1 fit 0.6 ms + 111 ns per searched pixel within 20 %; the growth with r
#: from garden 512² (search 23 / 26 / 30 ms per step at p = 1 / 2 / 4, one thread).
CPU_MS_PER_STEP = 0.6
CPU_NS_PER_SEARCHED_PIXEL = 100.0
CPU_NS_PER_SEARCH_RADIUS = 4.0
#: GL runtime on a hardware GPU, nanoseconds per image pixel and sample: the paper's ~0.5 ms per
#: 1-megapixel sample (DESIGN.md "Performance model"); not measured here (no GPU on this machine)
GL_NS_PER_PIXEL_SAMPLE = 0.5
#: a replay predicted to take longer than this (seconds) is announced before it starts, with
#: what would make it cheaper
SLOW_REPLAY_SECONDS = 60.0


@dataclass
class BakeSettings:
    """What ``minwarp bake`` takes besides the scene (see the command's help for units)."""

    camera: str | None = None
    frame: float | None = None
    res: tuple[int, int] = (256, 256)
    effects: str = "auto"
    outputs: str = "single"
    p: float = 1.0
    pilots: int = 12
    layers: int = 4  # upper bound; the layers kept are chosen per shot (planner.layers)
    fstop: float | None = None
    focus_distance: float | None = None
    shading: str = "lit"
    seed: int = 0
    tile: int = 16
    clusters: int = 20
    shutter: str = "box"
    max_samples: int | None = None
    raise_p: bool = False
    baseline: float | None = None
    precision: str = "half"
    gi: object = None  # planner.gi.GiSettings of --shading gi (None: its defaults)
    tolerance: float = 0.0
    ldi_spp: int = 1  # sub-pixel rays per LDI pixel (planner.ldi_aa); the CLI's default is tools.cli.DEFAULT_LDI_SPP
    root: str | None = None  # --root BEAUTY.exr: the front layer's colour from another renderer (planner.external_root)
    photons: int = 1 << 20  # photons per light of the root caustic (planner.caustics.DEFAULT_PHOTONS)
    extra: dict = field(default_factory=dict)


def build_flow(scene_path, settings: BakeSettings, views: str = "none", log=print):
    """Scene → (shot, effects, domain, LDI, flow model, seconds per stage: load, shading, flow)."""
    from planner.domain import build_domain
    from planner.effects import resolve_effects
    from planner.external_root import RootReport, effects_for_root, place_root, read_root
    from planner.flow.compose import FlowContext
    from planner.flow.shadow import shadow_layers_needed
    from planner.flowmodel import build_flow_model, check_pilots
    from planner.guard import choose_guard_band
    from planner.layers import choose_layers, keep_layers
    from planner.ldi import render_ldi
    from tools.shot import Shot

    s = settings
    check_pilots(s.pilots)
    if s.baseline is not None and not (np.isfinite(s.baseline) and s.baseline > 0.0):
        raise MinwarpError(f"--baseline {s.baseline}: must be a finite number > 0 scene units")
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    beauty = read_root(s.root) if s.root else None  # a bad file fails before the stage is loaded
    if beauty is not None and s.ldi_spp != 1:
        raise MinwarpError(f"--root {s.root}: needs --ldi-spp 1 (the beauty has one colour per pixel)")
    shot = Shot.open(scene_path, s.camera, s.frame, s.fstop, s.focus_distance)
    for w in shot.scene.warnings:
        log(f"minwarp: warning: {w}")
    effects = resolve_effects(shot, shot.camera, shot.frame, s.effects, s.shading)
    if beauty is not None and (effects.shadows or effects.caustics):
        before = len(effects.skipped)
        effects = effects_for_root(effects, s.effects)
        for name, reason in effects.skipped[before:]:
            log(f"minwarp: {name} off: {reason}")
    domain = build_domain(effects, views)
    for name, reason in domain.skipped:
        log(f"minwarp: {name} skipped: {reason}")
    snap = shot.snapshot(effects.root_time)
    seconds["load"], t = time.perf_counter() - t, time.perf_counter()
    width, height = s.res
    baseline = s.baseline if s.baseline is not None else default_baseline(snap.camera)
    ctx = FlowContext(shot, effects.shutter, baseline=(baseline, baseline), aberration=effects.aberration)
    guard = choose_guard_band(ctx, domain, snap, width, height, s.layers, shot.frame)  # planner.guard
    log(guard.message())
    seconds["guard"], t = time.perf_counter() - t, time.perf_counter()
    ctx = dataclasses.replace(ctx, shot=shot.guarded(width, height, guard.pixels))
    root_snap = guard.widen(snap)
    placed = None if beauty is None else place_root(beauty, root_snap.camera, width, height, guard.pixels)
    ldi = render_ldi(root_snap, *guard.extended, s.layers, s.shading, shot.frame, str(scene_path),
                     seed=s.seed, ray_scene=guard.ray_scene, log=log, gi=s.gi, spp=s.ldi_spp, root=placed)
    ldi.extra["guard_band"] = guard.pixels
    if placed is not None:
        log(RootReport(**ldi.extra["root"]).message())
    if effects.caustics:  # caustic lights in the LDI, their flow layers beside the shadows' (§4.2.3)
        from planner.caustic_layers import add_caustic_lights, caustic_layers_needed

        ldi = add_caustic_lights(ldi, root_snap, s.photons, s.seed, guard.ray_scene)
    seconds["shading"], t = time.perf_counter() - t, time.perf_counter()
    shadows = shadow_layers_needed(ldi, domain) if effects.shadows else []
    shadows += caustic_layers_needed(ldi, domain) if effects.caustics else []
    model = build_flow_model(ldi, domain, ctx, s.pilots, shadow_layers=shadows, log=log, precision=s.precision).model
    choice = choose_layers(ldi, model, s.layers)  # --layers is an upper bound (planner.layers)
    log(choice.message())
    ldi, model = keep_layers(ldi, model, choice)
    seconds["flow"] = time.perf_counter() - t
    return shot, effects, domain, ldi, model, seconds


def bake(scene_path, out_path, settings: BakeSettings, log=print) -> dict[str, float]:
    """Scene → plan file at ``out_path``; returns seconds per stage (load, shading, flow, planning, write)."""
    from flowschema import usd_io
    from planner.aggregation import output_views
    from planner.plan import DEFAULT_MAX_SAMPLES, check_plan_settings, make_plan

    s = settings
    max_samples = check_plan_settings(s.p, s.tile, s.clusters,
                                      DEFAULT_MAX_SAMPLES if s.max_samples is None else s.max_samples)
    _, _, domain, ldi, model, seconds = build_flow(scene_path, s, output_views(s.outputs), log)
    t = time.perf_counter()
    plan = make_plan(
        model, p=s.p, tile=s.tile, clusters=s.clusters, outputs=s.outputs,
        max_samples=max_samples,
        raise_p=s.raise_p, seed=s.seed, shutter=s.shutter, warn=lambda m: log(f"minwarp: warning: {m}"),
        tolerance=s.tolerance,
    )
    seconds["planning"], t = time.perf_counter() - t, time.perf_counter()
    usd_io.write_plan(out_path, ldi, model, plan, scene_path, precision=s.precision)
    seconds["write"] = time.perf_counter() - t
    log(
        f"bake: {Path(out_path)}: domain [{', '.join(domain.names) or 'none'}], n_s {plan.n_samples}, "
        f"{len(model.layer_sources)} flow layers, {100 * plan.skipped_tile_fraction:.0f} % tiles skipped | "
        + ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items())
    )
    return seconds


def predict_replay_seconds(plan, n_flow_layers: int, height: int, width: int, executor: str = "cpu",
                           progressive: float = 1.0) -> float:
    """Predicted seconds of replaying ``plan`` (the first ``progressive`` fraction of its samples)
    on ``executor`` ('cpu' or 'gl'), from :func:`planner.plan.replay_work` and the cost model of
    :data:`CPU_MS_PER_STEP` (CPU) or :data:`GL_NS_PER_PIXEL_SAMPLE` (GL). Numba compilation and
    the output write are not included."""
    from gpu.executor import n_progressive_steps, search_radius
    from planner.plan import replay_work

    steps = n_progressive_steps(plan.n_samples, progressive)
    _, searched = replay_work(plan, n_flow_layers, height, width, steps)
    if executor == "gl":
        return 1e-9 * steps * height * width * GL_NS_PER_PIXEL_SAMPLE
    r = search_radius(plan.p)
    per_searched = CPU_NS_PER_SEARCHED_PIXEL + (2 * r + 1) * CPU_NS_PER_SEARCH_RADIUS
    return 1e-3 * steps * CPU_MS_PER_STEP + 1e-9 * searched * per_searched


def slow_replay_warning(predicted: float, plan, executor: str, res: tuple[int, int]) -> str | None:
    """The one-line warning for a replay predicted to exceed :data:`SLOW_REPLAY_SECONDS`, with what
    would make it cheaper; None when it is not."""
    from planner.progress import duration

    if predicted <= SLOW_REPLAY_SECONDS:
        return None
    dims = ", ".join(plan.domain.names) or "none"
    return (f"minwarp: warning: the replay is predicted to take about {duration(predicted)} on {executor} "
            f"({plan.n_samples} samples at --p {plan.p:.3g}, {res[0]}x{res[1]}, domain [{dims}]); cheaper: "
            f"a larger --p, fewer effects (--effects), a lower --res, a smaller --max-samples (with --raise-p), "
            f"or --progressive")


def make_executor(backend: str, on_step=None, tolerance: float | None = None):
    """An executor for ``backend`` ('auto': GL on a hardware GPU, else the CPU executor).
    ``on_step(done)``: called after each replayed step with the steps done (progress; it costs
    the replay nothing, unlike ``on_sample``, whose full-frame states need the whole flow)."""
    if backend not in BACKENDS:
        raise MinwarpError(f"--backend {backend!r}: expected one of {', '.join(BACKENDS)}")
    if backend in ("gl", "auto"):
        from gpu.context import create_context, is_software

        try:
            ctx = create_context()
        except MinwarpError:
            if backend == "gl":
                raise
            ctx = None
        if ctx is not None and (backend == "gl" or not is_software(ctx)):
            from gpu.runtime import GlExecutor

            return GlExecutor(ctx, premultiplied=True, tolerance=tolerance, on_step=on_step)
        if ctx is not None:
            ctx.release()
    from gpu.cpu import CpuExecutor

    return CpuExecutor(premultiplied=True, on_step=on_step, tolerance=tolerance)


def replay(plan_path, out_path, backend: str = "auto", progressive: float = 1.0, log=print, frame=None,
           post=None, metadata: dict | None = None, tolerance: float | None = None):
    """Plan file → output images at ``out_path``; returns (seconds per stage, stats, files).

    Files are numbered by the plan's shot frame (:mod:`gpu.outputs`); ``frame``: the frame the
    caller expects the plan to hold (``replay --frames``), an error when it holds another.
    ``post(images) -> images``: applied to the frame's images before they are written (``minwarp
    photo`` fills holes); ``metadata``: more header items (read after ``post`` ran).
    ``tolerance``: the stop rule's target on a plan with nested levels (None: the plan's)."""
    from flowschema import usd_io
    from gpu.executor import n_progressive_steps
    from gpu.outputs import camera_matrices, crop_guard_band, write_outputs
    from planner.progress import Progress

    if not 0.0 < progressive <= 1.0:
        raise MinwarpError(f"--progressive {progressive}: must be in (0, 1]")
    seconds: dict[str, float] = {}
    t = time.perf_counter()
    ldi, flow, plan, meta = usd_io.read_plan(plan_path, ldi_fields="replay")  # no channel the executors never read
    if frame is not None and float(frame) != float(ldi.frame):
        raise MinwarpError(f"{plan_path}: holds frame {ldi.frame:g}, not frame {float(frame):g}")
    seconds["read"], t = time.perf_counter() - t, time.perf_counter()
    steps = n_progressive_steps(plan.n_samples, progressive)
    progress = Progress("replay", steps, log, unit="samples")
    if tolerance is not None:
        from planner.plan import check_tolerance

        tolerance = check_tolerance(tolerance)
    executor = make_executor(backend, on_step=progress.update, tolerance=tolerance)
    predicted = predict_replay_seconds(plan, flow.n_layers, ldi.height, ldi.width, executor.name, progressive)
    warning = slow_replay_warning(predicted, plan, executor.name, (ldi.width, ldi.height))
    if warning:
        log(warning)
    if executor.name == "cpu":  # numba compiles on the first call: timed apart from the replay
        from gpu.cpu import warmup

        warmup()
        seconds["compile"], t = time.perf_counter() - t, time.perf_counter()
    stats: dict = {}
    progress.start = time.monotonic()
    try:
        images = executor.replay(ldi, flow, plan, progressive=progressive, stats=stats)
    finally:
        release = getattr(executor, "release", None)
        if release:
            release()
    progress.close()
    seconds["replay"], t = time.perf_counter() - t, time.perf_counter()
    images = crop_guard_band(images, ldi.guard_band)  # the frame inside the LDI's guard band (planner.guard)
    if post is not None:
        images = post(images)
    shot_frame = int(ldi.frame) if float(ldi.frame).is_integer() else None
    width, height = ldi.frame_size
    camera = camera_matrices(ldi.camera, width, height, ldi.guard_band)
    files = write_outputs(out_path, images, plan.outputs, premultiplied=True, shot_frame=shot_frame, camera=camera,
                          metadata={
        "minwarp:plan": str(plan_path), "minwarp:backend": executor.name, "minwarp:samples": plan.n_samples,
        "minwarp:progressive": progressive, "minwarp:guard_band": ldi.guard_band, "minwarp:frame": ldi.frame,
        **_estimate_metadata(stats), **(metadata or {}),
    })
    seconds["write"] = time.perf_counter() - t
    per = 1000.0 * seconds["replay"] / max(1, stats.get("steps", plan.n_samples))
    log(
        f"replay: {executor.name}, {stats.get('steps', plan.n_samples)} samples, {per:.1f} ms/sample, "
        f"{100 * (1 - stats.get('tile_searched_fraction', 1.0)):.0f} % tile updates skipped"
        + (f", estimated error {stats['estimated_error']:.4g} (tolerance {stats['tolerance']:g}, "
           f"{stats['samples_warped']:.1f} samples warped, {100 * stats['converged_fraction']:.0f} % tiles converged)"
           if np.isfinite(stats.get("estimated_error", float("nan"))) else "")
        + " | "
        + ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items())
        + " | wrote " + ", ".join(str(f) for f in files)
    )
    return seconds, stats, files


def _estimate_metadata(stats: dict) -> dict:
    """EXR header values of the stop rule (issue 12): the tolerance, the estimated error (mean
    relative error, :func:`gpu.executor.relative_error`; 'n/a' for a plan without levels), the
    samples warped (full-frame equivalents: tiles searched / tiles) and the steps replayed."""
    est = stats.get("estimated_error")
    return {"minwarp:tolerance": float(stats.get("tolerance", 0.0)),
            "minwarp:estimatedError": f"{est:.6g}" if est is not None and np.isfinite(est) else "n/a",
            "minwarp:samplesWarped": f"{stats.get('samples_warped', 0.0):.6g}",
            "minwarp:stepsReplayed": int(stats.get("steps", 0))}


def default_baseline(camera) -> float:
    """Stereo / light-field baseline in scene units: 1/30 of the focus distance (the stereographers'
    1/30 rule), or of 100 scene units when the camera has no focus distance."""
    return (camera.focus_distance if camera.focus_distance > 0.0 else 100.0) / 30.0
