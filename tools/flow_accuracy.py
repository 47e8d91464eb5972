"""RBF flow-model accuracy against the exact flow, per example shot and flow component (paper §4.3).

    python -m tools.flow_accuracy [--res 128x128] [--pilots 12] [--samples 32] [--json PATH]

For every example shot and every component it has (object/camera motion ``time``, thin lens
``lens``, stereo ``view``, chromatic ``aberration``, ``shadow`` flow of area lights) the model is
fitted on a domain of that component alone, and its screen-space error against the exact flow
is measured at random samples, evaluated in float64 and in float32 (the GPU's precision), with
the condition number of the RBF system. Prints a Markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

COMPONENTS = {
    "time": ("time",),
    "lens": ("lens_u", "lens_v"),
    "view": ("view_u",),
    "aberration": ("wavelength",),
    "shadow": ("light_u", "light_v"),
    "all": (),  # the shot's own domain (--effects auto) plus a stereo view
}


def component_rows(name, path, res, pilots, n_samples, seed=0):
    from flowschema.domain import SampleDomain
    from planner.effects import resolve_effects
    from planner.flow.compose import FlowContext
    from planner.camera import concentric_disk
    from planner.flowmodel import build_flow_model, model_error
    from planner.ldi import render_ldi
    from tools.shot import Shot

    shot = Shot.open(path)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "lit")
    ldi = render_ldi(shot.snapshot(effects.root_time), res, res, 2, "lit", shot.frame)
    # the stereo baseline: 1/30 of the focus distance, a typical interaxial
    baseline = 0.033 * max(ldi.camera.focus_distance, 1.0)
    ctx = FlowContext(shot, effects.shutter, baseline=(baseline, baseline))
    present = {"time": effects.mb, "lens": effects.dof, "view": True, "aberration": True, "shadow": effects.shadows, "all": True}
    rows = []
    for comp, dims in COMPONENTS.items():
        if not present[comp]:
            continue
        shadow_layers = None
        if comp == "all":
            dims = tuple(d for d in effects.dimensions if d not in ("light_u", "light_v")) + ("view_u",)
        if comp == "shadow":
            from planner.flow.shadow import shadow_layers_needed

            shadow_layers = shadow_layers_needed(ldi)
            if not shadow_layers:
                continue
        domain = SampleDomain(dims)
        t = time.perf_counter()
        build = build_flow_model(ldi, domain, ctx, pilots, shadow_layers=shadow_layers)
        fit_s = time.perf_counter() - t
        model = build.model
        if comp == "shadow":  # report the shadow layers only
            keep = [i for i, s in enumerate(model.layer_sources) if s.startswith("shadow")]
            model = dataclasses.replace(
                model, root=model.root[keep], weights=model.weights[keep], valid=model.valid[keep],
                layer_sources=tuple(model.layer_sources[i] for i in keep),
            )
        samples = np.random.default_rng(seed).uniform(-1.0, 1.0, (n_samples, domain.n_d))
        if "lens_u" in domain.names:  # lens samples are points of the unit disk
            i = domain.index("lens_u")
            samples[:, i], samples[:, i + 1] = concentric_disk(samples[:, i], samples[:, i + 1])
        err = model_error(model, ldi, ctx, samples)
        rows.append({"scene": name, "component": comp, "dims": list(dims), "pilots": model.n_pilots,
                     "kernel_scale": model.kernel_scale, "fit_s": fit_s, **dataclasses.asdict(err)})
    return rows


def main(argv=None) -> int:
    import examples

    p = argparse.ArgumentParser(prog="python -m tools.flow_accuracy", description=__doc__.splitlines()[0])
    p.add_argument("--res", type=int, default=128)
    p.add_argument("--pilots", type=int, default=12)
    p.add_argument("--samples", type=int, default=32)
    p.add_argument("--shots", default=",".join(sorted(examples.SHOTS)))
    p.add_argument("--json", type=Path, default=Path("out/flow_accuracy.json"))
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.shots.split(","):
            path = examples.SHOTS[name].author(Path(tmp) / name / f"{name}.usda")
            rows += component_rows(name, path, args.res, args.pilots, args.samples)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=2))
    print(f"RBF flow error against the exact flow, {args.res}², K = {args.pilots} + 1 pilots, {args.samples} random samples")
    print("| scene | component | dims | motion px | a | cond | max px f64 | mean px f64 | max px f32 | mean px f32 | max depth rel f64 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scene']} | {r['component']} | {','.join(r['dims'])} | {r['max_motion_px']:.1f} | "
              f"{r['kernel_scale']:g} | {r['condition_number']:.1e} | {r['max_px_f64']:.1e} | {r['mean_px_f64']:.1e} | "
              f"{r['max_px_f32']:.1e} | {r['mean_px_f32']:.1e} | {r['max_depth_rel_f64']:.1e} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
