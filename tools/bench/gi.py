"""Paper Table 3 with production-like shading: minimal warping against ray tracing, both ``--shading gi``.

The paper's roots took minutes of shading, so shading once wins (Table 3: 1.7-28x). Here the root
LDI is shaded with path-traced diffuse global illumination (:mod:`planner.gi`, ``bounces``
bounces, ``shading_spp`` paths per texel) and the ray tracer shades every sample the same way
(``minwarp reference --shading gi``, one path per sample). Per shot, one process, one device:

- ``minwarp_s``: root shading (GI included) + flow + planning + CPU replay (:mod:`gpu.cpu`);
  its SSIM / PSNR against the ground truth (``reference --shading gi`` at ``ref_spp``, seed 1);
- ray tracing (seed 7) over the spp ladder of :mod:`tools.bench.suite`: *equal quality* = the
  fewest spp whose SSIM reaches minwarp's minus :data:`tools.bench.suite.SSIM_MATCH` (the suite's
  convention), *equal time* = the most spp that fit minwarp's time, and its SSIM;
- ``speedup`` = ray tracing's equal-quality seconds / minwarp's;
- ``crossover_us``: the extra shading cost per shaded point c (microseconds; a costlier shader
  than ours) above which minimal warping wins at equal quality: ray tracing shades ``spp x
  pixels`` points, minimal warping ``texels`` (every LDI layer, guard band included), so
  ``T_mw + texels c = T_rt + spp pixels c`` gives ``c* = (T_mw - T_rt) / (spp pixels -
  texels)``; 0 where minimal warping already wins, None (never) where ray tracing shades fewer
  points than the LDI holds. Beside it ``gi_us_per_sample``: what one GI sample of the reference
  costs here (its seconds over its samples).

The multi-view line: a ``lightfield:5x5`` bake + replay with GI against 25 re-renders (one view
ray traced at the single image's equal-quality spp, times 25), with its mean SSIM over the
corner and centre views against their references.
Times are wall-clock seconds on this machine (2 shared cores: compare the ratios).
"""

from __future__ import annotations

import math
import time

import numpy as np

from tools.quality import ssim_psnr

#: GI settings of the section: the command-line defaults (what a user gets)
BOUNCES = 3
#: light-field views checked against their own reference (corners and centre of 5 x 5)
LIGHTFIELD_CHECK = ((0, 0), (2, 2), (4, 4))


def _quiet(_message) -> None:
    pass


class _NoProgress:
    """The reference's progress interface, silent (the section logs one line per row)."""

    def step(self, done: int) -> None:
        pass

    def close(self) -> None:
        pass


def _minwarp(path, res, gi, outputs="single", log=_quiet):
    """Bake + CPU replay of ``path`` with ``--shading gi``: (shot, effects, ldi, images, seconds)."""
    from gpu.cpu import CpuExecutor
    from gpu.outputs import crop_guard_band
    from planner.plan import make_plan
    from tools.bake import BakeSettings, build_flow

    settings = BakeSettings(res=res, shading="gi", gi=gi, outputs=outputs)
    from planner.aggregation import output_views

    shot, effects, _, ldi, model, seconds = build_flow(path, settings, output_views(outputs), log=_quiet)
    t = time.perf_counter()
    plan = make_plan(model, p=settings.p, tile=settings.tile, outputs=outputs, seed=0, raise_p=True, warn=_quiet)
    seconds["planning"] = time.perf_counter() - t
    executor = CpuExecutor(premultiplied=True)
    executor.replay(ldi, model, plan, progressive=1.0 / plan.n_samples)  # first-call dispatch, untimed
    t = time.perf_counter()
    out = executor.replay(ldi, model, plan)
    seconds["replay"] = time.perf_counter() - t
    seconds.pop("load", None)
    return shot, effects, ldi, plan, crop_guard_band(out, ldi.guard_band), seconds


