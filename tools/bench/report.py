"""``minwarp bench [--quick] [--json PATH] [--out DIR]``: run the suite and write the report.

Writes ``DIR/bench.json`` (or ``--json PATH``): ``device``, ``config``, ``table1`` (rows
``{scene, effect, method, time_s, factor, ssim, psnr, ...}``, ``method`` in
:data:`tools.bench.suite.METHODS`, ``factor`` = time / minwarp's time on the scene), ``table2``
(seconds per stage), ``per_sample`` (ms per sample by pass, the warp beside the optimum pass,
tiles skipped), ``targets`` (the issue's claims, each measured and passed or missed),
``sweeps``, ``stress``, ``table3_gi`` (:mod:`tools.bench.gi`: Table 3 with ``--shading gi``, the
crossover and the 5x5 light-field line) and ``scale`` (:mod:`tools.bench.scale`: ms per megapixel-sample beside the memory
floor, warp / optimum, peak memory, compile cold / warm; full bench only unless
MINWARP_BENCH_SCALE=1); ``DIR/bench.md`` (the same as Markdown tables) and ``DIR/pareto.png``
(time against 1 - SSIM over p, K, tile size and sample count). Files are written atomically.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from tools.bench import gi, scale, stress, suite, sweeps


def _atomic_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def targets(runs) -> list[dict]:
    """The issue's claims on each scene: >= 2x faster than point, grid and quad-tree; the warp's
    per-sample cost within 4x of the optimum pass; comparable SSIM (within 0.01)."""
    out = []
    for run in runs:
        by = {r["method"]: r for r in run.rows
              if r.get("variant", "equal_quality") == "equal_quality" and r.get("runtime") != "gl"}
        gl = {r["method"]: r for r in run.rows if r.get("runtime") == "gl"}
        if "point" in gl:
            ps_m, ps_p = run.per_sample["minwarp_gl"], run.per_sample["point_gl"]
            t = {"scene": run.name, "claim": "minwarp >= 2x faster than point (GL runtime)",
                 "measured": gl["point"]["factor"], "met": gl["point"]["factor"] >= 2.0,
                 "ssim_gap": gl["minwarp"]["ssim"] - gl["point"]["ssim"]}
            if not t["met"]:
                t["reason"] = (f"GL point {ps_p['total']:.2f} ms/sample (splat {ps_p.get('search', 0):.2f}) against GL "
                               f"minwarp {ps_m['total']:.2f} (search {ps_m.get('search', 0):.2f}); request "
                               f"{ps_m.get('request', 0):.2f}, shade {ps_m.get('shade', 0):.2f} shared")
            out.append(t)
        ours_ps = run.per_sample.get("minwarp", {})
        for m in ("point", "grid", "quadtree"):
            if m in by:
                t = {"scene": run.name, "claim": f"minwarp >= 2x faster than {m}", "measured": by[m]["factor"],
                     "met": by[m]["factor"] >= 2.0, "ssim_gap": by["minwarp"]["ssim"] - by[m]["ssim"]}
                if not t["met"] and m in run.per_sample and ours_ps:
                    t["reason"] = (
                        f"{m} {run.per_sample[m]['total']:.2f} ms/sample ({by[m].get('samples_used', '?')} samples) "
                        f"against minwarp {ours_ps['total']:.2f} (request {ours_ps.get('request', 0):.2f}, search "
                        f"{ours_ps.get('search', 0):.2f}, shade {ours_ps.get('shade', 0):.2f}; {run.n_samples} samples, "
                        f"{ours_ps.get('flow_layers', '?')} flow layers, {100 * ours_ps.get('tiles_skipped', 0):.0f} % "
                        "tiles skipped)")
                out.append(t)
        ours, opt = run.per_sample.get("minwarp", {}), run.per_sample.get("optimum", {})
        if ours and opt:
            ratio = ours["total"] / opt["total"]
            out.append({"scene": run.name, "claim": "warp per sample within 4x of the optimum pass",
                        "measured": ratio, "met": ratio <= 4.0})
    return out


def depth_verdict(rows: list[dict]) -> str:
    """One sentence on error growth along the traversal, from the measured rows."""
    if not rows:
        return "No warped samples."
    deep = [r for r in rows if r["depth"] >= max(2, rows[-1]["depth"] // 2)]
    surf = max(r["surface"] for r in rows)
    shad_shallow = np.mean([r["shadow"] for r in rows if r not in deep] or [0.0])
    shad_deep = np.mean([r["shadow"] for r in deep])
    lost = np.mean([r["lost"] for r in rows if r["mismatch_mean"] > 0] or [0.0])
    text = f"Surface layers: at most {surf:.1e} of the NNF entries differ from the optimum at any depth"
    if surf == 0.0:
        text += " (no error accumulates: the candidate order has no memory of the path)"
    text += (f". Shadow layers: {shad_shallow:.1e} in the shallower half of the tree, {shad_deep:.1e} in the deeper half; "
             f"{100 * lost:.0f} % of the mismatches are sources the warp lost.")
    if shad_deep > shad_shallow:
        text += (" The growth is on shadow layers only, consistent with the wiping of paper §5.3.2: where the "
                 "shadow flow folds (the pull-push densified shadow displacement compresses a penumbra onto fewer "
                 "pixels) a parent's NNF keeps one of the sources landing on a pixel, and a child can recover another "
                 "only within the +-1 refinement, so such events add up down a branch.")
    return text


def markdown(result: dict) -> str:
    d = result["device"]
    lines = [f"# minwarp bench ({'quick' if result['config']['quick'] else 'full'})", "",
             f"Device: {d['cpu']} ({d['cpu_count']} cores, numba {d['numba_threads']} threads); GL: {d['gl_renderer']}. "
             f"Warps run on the CPU executor and CPU competitors, `accum` on GL. Reference "
             f"{result['config']['ref_spp']} spp; every time a median of {result['config']['repeats']} runs unless "
             "marked extrapolated. Total {:.0f} s.".format(result["seconds"]), "",
             "## Table 1: time (s), factor against minwarp, SSIM / PSNR against the ray-traced reference", "",
             "| scene | effect | method | time s | factor | SSIM | PSNR dB | note |", "|---|---|---|---|---|---|---|---|"]
    for r in result["table1"]:
        note = ", ".join(f"{k} {r[k]}" for k in ("runtime", "variant", "spp", "samples_used", "extrapolated_from",
                                                  "search_radius_px") if k in r)
        if r.get("quality_reached") is False:
            note += ", **misses minwarp's SSIM**"
        lines.append(f"| {r['scene']} | {r['effect']} | {r['method']} | {r['time_s']:.2f} | {r['factor']:.2f} | "
                     f"{r['ssim']:.3f} | {r['psnr']:.1f} | {note} |")
    lines += ["", "Geometric mean factors: " + ", ".join(f"{m} {v:.2f}" for m, v in result["summary"].items()), "",
              "## Table 2: minwarp time per stage (s)", "",
              "| scene | n_s | shading | flow | planning | tiling | warping | aggregation |", "|---|---|---|---|---|---|---|---|"]
    for t in result["table2"]:
        lines.append(f"| {t['scene']} | {t['n_samples']} | {t['shading']:.2f} | {t['flow']:.2f} | {t['planning']:.2f} | "
                     f"{t['tiling']:.2f} | {t['warping']:.2f} | {t['aggregation']:.2f} |")
    lines += ["", "## Per sample (ms): the warp beside the optimum pass", "",
              "| scene | minwarp request | search | shade | aggregate | total | tiles skipped | optimum request | lookup | "
              "total | ratio |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    gl_lines = []
    for name, ps in result["per_sample"].items():
        g, gp = ps.get("minwarp_gl"), ps.get("point_gl")
        if g and gp:
            gl_lines.append(f"| {name} | {g.get('request', 0):.2f} | {g.get('search', 0):.2f} | {g.get('shade', 0):.2f} | "
                            f"{g['total']:.2f} | {gp.get('search', 0):.2f} | {gp['total']:.2f} | "
                            f"{gp['total'] / g['total']:.2f} |")
        m, o = ps.get("minwarp", {}), ps.get("optimum", {})
        if m and o:
            lines.append(f"| {name} | {m.get('request', 0):.2f} | {m.get('search', 0):.2f} | {m.get('shade', 0):.2f} | "
                         f"{m.get('aggregate', 0):.2f} | {m['total']:.2f} | {100 * m.get('tiles_skipped', 0):.0f} % | "
                         f"{o.get('request', 0):.2f} | {o.get('lookup', 0):.2f} | {o['total']:.2f} | "
                         f"{m['total'] / o['total']:.2f} |")
    if gl_lines:
        lines += ["", "GL runtime (ms per sample): minimal warping beside its own `splat` mode (the warp pass "
                  "replaced by a forward z-splat, every other pass the same):", "",
                  "| scene | request | search | shade | minwarp total | splat | point total | point / minwarp |",
                  "|---|---|---|---|---|---|---|---|", *gl_lines]
    lines += ["", "## Targets", "", "| scene | claim | measured | met |", "|---|---|---|---|"]
    for t in result["targets"]:
        gap = f" (SSIM gap {t['ssim_gap']:+.3f})" if "ssim_gap" in t else ""
        lines.append(f"| {t['scene']} | {t['claim']} | {t['measured']:.2f}{gap} | {'yes' if t['met'] else '**no**'} |")
    missed = [t for t in result["targets"] if "reason" in t]
    if missed:
        lines += ["", "Missed, as measured: " + "; ".join(f"{t['scene']}: {t['reason']}" for t in missed) + ".", "",
                  "Why, on this device. CPU rows: a forward warp is one scatter per texel of the surface layers "
                  "(no search and no shadow layers: it does not move shadows, hence its lower SSIM on shadow shots), "
                  "and on a CPU a scatter costs what a gather costs; at these resolutions minwarp's fixed costs per "
                  "sample (four numba passes, the traversal in Python) weigh as much as the work. GL rows (the same "
                  "runtime, llvmpipe, which itself runs on the CPU): only the warp pass differs, and the "
                  "occlusion-aware search costs about twice the z-splat, while the shared request pass is the largest "
                  "part of both. The paper's factors are GPU ones: gathers without atomics or rasterisation, on the "
                  "tiles that move."]
    if result.get("sweeps"):
        lines += ["", f"## Pareto sweeps on {result['sweeps']['scene']} (pareto.png)", "",
                  "| parameter | value | time s | n_s | SSIM | PSNR dB |", "|---|---|---|---|---|---|"]
        for kind, pts in result["sweeps"]["points"].items():
            for pt in pts:
                lines.append(f"| {kind} | {pt['value']} | {pt['time_s']:.2f} | {pt['n_samples']} | {pt['ssim']:.3f} | "
                             f"{pt['psnr']:.1f} |")
    s = result.get("stress", {})
    if s:
        lines += ["", "## Numerical stress", "", f"Error against traversal depth on {s['depth_scene']} (NNF entries "
                  "that differ from the brute-force optimum of the same candidate order; by kind of flow layer; "
                  "lost = the warp has no source where the optimum has one):", "",
                  "| depth | samples | mean | max | surface layers | shadow layers | lost |", "|---|---|---|---|---|---|---|"]
        for r in s["depth"]:
            lines.append(f"| {r['depth']} | {r['samples']} | {r['mismatch_mean']:.2e} | {r['mismatch_max']:.2e} | "
                         f"{r['surface']:.2e} | {r['shadow']:.2e} | {100 * r['lost']:.0f} % |")
        lines += ["", depth_verdict(s["depth"])]
        p = s["precision"]
        if "max_px_f64" in p:
            lines += ["", f"Flow model at {p['samples']} random samples: max error {p['max_px_f64']:.2e} px (float64), "
                      f"{p['max_px_f32']:.2e} px (float32 request), max motion {p['max_motion_px']:.1f} px, "
                      f"condition number {p['condition_number']:.3g}."]
        cond = [(pt["value"], pt["condition_number"]) for pt in result.get("sweeps", {}).get("points", {}).get("pilots", [])]
        if cond:
            lines.append("RBF conditioning by K: " + ", ".join(f"K={k}: {c:.3g}" for k, c in cond) + ".")
        e = s["extreme_blur"]
        lines += ["", f"Extreme blur (p = {e['p']} px per edge): " + (e["error"] or f"n_s {e.get('n_samples')}")]
        m = s["memory"]
        lines += ["", f"Memory at {m['resolution']}: LDI {m['ldi_bytes'] / 2**20:.1f} MiB, flow model "
                  f"{m['flow_bytes'] / 2**20:.1f} MiB, executor state {m['executor_bytes'] / 2**20:.1f} MiB, plan "
                  f"{m['plan_bytes'] / 2**10:.0f} KiB; at 1024^2: LDI {m['1024']['ldi_bytes'] / 2**20:.0f} MiB, flow "
                  f"{m['1024']['flow_bytes'] / 2**20:.0f} MiB, executor {m['1024']['executor_bytes'] / 2**20:.0f} MiB; "
                  f"at 4096^2: flow {m['4096']['flow_bytes'] / 2**30:.1f} GiB."]
        n = s.get("near_plane")
        if n:
            lines += ["", f"Object at the near plane ({n['near']} units in front of an f/2 lens focused at "
                      f"{n['focus_distance']:.0f}): `minwarp bake` exit {n['exit_code']}, plan written: "
                      f"{n['plan_written']}: `{n['message']}`"]
        lines += ["", "Bad input through `minwarp`:", ""]
        for b in s["bad_input"]:
            lines.append(f"- {b['case']}: exit {b['exit_code']}, output written: {b['output_written']}: `{b['message']}`")
    if result.get("table3_gi"):
        lines += ["", *gi.markdown(result["table3_gi"])]
    if result.get("scale"):
        lines += scale.markdown_lines(result["scale"])
    for run_notes in result["notes"]:
        lines.append(f"- {run_notes}")
    return "\n".join(lines) + "\n"


def plot(sweep: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(16, 3.6))
    titles = {"p": "p (px per tree edge)", "pilots": "pilots K", "tile": "tile size (px)", "samples": "samples replayed"}
    for ax, (kind, pts) in zip(axes, sweep["points"].items()):
        t = [pt["time_s"] for pt in pts]
        e = [max(1.0 - pt["ssim"], 1e-4) for pt in pts]
        ax.plot(t, e, "o-")
        for pt, x, y in zip(pts, t, e):
            ax.annotate(str(pt["value"]), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("1 - SSIM")
        ax.set_yscale("log")
        ax.set_title(titles[kind])
        ax.grid(True, alpha=0.3)
    fig.suptitle(f"minwarp on {sweep['scene']}: time against error")
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".pareto.", suffix=".png")
    os.close(fd)
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, path)


def run(quick: bool, out: Path, json_path: Path | None = None, log=print) -> dict:
    t0 = time.perf_counter()
    cfg = suite.quick_config(out) if quick else suite.full_config(out)
    device = suite.device_info()
    log(f"bench: device {device}")
    suite.warmup(log)
    gl_ctx = suite.gl_context_or_none(log)
    runs = []
    try:
        for scene in cfg.scenes:
            runs.append(suite.run_scene(scene, cfg, log, gl_ctx))
    finally:
        if gl_ctx is not None:
            gl_ctx.release()
    sweep_run = next((r for r in runs if r.name == cfg.sweep_scene), runs[0])
    sweep = {"scene": sweep_run.name, "points": sweeps.run_sweeps(sweep_run, cfg, log)}
    deepest = max(runs, key=lambda r: r.context["plan"].tree_depth)
    stress_out = {"depth_scene": deepest.name, "depth": stress.depth_error(deepest), "precision": stress.precision(sweep_run),
                  "extreme_blur": stress.extreme_blur(sweep_run), "memory": stress.memory(sweep_run),
                  "near_plane": stress.near_plane(out / "near_plane"),
                  "bad_input": stress.bad_input(out / "bad_input", sweep_run.context["path"])}
    table2 = []
    for r in runs:
        ps = r.per_sample["minwarp"]
        warp_ms = ps.get("request", 0) + ps.get("search", 0) + ps.get("shade", 0)
        table2.append({"scene": r.name, "n_samples": r.n_samples, "shading": r.stages["shading"], "flow": r.stages["flow"],
                       "planning": r.stages["planning"], "tiling": r.stages["tiling"],
                       "warping": warp_ms * r.n_samples / 1e3, "aggregation": ps.get("aggregate", 0) * r.n_samples / 1e3})
    result = {
        "device": device,
        "config": {"quick": cfg.quick, "ref_spp": cfg.ref_spp, "repeats": cfg.repeats, "p": cfg.p, "pilots": cfg.pilots,
                   "tile": cfg.tile, "scenes": [f"{s.name} {s.res[0]}x{s.res[1]}" for s in cfg.scenes]},
        "table1": [r for run_ in runs for r in run_.rows],
        "summary": suite.summary(runs),
        "table2": table2,
        "per_sample": {r.name: r.per_sample for r in runs},
        "targets": targets(runs),
        "sweeps": sweep,
        "stress": stress_out,
        "notes": [n for r in runs for n in r.notes],
    }
    result["table3_gi"] = gi.run([(r.name, r.context["path"], r.res) for r in runs], cfg.ref_spp, log=log)
    if scale.enabled(quick):
        result["scale"] = scale.run(quick, out, log)
    else:
        result["notes"].append("scale section left out of --quick (MINWARP_BENCH_SCALE=1 adds it)")
    result["seconds"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    plot(sweep, out / "pareto.png")
    _atomic_text(json_path or out / "bench.json", json.dumps(result, indent=2, default=_json_default))
    _atomic_text(out / "bench.md", markdown(result))
    log(f"bench: wrote {json_path or out / 'bench.json'}, {out / 'bench.md'}, {out / 'pareto.png'} "
        f"in {result['seconds']:.0f} s")
    return result


def _json_default(v):
    if hasattr(v, "item"):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    raise TypeError(f"not JSON: {type(v).__name__}")
