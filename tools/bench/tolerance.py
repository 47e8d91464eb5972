"""The ``tolerance`` section of ``minwarp bench`` (issue 12): error-targeted planning measured.

Per shot (the example shots, lit, at ``res``; alone: ``python -m tools.bench.tolerance``):

- the fixed plan (``--tolerance 0``, p = 1) and the plan of nested levels (p = 1 the finest), each
  replayed by the CPU executor at every tolerance of :data:`TOLERANCES` (0 replays every level);
- per row: samples warped (full-frame equivalents: tiles searched / tiles, the root left out),
  steps replayed, replay seconds (one run, after the numba warm-up; wall clock on a shared
  machine: compare within a table), the executor's estimated error, the measured error against
  ``minwarp reference`` (``ref_spp`` spp, seed 1) and against the level plan replayed to its
  finest level (the error the estimate estimates: what stopping early costs), both as
  :func:`gpu.executor.relative_error` (mean over pixels of ``mean_c |I_c - R_c| / (mean_c R_c +
  0.02)``, premultiplied scene-linear RGB), and SSIM / PSNR against the reference.

``summary``: at the default tolerance (:data:`flowschema.plan.DEFAULT_TOLERANCE`), the geometric
mean over shots of fixed-plan samples warped / tolerance samples warped, the largest SSIM drop
against the fixed plan, and the ratio estimate / measured per shot (the targets: >= 3x, <= 0.01,
within 2x).

Measured (December 2026, 2 cores shared, 128², 32 spp reference): at T = 0.02 samples warped
fixed / levels: space station 59.4 / 25.4, vehicle 344 / 53.1, garden 48.6 / 37.5, dancing
dummies 2.9 / 3.8, bouncing cubes 806 / 251 (geometric mean 2.2x); SSIM drop at most 0.006
(garden). The estimate is of the sampling error only: 0.33-0.8x the error of stopping early
(``error_vs_finest``), 5-15x below the error against the reference, which the LDI, the flow
model and the shading dominate.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

#: tolerances swept (estimated mean relative error); 0 = every level
TOLERANCES = (0.0, 0.02, 0.04, 0.08)
SHOTS = ("bouncing_cubes", "dancing_dummies", "garden", "space_station", "vehicle")


def _replay(ldi, model, plan, tolerance):
    from gpu.cpu import CpuExecutor
    from gpu.outputs import crop_guard_band

    stats: dict = {}
    t = time.perf_counter()
    images = CpuExecutor(premultiplied=True, tolerance=tolerance).replay(ldi, model, plan, stats=stats)
    seconds = time.perf_counter() - t
    return crop_guard_band(images, ldi.guard_band)["beauty"], stats, seconds


def run_shot(name: str, res: int, out: Path, ref_spp: int, tolerances=TOLERANCES, log=print) -> dict:
    """The sweep rows of one example shot (module docstring)."""
    import examples
    from gpu.executor import relative_error
    from planner.plan import make_plan
    from tools.bake import BakeSettings, build_flow
    from tools.quality import ssim_psnr
    from tools.reference import render_reference

    path = examples.SHOTS[name].author(out / "scenes" / f"{name}.usda")
    shot, effects, _, ldi, model, _ = build_flow(path, BakeSettings(res=(res, res)), log=lambda m: None)
    ref = render_reference(shot, shot.camera, shot.frame, res, res, ref_spp, effects, "lit", seed=1).rgba
    premult = lambda a: a[..., :3]  # noqa: E731  (the executors' premultiplied RGB)
    rows = []

    def logged(r):
        log(f"bench: tolerance {name} {r['plan']} T={r['tolerance']:g}: {r['samples_warped']:.1f} samples warped, "
            f"{r['steps']} steps, {r['replay_s']:.2f} s, est {r['estimated_error']}, measured {r['measured_error']:.4f}, "
            f"vs finest {r['error_vs_finest']}, SSIM {r['ssim']:.3f}, PSNR {r['psnr']:.2f}")
        rows.append(r)

    fixed = make_plan(model, p=1.0, tolerance=0.0)
    img, st, sec = _replay(ldi, model, fixed, None)
    ssim, psnr = ssim_psnr(img, ref)
    logged({"plan": "fixed", "tolerance": 0.0, "n_samples": fixed.n_samples, "steps": st["steps"],
                 "samples_warped": st["samples_warped"], "replay_s": sec, "estimated_error": None,
                 "measured_error": float(relative_error(premult(img), premult(ref)).mean()),
                 "error_vs_finest": None, "ssim": ssim, "psnr": psnr})
    levels = make_plan(model, p=1.0, tolerance=max(tolerances) or 0.02)
    finest = None
    for tol in sorted(tolerances):
        img, st, sec = _replay(ldi, model, levels, tol)
        if finest is None:
            finest = img
        ssim, psnr = ssim_psnr(img, ref)
        est = st.get("estimated_error")
        logged({"plan": "levels", "tolerance": tol, "n_samples": levels.n_samples, "steps": st["steps"],
                     "samples_warped": st["samples_warped"], "replay_s": sec,
                     "estimated_error": None if est is None or not math.isfinite(est) else est,
                     "measured_error": float(relative_error(premult(img), premult(ref)).mean()),
                     "error_vs_finest": float(relative_error(premult(img), premult(finest)).mean()),
                     "ssim": ssim, "psnr": psnr, "levels": levels.n_levels,
                     "levels_replayed": st.get("levels_replayed"), "converged_fraction": st.get("converged_fraction")})
    return {"shot": name, "res": res, "domain": list(model.domain.names), "level_summary": levels.level_summary(),
            "rows": rows}


def summarize(shots: list[dict], default: float) -> dict:
    """The targets at ``default`` (module docstring)."""
    ratios, drops, est_ratio = [], {}, {}
    for s in shots:
        fixed = next(r for r in s["rows"] if r["plan"] == "fixed")
        at = min((r for r in s["rows"] if r["plan"] == "levels"), key=lambda r: abs(r["tolerance"] - default))
        ratios.append(fixed["samples_warped"] / max(at["samples_warped"], 1e-9))
        drops[s["shot"]] = fixed["ssim"] - at["ssim"]
        full = next(r for r in s["rows"] if r["plan"] == "levels" and r["tolerance"] == 0.0)
        if full["estimated_error"]:
            est_ratio[s["shot"]] = {"vs_reference": full["estimated_error"] / max(full["measured_error"], 1e-12),
                                    "at_default_vs_finest": (at["estimated_error"] or 0.0)
                                    / max(at["error_vs_finest"] or 0.0, 1e-12)}
    return {"default_tolerance": default, "fewer_samples_geomean": float(np.exp(np.mean(np.log(ratios)))),
            "ssim_drop": drops, "estimate_over_measured": est_ratio}


def run(res: int = 128, out: Path = Path("out/bench"), ref_spp: int = 64, shots=SHOTS, log=print) -> dict:
    """The section: ``{res, ref_spp, shots: [run_shot ...], summary}``."""
    from flowschema.plan import DEFAULT_TOLERANCE
    from gpu.cpu import warmup

    warmup()
    results = [run_shot(n, res, out, ref_spp, log=log) for n in shots]
    return {"res": res, "ref_spp": ref_spp, "shots": results, "summary": summarize(results, DEFAULT_TOLERANCE)}


def markdown_lines(section: dict) -> list[str]:
    """The section's tables for bench.md."""
    fmt = lambda v, f="{:.4f}": "-" if v is None else f.format(v)  # noqa: E731
    lines = ["", f"## Tolerance sweep ({section['res']}², lit, reference {section['ref_spp']} spp, CPU executor)", "",
             "| shot | plan | T | samples warped | steps | replay s | estimated | measured (ref) | vs finest | SSIM | PSNR |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in section["shots"]:
        for r in s["rows"]:
            lines.append(f"| {s['shot']} | {r['plan']} | {r['tolerance']:g} | {r['samples_warped']:.1f} | {r['steps']} | "
                         f"{r['replay_s']:.2f} | {fmt(r['estimated_error'])} | {fmt(r['measured_error'])} | "
                         f"{fmt(r['error_vs_finest'])} | {r['ssim']:.3f} | {r['psnr']:.2f} |")
    sm = section["summary"]
    lines += ["", f"At the default tolerance {sm['default_tolerance']:g}: {sm['fewer_samples_geomean']:.2f}x fewer "
              "samples warped than the fixed p = 1 plan (geometric mean); SSIM drop per shot: "
              + ", ".join(f"{k} {v:+.3f}" for k, v in sm["ssim_drop"].items())]
    return lines


def main(argv=None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--shots", default=",".join(SHOTS))
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    a = ap.parse_args(argv)
    section = run(a.res, a.out, a.spp, tuple(a.shots.split(",")), log=lambda m: print(m, file=sys.stderr, flush=True))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "tolerance.json").write_text(json.dumps(section, indent=2))
    print("\n".join(markdown_lines(section)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