def run_shot(name: str, path, res: tuple[int, int], ref_spp: int, gi, log=print, max_spp: int | None = None) -> dict:
    """One row of the GI Table 3 (module doc); the ray tracer's ladder stops at ``max_spp``."""
    from tools.bench.suite import SPP_LADDER, SSIM_MATCH
    from tools.reference import render_reference

    w, h = res
    shot, effects, ldi, plan, out, stages = _minwarp(path, res, gi)
    mw_s = sum(stages.values())
    quiet = _NoProgress()
    ref = render_reference(shot, shot.camera, shot.frame, w, h, ref_spp, effects, "gi", seed=1, gi=gi, progress=quiet)
    ssim, psnr = ssim_psnr(out["beauty"], ref.rgba)
    target = ssim - SSIM_MATCH
    tried = []
    for spp in [s for s in SPP_LADDER if max_spp is None or s <= max_spp]:
        rt = render_reference(shot, shot.camera, shot.frame, w, h, spp, effects, "gi", seed=7, gi=gi, progress=quiet)
        tried.append((spp, rt.seconds, *ssim_psnr(rt.rgba, ref.rgba)))
        reached = any(t[2] >= target for t in tried)
        if (reached and rt.seconds > mw_s) or rt.seconds > 20.0 * mw_s:  # equal quality and equal time found
            break
    eq_q = next((t for t in tried if t[2] >= target), tried[-1])
    eq_t = ([t for t in tried if t[1] <= mw_s] or tried[:1])[-1]
    texels = int(np.count_nonzero(np.isfinite(ldi.depth)))
    shaded_rt = eq_q[0] * w * h
    if eq_q[1] >= mw_s:
        crossover = 0.0
    elif shaded_rt > texels:
        crossover = 1e6 * (mw_s - eq_q[1]) / (shaded_rt - texels)
    else:
        crossover = None
    row = {"scene": name, "effects": ",".join(effects.names) or "none", "res": f"{w}x{h}", "n_samples": plan.n_samples,
           "bounces": gi.bounces, "shading_spp": gi.spp, "ref_spp": ref_spp, "minwarp_s": mw_s, "stages": stages,
           "ssim": ssim, "psnr": psnr, "texels": texels,
           "raytrace_spp": eq_q[0], "raytrace_s": eq_q[1], "raytrace_ssim": eq_q[2], "raytrace_psnr": eq_q[3],
           "quality_reached": eq_q[2] >= target, "speedup": eq_q[1] / mw_s,
           "equal_time_spp": eq_t[0], "equal_time_s": eq_t[1], "equal_time_ssim": eq_t[2], "equal_time_psnr": eq_t[3],
           "crossover_us": crossover, "gi_us_per_sample": 1e6 * ref.seconds / ref.rays}
    log(f"bench gi: {name} {w}x{h}: minwarp {mw_s:.2f} s (shading {stages['shading']:.2f}) SSIM {ssim:.3f} "
        f"PSNR {psnr:.1f} | ray tracing {eq_q[0]} spp {eq_q[1]:.2f} s SSIM {eq_q[2]:.3f} "
        f"(equal time: {eq_t[0]} spp, SSIM {eq_t[2]:.3f}) | speed-up {row['speedup']:.2f}x")
    return row


def run_lightfield(name: str, path, res: tuple[int, int], ref_spp: int, gi, single: dict, log=print) -> dict:
    """The multi-view line (module doc): a 5 x 5 light field against 25 re-renders."""
    from tools.reference import render_reference

    w, h = res
    shot, effects, _, plan, out, stages = _minwarp(path, res, gi, outputs="lightfield:5x5")
    mw_s = sum(stages.values())
    spp = single["raytrace_spp"]
    quiet = _NoProgress()
    one = render_reference(shot, shot.camera, shot.frame, w, h, spp, effects, "gi", seed=7, gi=gi, progress=quiet)
    scores = []
    for i, j in LIGHTFIELD_CHECK:
        view = (-1.0 + 2.0 * i / 4.0, -1.0 + 2.0 * j / 4.0)
        ref = render_reference(shot, shot.camera, shot.frame, w, h, ref_spp, effects, "gi", seed=1, gi=gi, view=view,
                               progress=quiet)
        scores.append(ssim_psnr(out[f"view_{i}_{j}"], ref.rgba))
    row = {"scene": name, "res": f"{w}x{h}", "views": 25, "n_samples": plan.n_samples, "minwarp_s": mw_s,
           "single_minwarp_s": single["minwarp_s"], "cost_in_single_images": mw_s / single["minwarp_s"],
           "raytrace_spp": spp, "raytrace_s": 25.0 * one.seconds, "speedup": 25.0 * one.seconds / mw_s,
           "ssim": float(np.mean([s[0] for s in scores])), "psnr": float(np.mean([s[1] for s in scores])),
           "checked_views": [list(v) for v in LIGHTFIELD_CHECK]}
    log(f"bench gi: {name} lightfield 5x5 {w}x{h}: minwarp {mw_s:.2f} s ({row['cost_in_single_images']:.2f} single "
        f"images), SSIM {row['ssim']:.3f} | 25 re-renders at {spp} spp {row['raytrace_s']:.2f} s | "
        f"speed-up {row['speedup']:.2f}x")
    return row


