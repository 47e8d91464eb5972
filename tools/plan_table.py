"""The planner's numbers for every example shot (issue table: n_d, b, n_s, stages, stack, tiles, size).

    python -m tools.plan_table [--res 256] [--p 1] [--json PATH]

Authors each example shot into a temporary folder, runs ``minwarp flow`` and ``minwarp plan``
through the library (same code paths as the commands) and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def plan_row(name: str, path: Path, res: int, p: float, out_dir: Path) -> dict:
    from flowschema import usd_io
    from planner.domain import build_domain
    from planner.effects import resolve_effects
    from planner.flow.compose import FlowContext
    from planner.flow.shadow import shadow_layers_needed
    from planner.flowmodel import build_flow_model
    from planner.ldi import render_ldi
    from planner.plan import make_plan
    from tools.shot import Shot

    shot = Shot.open(path)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "lit")
    domain = build_domain(effects)
    t0 = time.perf_counter()
    ldi = render_ldi(shot.snapshot(effects.root_time), res, res, 4, "lit", shot.frame, str(path))
    t1 = time.perf_counter()
    shadows = shadow_layers_needed(ldi, domain) if effects.shadows else []
    model = build_flow_model(ldi, domain, FlowContext(shot, effects.shutter), 12, shadow_layers=shadows).model
    t2 = time.perf_counter()
    plan = make_plan(model, p=p)
    t3 = time.perf_counter()
    layer = usd_io.write_plan(out_dir / name / "plan.usdc", ldi, model, plan, path)
    size = sum(f.stat().st_size for f in layer.parent.glob("plan.*"))
    return {
        "scene": name, "n_d": domain.n_d, "dims": list(domain.names), "b": [round(float(v), 3) for v in plan.b],
        "n_s": plan.n_samples, "p": plan.p, "tree_depth": plan.tree_depth, "max_stack_depth": plan.max_stack_depth,
        "tiles_skipped": plan.skipped_tile_fraction, "clusters": int(plan.cluster_bounds.shape[0]),
        "flow_layers": len(model.layer_sources), "shading_s": t1 - t0, "flow_s": t2 - t1, "planning_s": t3 - t2,
        "stages": plan.planning_seconds, "plan_bytes": size,
    }


def main(argv=None) -> int:
    import examples

    ap = argparse.ArgumentParser(prog="python -m tools.plan_table", description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--p", type=float, default=1.0)
    ap.add_argument("--json", type=Path, default=Path("out/plan_table.json"))
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in sorted(examples.SHOTS):
            path = examples.SHOTS[name].author(Path(tmp) / "shots" / name / f"{name}.usda")
            rows.append(plan_row(name, path, args.res, args.p, Path(tmp) / "plans"))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(rows, indent=2))
    print(f"Planner at {args.res}², p = {args.p:g}, K = 12 + 1 pilots, lit, 4 LDI layers (times in s)")
    print("| scene | n_d | dims | b | n_s | depth | stack | tiles skipped | clusters | shading | flow | planning | "
          "bounds | tree (graph+tree+conn+lin+stack) | tiling | plan size |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        st = r["stages"]
        tree_s = sum(st.get(k, 0.0) for k in ("graph", "tree", "connection", "linearize", "stack"))
        print(f"| {r['scene']} | {r['n_d']} | {','.join(r['dims'])} | {', '.join(f'{v:g}' for v in r['b'])} | "
              f"{r['n_s']} | {r['tree_depth']} | {r['max_stack_depth']} | {100 * r['tiles_skipped']:.1f} % | "
              f"{r['clusters']} | {r['shading_s']:.2f} | {r['flow_s']:.2f} | {r['planning_s']:.2f} | "
              f"{st.get('bounds', 0):.2f} | {tree_s:.3f} | {st.get('tiling', 0):.2f} | {r['plan_bytes'] / 1e6:.2f} MB |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
