"""Pareto sweeps of minimal warping (paper §6.3, Fig. 15): time against error over one parameter
at a time, the others at the suite's values, on one scene against its ground truth.

- ``p``: the largest pixel motion per tree edge (planner, Eq. 2): fewer samples and longer warps;
- ``pilots``: the RBF pilot count K (flow accuracy against flow time);
- ``tile``: the tile size of tile skipping (pixels);
- ``samples``: the replayed fraction of the plan (the progressive preview: a prefix of the
  farthest-first traversal).

Each point: time = flow (for K) + planning + replay seconds, error = 1 - SSIM and PSNR (dB).
"""

from __future__ import annotations

import time

from tools.quality import ssim_psnr

P_VALUES = (0.5, 1.0, 2.0, 4.0)
PILOT_VALUES = (4, 8, 12, 24)
TILE_VALUES = (8, 16, 32)
FRACTIONS = (0.125, 0.25, 0.5, 1.0)


def run_sweeps(run, cfg, log=print) -> dict:
    """{parameter: [{value, time_s, ssim, psnr, n_samples, ...}]} on the scene of ``run``."""
    from gpu.cpu import CpuExecutor
    from gpu.outputs import crop_guard_band
    from planner.plan import make_plan
    from tools.bake import BakeSettings, build_flow

    c = run.context
    ref, model = c["reference"], c["model"]
    flow_s = run.stages["flow"]
    out: dict[str, list] = {"p": [], "pilots": [], "tile": [], "samples": []}

    def point(kind, value, model_, flow_seconds, **plan_kw):
        t = time.perf_counter()
        plan = make_plan(model_, seed=0, raise_p=True, warn=lambda m: None, **plan_kw)
        planning = time.perf_counter() - t
        st = {}
        t = time.perf_counter()
        img = crop_guard_band(CpuExecutor(premultiplied=True).replay(c["ldi"], model_, plan, stats=st),
                              c["ldi"].guard_band)["beauty"]
        replay = time.perf_counter() - t
        ssim, psnr = ssim_psnr(img, ref)
        rec = {"value": value, "time_s": flow_seconds + planning + replay, "ssim": ssim, "psnr": psnr,
               "n_samples": st["steps"], "replay_s": replay, "planning_s": planning,
               "tiles_skipped": 1.0 - st.get("tile_searched_fraction", 1.0)}
        out[kind].append(rec)
        log(f"bench: sweep {kind}={value}: {rec['time_s']:.2f} s, SSIM {ssim:.3f}, n_s {st['steps']}")

    for p in P_VALUES:
        point("p", p, model, flow_s, p=p, tile=cfg.tile)
    settings = BakeSettings(res=run.res, p=cfg.p, tile=cfg.tile)
    for k in PILOT_VALUES:
        t = time.perf_counter()
        settings.pilots = k
        *_, model_k, _ = build_flow(c["path"], settings, log=lambda m: None)
        point("pilots", k, model_k, time.perf_counter() - t, p=cfg.p, tile=cfg.tile)
        out["pilots"][-1]["condition_number"] = float(model_k.condition_number)
    for tile in TILE_VALUES:
        point("tile", tile, model, flow_s, p=cfg.p, tile=tile)
    plan = c["plan"]
    for frac in FRACTIONS:
        st = {}
        t = time.perf_counter()
        img = crop_guard_band(CpuExecutor(premultiplied=True).replay(c["ldi"], model, plan, progressive=frac, stats=st),
                              c["ldi"].guard_band)["beauty"]
        replay = time.perf_counter() - t
        ssim, psnr = ssim_psnr(img, ref)
        out["samples"].append({"value": st["steps"], "fraction": frac, "time_s": flow_s + run.stages["planning"] + replay,
                               "ssim": ssim, "psnr": psnr, "n_samples": st["steps"], "replay_s": replay})
        log(f"bench: sweep samples={st['steps']}: SSIM {ssim:.3f}")
    return out