def run(scenes, ref_spp: int, gi=None, lightfield_scene: str | None = "garden", log=print,
        max_spp: int | None = None) -> dict:
    """The section: ``scenes`` = [(name, path, (w, h))]; returns rows, the light-field line and
    the geometric-mean speed-up."""
    from planner.gi import GiSettings

    gi = gi or GiSettings(BOUNCES)
    rows = [run_shot(name, path, res, ref_spp, gi, log, max_spp) for name, path, res in scenes]
    out = {"bounces": gi.bounces, "shading_spp": gi.spp, "ref_spp": ref_spp, "rows": rows,
           "geomean_speedup": float(math.exp(np.mean([math.log(r["speedup"]) for r in rows]))) if rows else None}
    lf = next(((n, p, r) for n, p, r in scenes if n == lightfield_scene), None)
    if lf is not None:
        out["lightfield"] = run_lightfield(*lf, ref_spp, gi, next(r for r in rows if r["scene"] == lightfield_scene), log)
    return out


def markdown(section: dict) -> list[str]:
    """The section's tables for bench.md."""
    lines = [f"## Table 3 with global illumination (`--shading gi`, {section['bounces']} bounces, "
             f"{section['shading_spp']} paths per texel; ground truth {section['ref_spp']} spp)", "",
             "| scene | effects | minwarp s | SSIM | PSNR | ray tracing spp | s | SSIM | speed-up | equal time: spp | SSIM "
             "| crossover µs/point | GI µs/sample |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in section["rows"]:
        cross = "never" if r["crossover_us"] is None else f"{r['crossover_us']:.1f}"
        bound = "" if r["quality_reached"] else ">"
        lines.append(f"| {r['scene']} | {r['effects']} | {r['minwarp_s']:.2f} | {r['ssim']:.3f} | {r['psnr']:.1f} | "
                     f"{r['raytrace_spp']} | {r['raytrace_s']:.2f} | {r['raytrace_ssim']:.3f} | {bound}{r['speedup']:.2f}x | "
                     f"{r['equal_time_spp']} | {r['equal_time_ssim']:.3f} | {cross} | {r['gi_us_per_sample']:.1f} |")
    if section.get("geomean_speedup") is not None:
        lines += ["", f"Geometric-mean speed-up at equal SSIM: {section['geomean_speedup']:.2f}x (target >= 3x)."]
    lf = section.get("lightfield")
    if lf:
        lines += ["", f"Light field 5x5 of {lf['scene']} ({lf['res']}, GI): minwarp {lf['minwarp_s']:.2f} s = "
                  f"{lf['cost_in_single_images']:.2f} single images (target <= 2.5), mean SSIM {lf['ssim']:.3f} over "
                  f"views {lf['checked_views']}; 25 re-renders at {lf['raytrace_spp']} spp {lf['raytrace_s']:.2f} s "
                  f"(extrapolated from one view): {lf['speedup']:.2f}x."]
    return lines + [""]


def main(argv=None) -> int:
    """``python -m tools.bench.gi [--shots a,b] [--res WxH] [--ref-spp N] [--shading-spp N]``: the section alone."""
    import argparse
    import json
    from pathlib import Path

    import examples
    from planner.gi import GiSettings
    from tools.bench.suite import warmup

    p = argparse.ArgumentParser(prog="python -m tools.bench.gi", description=main.__doc__)
    p.add_argument("--shots", default=",".join(sorted(examples.SHOTS)))
    p.add_argument("--res", default="128x128")
    p.add_argument("--ref-spp", type=int, default=256)
    p.add_argument("--shading-spp", type=int, default=GiSettings.spp)
    p.add_argument("--bounces", type=int, default=BOUNCES)
    p.add_argument("--lightfield", default="garden", help="shot of the 5x5 light-field line ('' for none)")
    p.add_argument("--out", type=Path, default=Path("out/bench_gi"))
    args = p.parse_args(argv)
    w, h = (int(v) for v in args.res.split("x"))
    scenes = [(n, examples.SHOTS[n].author(args.out / "scenes" / f"{n}.usda"), (w, h)) for n in args.shots.split(",") if n]
    warmup()
    section = run(scenes, args.ref_spp, GiSettings(args.bounces, args.shading_spp).check(), args.lightfield or None)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_gi.json").write_text(json.dumps(section, indent=2))
    print("\n".join(markdown(section)))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
