"""The benchmark suite (paper §6, Tables 1-3): every method on the same root LDI, samples and device.

Per scene: the root LDI and flow model are built once (:func:`tools.bake.build_flow`) and
planned (:func:`planner.plan.make_plan`); the ground truth is ``minwarp reference`` at
``ref_spp`` (seed 1). Then, each timed as the median of ``repeats`` runs after the numba / GL
warm-up, each image compared with the ground truth (:func:`tools.quality.ssim_psnr`):

- ``minwarp``: the CPU executor (:mod:`gpu.cpu`, the backend ``auto`` picks without a hardware
  GPU); time = shading + flow + planning + replay;
- ``point``, ``grid``, ``quadtree`` (:mod:`gpu.competitors`): the same LDI, flow model and
  samples, warped forward from the root; time = shading + flow + replay;
- ``direct``: inverse search from the root per sample (star tree, radius = the farthest motion);
  replayed on the first ``direct_samples`` samples only (its cost grows with the radius
  squared) and its replay time extrapolated to n_s: the row says so (``extrapolated_from``);
- ``optimum``: the forward flow used as the lookup (the cost floor of any warp);
- ``accum``: the accumulation buffer, the scene rasterised with moderngl per sample (GL on this
  device: llvmpipe without a GPU); plans over ``accum_samples`` samples are extrapolated from a
  prefix like ``direct``;
- ``minwarp`` and ``point`` once more with ``runtime: gl``: the GL runtime (llvmpipe without a
  GPU) replaying the plan with the occlusion-aware search and with its ``splat`` mode, which
  replaces the warp pass by a forward z-splat and keeps every other pass: the warp alone
  compared in one runtime (factors against the GL minwarp);
- ``raytrace``: distribution ray tracing (``minwarp reference``, seed 7) at *equal quality*
  (the fewest spp of 1, 2, 4, ... whose SSIM reaches minwarp's) and at *equal time* (the most
  spp that fit minwarp's time), paper Table 3.

*Comparable quality* (Table 1): each method's row is its cheapest run whose SSIM is within
:data:`SSIM_MATCH` of minwarp's: the warps and ``accum`` replay prefixes of the plan (1, 1/2,
1/4, ... of its samples, in the farthest-first order that gives a valid image), ray tracing
climbs its spp ladder. A method that misses minwarp's quality even with every sample keeps its
whole-plan row with ``quality_reached`` false. ``factor`` = the method's time over minwarp's on
the same scene. Times are seconds of wall clock on this machine, ms per sample for the
per-sample table.
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tools.quality import ssim_psnr

METHODS = ("minwarp", "point", "grid", "quadtree", "direct", "optimum", "accum", "raytrace")
#: raytrace spp ladder for the equal-quality / equal-time search
SPP_LADDER = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128)
#: "comparable SSIM": a method's equal-quality row is its cheapest run within this of minwarp's
SSIM_MATCH = 0.01


@dataclass
class BenchScene:
    """A scene of the suite: an example shot (``example``) or a USD file (``path``)."""

    name: str
    res: tuple[int, int]
    example: str | None = None
    path: str | None = None
    fstop: float | None = None
    focus_distance: float | None = None


@dataclass
class BenchConfig:
    scenes: list[BenchScene]
    ref_spp: int = 64
    repeats: int = 3
    direct_samples: int = 12
    accum_samples: int = 600
    p: float = 1.0
    pilots: int = 12
    tile: int = 16
    sweep_scene: str | None = None
    out: Path = Path("out/bench")
    quick: bool = True


def quick_config(out: Path) -> BenchConfig:
    """The example shots at 64 x 64, reference 64 spp: a few minutes on 2 cores."""
    import examples

    return BenchConfig([BenchScene(n, (64, 64), example=n) for n in sorted(examples.SHOTS)], ref_spp=64,
                       repeats=3, sweep_scene="bouncing_cubes", out=out, quick=True)


def full_config(out: Path, assets: Path | None = None) -> BenchConfig:
    """The example shots at 128 x 128 plus animated scenes of ``../shared/assets``, 256 spp."""
    import examples

    scenes = [BenchScene(n, (128, 128), example=n) for n in sorted(examples.SHOTS)]
    root = assets or Path(__file__).resolve().parents[2].parent / "shared" / "assets"
    for name, rel in (("BoxAnimated", "usd/usd-wg-assets/test_assets/USDZ/BoxAnimated/BoxAnimated.usdz"),
                      ("cameraMoving", "usd/OpenUSD/pxr/usdImaging/usdImagingGL/testenv/"
                                       "testUsdImagingGLAnimatedCamera/cameraMoving.usda")):
        if (root / rel).exists():
            scenes.append(BenchScene(name, (128, 128), path=str(root / rel)))
    return BenchConfig(scenes, ref_spp=256, repeats=3, direct_samples=16, accum_samples=2000,
                       sweep_scene="bouncing_cubes", out=out, quick=False)


def device_info() -> dict:
    """What ran the numbers: CPU, numba threads, and the GL renderer (llvmpipe or a GPU)."""
    import numba

    info = {"cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
            "numba_threads": numba.get_num_threads(), "python": platform.python_version()}
    try:
        from gpu.context import create_context, is_software

        ctx = create_context()
        info["gl_renderer"] = ctx.info.get("GL_RENDERER", "?")
        info["gl_software"] = bool(is_software(ctx))
        ctx.release()
    except Exception as err:  # no EGL: the GL rows are left out, and the report says why
        info["gl_renderer"] = f"none ({err})"
        info["gl_software"] = None
    return info


def timed(fn, repeats: int):
    """(median seconds, last result, stats of the last run) of ``fn(stats)`` run ``repeats`` times."""
    times, result, stats = [], None, {}
    for _ in range(max(1, repeats)):
        stats = {}
        t = time.perf_counter()
        result = fn(stats)
        times.append(time.perf_counter() - t)
    return statistics.median(times), result, stats


def prefix_plan(plan, n: int):
    """The first n samples of ``plan`` in traversal order (a valid partial traversal: pre-order),
    with their aggregation rows; tiling and stack arrays sliced alike."""
    indptr, idx, val = plan.aggregation
    end = int(indptr[n])
    return dataclasses.replace(
        plan, samples=plan.samples[:n], parent=plan.parent[:n], stack_pops=plan.stack_pops[:n],
        stack_pushes=plan.stack_pushes[:n], cluster_updates=plan.cluster_updates[:n],
        aggregation=(indptr[: n + 1], idx[:end], val[:end]),
    )


@dataclass
class SceneRun:
    """Everything measured on one scene."""

    name: str
    effects: str
    res: tuple[int, int]
    n_samples: int
    stages: dict = field(default_factory=dict)  # seconds: load, shading, flow, planning, tiling, ...
    rows: list = field(default_factory=list)  # Table 1 rows
    per_sample: dict = field(default_factory=dict)  # method -> ms per sample by pass
    notes: list = field(default_factory=list)
    context: dict = field(default_factory=dict)  # shot, effects, ldi, model, plan, reference


def _scene_path(scene: BenchScene, out: Path) -> Path:
    if scene.example is not None:
        import examples

        return examples.SHOTS[scene.example].author(out / "scenes" / f"{scene.name}.usda")
    return Path(scene.path)


def run_scene(scene: BenchScene, cfg: BenchConfig, log=print, gl_ctx=None) -> SceneRun:
    from gpu.competitors.direct import DirectSearch
    from gpu.competitors.grid import GridWarp
    from gpu.competitors.optimum import OptimumPass
    from gpu.competitors.quadtree import QuadtreeWarp
    from gpu.competitors.splat import PointSplat
    from gpu.cpu import CpuExecutor
    from gpu.outputs import crop_guard_band
    from planner.plan import make_plan
    from tools.bake import BakeSettings, build_flow
    from tools.reference import render_reference

    path = _scene_path(scene, cfg.out)
    settings = BakeSettings(res=scene.res, pilots=cfg.pilots, fstop=scene.fstop, focus_distance=scene.focus_distance,
                            p=cfg.p, tile=cfg.tile)
    shot, effects, domain, ldi, model, seconds = build_flow(path, settings, log=lambda m: None)
    t = time.perf_counter()
    plan = make_plan(model, p=cfg.p, tile=cfg.tile, seed=0, raise_p=True, warn=lambda m: None)
    seconds["planning"] = time.perf_counter() - t
    seconds["tiling"] = float(plan.planning_seconds.get("tiling", 0.0))
    w, h = scene.res
    run = SceneRun(scene.name, ",".join(effects.names) or "none", scene.res, plan.n_samples, stages=dict(seconds))
    log(f"bench: {scene.name} {w}x{h}: effects {run.effects}, n_s {plan.n_samples}, "
        f"shading {seconds['shading']:.2f} s, flow {seconds['flow']:.2f} s, planning {seconds['planning']:.2f} s")
    ref = render_reference(shot, shot.camera, shot.frame, w, h, cfg.ref_spp, effects, "lit", seed=1).rgba
    run.context = dict(shot=shot, effects=effects, ldi=ldi, model=model, plan=plan, reference=ref, path=path)
    shared = seconds["shading"] + seconds["flow"]

    def row(method, time_s, img, **extra):
        ssim, psnr = ssim_psnr(img, ref)
        r = {"scene": scene.name, "effect": run.effects, "method": method, "time_s": time_s, "factor": None,
             "ssim": ssim, "psnr": psnr, "n_samples": plan.n_samples, **extra}
        run.rows.append(r)
        log(f"bench: {scene.name}: {method:9s} {time_s:8.2f} s  SSIM {ssim:.3f}  PSNR {psnr:5.1f}"
            + (f"  ({', '.join(f'{k} {v}' for k, v in extra.items())})" if extra else ""))
        return r

    warps = [("minwarp", CpuExecutor(premultiplied=True)), ("point", PointSplat(premultiplied=True)),
             ("grid", GridWarp(premultiplied=True)), ("quadtree", QuadtreeWarp(premultiplied=True)),
             ("optimum", OptimumPass(premultiplied=True))]
    target = None
    for method, executor in warps:
        executor.replay(ldi, model, plan, progressive=1.0 / plan.n_samples)  # first-call dispatch, untimed

        def run_at(frac, e=executor):
            sec, out, st = timed(lambda s: e.replay(ldi, model, plan, progressive=frac, stats=s), cfg.repeats)
            return sec, crop_guard_band(out, ldi.guard_band)["beauty"], st  # the frame (planner.guard)

        if method == "minwarp":
            sec, img, st = run_at(1.0)
            r = row(method, shared + seconds["planning"] + sec, img, replay_s=sec, samples_used=plan.n_samples)
            target = r["ssim"] - SSIM_MATCH
        else:
            sec, img, st, frac, reached = _equal_quality(run_at, target, plan.n_samples, ref)
            row(method, shared + sec, img, replay_s=sec, samples_used=st["steps"], quality_reached=reached)
        run.per_sample[method] = {k[: -len("_ms_per_sample")]: v for k, v in st.items() if k.endswith("_ms_per_sample")}
        run.per_sample[method]["total"] = 1e3 * sec / st["steps"]
        if method == "minwarp":
            run.per_sample[method]["tiles_skipped"] = 1.0 - st.get("tile_searched_fraction", 1.0)
            run.per_sample[method]["tree_depth"] = plan.tree_depth
            run.per_sample[method]["flow_layers"] = st.get("flow_layers", 0)

    n_direct = min(plan.n_samples, cfg.direct_samples)
    sec, out, st = timed(lambda s: DirectSearch(premultiplied=True).replay(
        ldi, model, plan, progressive=n_direct / plan.n_samples, stats=s), 1)
    row("direct", shared + sec * plan.n_samples / st["steps"], crop_guard_band(out, ldi.guard_band)["beauty"],
        extrapolated_from=st["steps"],
        search_radius_px=round(st["search_radius_px"], 2))
    run.per_sample["direct"] = {"total": 1e3 * sec / st["steps"],
                                "search": st.get("search_ms_per_sample", float("nan"))}

    if gl_ctx is not None and "wavelength" in domain.names:
        run.notes.append("accum left out: the accumulation buffer has no wavelength dimension")
    elif gl_ctx is not None:
        from tools.accum import AccumRenderer

        acc = AccumRenderer(ctx=gl_ctx, premultiplied=True)
        acc.render(shot, effects, prefix_plan(plan, min(2, plan.n_samples)), 16, 16, "lit")  # compile, untimed

        def accum_at(frac):
            n = max(1, int(math.ceil(frac * plan.n_samples - 1e-9)))
            used = min(n, cfg.accum_samples)
            reps = cfg.repeats if used * 0.03 < 5.0 else 1
            sec, out, st = timed(lambda s: acc.render(shot, effects, prefix_plan(plan, used), w, h, "lit", stats=s), reps)
            st["steps"], st["extrapolated_from"] = n, used
            return sec * n / used, out["beauty"], st

        sec, img, st, frac, reached = _equal_quality(accum_at, target, plan.n_samples, ref)
        extra = {"extrapolated_from": st["extrapolated_from"]} if st["extrapolated_from"] < st["steps"] else {}
        row("accum", sec, img, samples_used=st["steps"], quality_reached=reached, **extra)
        run.per_sample["accum"] = {"total": 1e3 * sec / st["steps"]}
    else:
        run.notes.append("accum left out: no GL context")

    minwarp = run.rows[0]
    _raytrace_rows(run, shot, effects, w, h, minwarp, row, render_reference)
    if gl_ctx is not None:
        _gl_rows(run, cfg, ldi, model, plan, shared + seconds["planning"], shared, row, gl_ctx)
    gl_minwarp = next((r for r in run.rows if r["method"] == "minwarp" and r.get("runtime") == "gl"), None)
    for r in run.rows:
        base = gl_minwarp if r.get("runtime") == "gl" else minwarp
        r["factor"] = r["time_s"] / base["time_s"]
    return run


def _gl_rows(run, cfg, ldi, model, plan, minwarp_fixed, shared, row, gl_ctx):
    """minwarp and point splatting in the same GL runtime (:class:`gpu.runtime.GlExecutor`, search
    ``occlusion`` and ``splat``): the same request, shading and aggregation passes, only the warp
    pass differs; rows with ``runtime: gl``, factors against the GL minwarp."""
    from gpu.outputs import crop_guard_band
    from gpu.runtime import GlExecutor

    for method, search in (("minwarp", "occlusion"), ("point", "splat")):
        e = GlExecutor(ctx=gl_ctx, search=search, premultiplied=True)
        try:
            e.replay(ldi, model, plan, progressive=1.0 / plan.n_samples)  # shader compile, untimed
            t = time.perf_counter()
            e.replay(ldi, model, plan, progressive=min(1.0, 4.0 / plan.n_samples))
            reps = cfg.repeats if (time.perf_counter() - t) * plan.n_samples / 4.0 < 5.0 else 1
            sec, out, st = timed(lambda s: e.replay(ldi, model, plan, stats=s), reps)
        finally:
            e.release()
        row(method, (minwarp_fixed if method == "minwarp" else shared) + sec,
            crop_guard_band(out, ldi.guard_band)["beauty"], runtime="gl",
            replay_s=sec, samples_used=plan.n_samples)
        run.per_sample[f"{method}_gl"] = {k[: -len("_ms_per_sample")]: v for k, v in st.items()
                                          if k.endswith("_ms_per_sample")}
        run.per_sample[f"{method}_gl"]["total"] = 1e3 * sec / plan.n_samples


def _equal_quality(run_at, target: float, n_samples: int, ref):
    """The cheapest prefix of the plan (fractions 1, 1/2, 1/4, ... of its samples, farthest-first
    order) whose SSIM stays >= ``target``: (seconds, image, stats, fraction, reached). When even
    the whole plan misses the target, the whole plan's result with reached = False."""
    sec, img, st = run_at(1.0)
    best = (sec, img, st, 1.0)
    if ssim_psnr(img, ref)[0] < target:
        return (*best, False)
    frac = 0.5
    while frac * n_samples >= 1.0:
        got = run_at(frac)
        if ssim_psnr(got[1], ref)[0] < target:
            break
        best = (*got, frac)
        frac /= 2.0
    return (*best, True)


def _raytrace_rows(run, shot, effects, w, h, minwarp, row, render_reference):
    """Table 3: ray tracing at equal quality and at equal time to minwarp."""
    tried = []
    target = minwarp["ssim"] - SSIM_MATCH
    for spp in SPP_LADDER:
        res = render_reference(shot, shot.camera, shot.frame, w, h, spp, effects, "lit", seed=7)
        ssim, _ = ssim_psnr(res.rgba, run.context["reference"])
        tried.append((spp, res.seconds, ssim, res.rgba))
        if ssim >= target or res.seconds > 20.0 * minwarp["time_s"]:
            break
    eq_q = next((t for t in tried if t[2] >= target), None)
    if eq_q is None:
        run.notes.append(f"raytrace: {tried[-1][0]} spp reach SSIM {tried[-1][2]:.3f} < minwarp's "
                         f"{minwarp['ssim']:.3f} - {SSIM_MATCH}; the ladder stopped at 20x minwarp's time")
        eq_q = tried[-1]
    row("raytrace", eq_q[1], eq_q[3], variant="equal_quality", spp=eq_q[0], quality_reached=eq_q[2] >= target)
    fits = [t for t in tried if t[1] <= minwarp["time_s"]] or tried[:1]
    eq_t = fits[-1]
    row("raytrace", eq_t[1], eq_t[3], variant="equal_time", spp=eq_t[0])


def warmup(log=print):
    """Compile every numba kernel before anything is timed."""
    from gpu.competitors.warmup import warmup_forward as warm_forward
    from gpu.cpu import warmup as warm_cpu

    t = time.perf_counter()
    warm_cpu()
    warm_forward()
    log(f"bench: numba warm-up {time.perf_counter() - t:.1f} s (not in any timing)")


def gl_context_or_none(log=print):
    try:
        from gpu.context import create_context

        return create_context()
    except Exception as err:
        log(f"bench: no GL context ({err}); accum rows are left out")
        return None


def summary(runs: list[SceneRun]) -> dict:
    """Geometric-mean factors of each method over the scenes (equal-quality rows; the GL rows
    under ``<method> (gl)``)."""
    out = {}
    for runtime, suffix in ((None, ""), ("gl", " (gl)")):
        for m in METHODS:
            f = [r["factor"] for run in runs for r in run.rows if r["method"] == m and r.get("runtime") == runtime
                 and r.get("variant", "equal_quality") == "equal_quality"]
            if f:
                out[m + suffix] = float(math.exp(np.mean(np.log(f))))
    return out
