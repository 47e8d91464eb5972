"""Numerical stress of the benchmark report (issue 6 item 3; paper §5.3.2 on error accumulation).

- ``depth``: per replayed sample, the fraction of NNF entries that differ from the brute-force
  optimum of the same candidate order (:func:`gpu.executor.forward_splat_reference` on the
  sample's own float32 flow), by tree depth: error that grew along long chains would show as a
  rising mismatch with depth; the wiping the paper describes (a layer's background lost under a
  passing foreground, recovered by the refinement) shows as a constant floor;
- ``precision``: the RBF model's flow against the exact flow at random samples, evaluated in
  float64 and in float32 (the GPU's request), pixels, with the system's condition number;
- ``extreme_blur``: the planner's answer to a blur that would need too many samples (p far
  below a pixel): the one-line error a user sees;
- ``memory``: bytes per stage (LDI, flow model, plan, executor state) at the bench resolution
  and scaled per pixel to 1024^2 and 4096^2 (the arrays scale with pixels; the plan does not);
- ``near_plane``: a quad 0.05 scene units in front of an f/2 lens focused at 500 (1e-4 of the
  focus distance) over a back plane: the blur it would need, and the one line ``minwarp bake``
  answers with;
- ``bad_input``: NaN points, an infinite f-stop and a zero-size image through the ``minwarp``
  command: exit code and the one line printed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def depth_error(run, max_samples: int = 240) -> list[dict]:
    """[{depth, samples, mismatch_mean, mismatch_max, surface, shadow, lost}] over the first
    ``max_samples`` steps: the NNF mismatch against the brute-force optimum per sample, its mean
    over surface and over shadow flow layers, and the share of mismatches where the warp lost
    the source the optimum has (wiping)."""
    from gpu import executor as ex
    from gpu.cpu import CpuExecutor

    c = run.context
    plan = c["plan"]
    depth = np.zeros(plan.n_samples, np.int64)
    for i in range(1, plan.n_samples):
        depth[i] = depth[plan.parent[i]] + 1
    per: dict[int, list] = {}

    def check(st):
        if st.index == 0:
            return
        ref, _ = ex.forward_splat_reference(st.flow, st.magnification, st.scene.valid)
        either = (ref >= 0) | (st.nnf >= 0)
        bad = either & (ref != st.nnf)
        kinds = st.scene.flow_kind
        counts = [(int(bad[kinds == k].sum()), int(either[kinds == k].sum())) for k in (0, 1)]
        per.setdefault(int(depth[st.index]), []).append(
            (bad.sum() / max(1, either.sum()), counts, int((bad & (st.nnf < 0)).sum()), int(bad.sum())))

    n = min(plan.n_samples, max_samples)
    CpuExecutor(on_sample=check, skip_tiles=False).replay(c["ldi"], c["model"], plan, progressive=n / plan.n_samples)
    out = []
    for d, v in sorted(per.items()):
        frac = [x[0] for x in v]
        surf = sum(x[1][0][0] for x in v) / max(1, sum(x[1][0][1] for x in v))
        shad = sum(x[1][1][0] for x in v) / max(1, sum(x[1][1][1] for x in v))
        lost = sum(x[2] for x in v) / max(1, sum(x[3] for x in v))
        out.append({"depth": d, "samples": len(v), "mismatch_mean": float(np.mean(frac)), "mismatch_max": float(np.max(frac)),
                    "surface": float(surf), "shadow": float(shad), "lost": float(lost)})
    return out


def precision(run, n: int = 16, seed: int = 3) -> dict:
    from planner.flow.compose import FlowContext
    from planner.flowmodel import model_error
    from tools.bake import default_baseline

    c = run.context
    model = c["model"]
    if model.domain.n_d == 0:
        return {"note": "no sample dimension: the flow is the root"}
    rng = np.random.default_rng(seed)
    samples = rng.uniform(-1.0, 1.0, (n, model.domain.n_d))
    b = default_baseline(c["ldi"].camera)
    shot = c["shot"].for_ldi(c["ldi"])  # the camera of the LDI's guard band (planner.guard)
    err = model_error(model, c["ldi"], FlowContext(shot, c["effects"].shutter, baseline=(b, b)), samples)
    return {"samples": n, "max_px_f64": err.max_px_f64, "mean_px_f64": err.mean_px_f64, "max_px_f32": err.max_px_f32,
            "mean_px_f32": err.mean_px_f32, "max_depth_rel_f64": err.max_depth_rel_f64,
            "max_motion_px": err.max_motion_px, "condition_number": err.condition_number}


#: a per-edge bound far below a pixel: the sample count of any visible blur explodes
P_EXTREME = 1e-3


def extreme_blur(run) -> dict:
    from planner.plan import make_plan
    from usd_plugin.errors import MinwarpError

    try:
        plan = make_plan(run.context["model"], p=P_EXTREME, seed=0)
        return {"p": P_EXTREME, "n_samples": plan.n_samples, "error": None}
    except MinwarpError as err:
        return {"p": P_EXTREME, "error": str(err)}


def memory(run) -> dict:
    c = run.context
    ldi, model, plan = c["ldi"], c["model"], c["plan"]
    n_px = ldi.width * ldi.height
    ldi_b = sum(getattr(ldi, k).nbytes for k in ("color", "depth", "position", "normal", "albedo", "object_id",
                                                 "prim_id", "bary", "irradiance", "visibility"))
    flow_b = model.root.nbytes + model.weights.nbytes + model.valid.nbytes
    n_f = model.n_layers
    nnf_set = n_f * n_px * 8  # int32 NNF + float32 depth per flow layer
    state_b = nnf_set * (plan.max_stack_depth + 2) + n_f * n_px * 16 * 3  # stack + flow, Jacobian, candidates
    plan_b = sum(a.nbytes for a in (plan.samples, plan.parent, plan.stack_pops, plan.stack_pushes,
                                    plan.tile_clusters, plan.cluster_updates, *plan.aggregation))
    out = {"resolution": f"{ldi.width}x{ldi.height}", "ldi_bytes": ldi_b, "flow_bytes": flow_b,
           "executor_bytes": state_b, "plan_bytes": plan_b}
    for side in (1024, 4096):
        s = side * side / n_px
        out[f"{side}"] = {"ldi_bytes": int(ldi_b * s), "flow_bytes": int(flow_b * s), "executor_bytes": int(state_b * s)}
    return out


def _run_cli(argv) -> tuple[int, str]:
    """(exit code, last line on stderr) of ``minwarp argv``, run as a user runs it (a process of
    its own: the bench sits below the command line, which runs it)."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "tools.cli", *[str(a) for a in argv]], capture_output=True,
                          text=True, cwd=str(Path(__file__).resolve().parents[2]))
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and "skipped" not in ln]
    return proc.returncode, lines[-1] if lines else ""


def near_plane(workdir, near: float = 0.05) -> dict:
    from pxr import Gf, Usd, UsdGeom

    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / "near_plane.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Y")
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.CreateFocalLengthAttr(35.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateFStopAttr(2.0)
    cam.CreateFocusDistanceAttr(500.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 1e5))
    for name, depth, size in (("Near", near, 0.3 * near), ("Back", 800.0, 1000.0)):
        mesh = UsdGeom.Mesh.Define(stage, f"/World/{name}")
        mesh.CreatePointsAttr([(-size, -size, -depth), (size, -size, -depth), (size, size, -depth), (-size, size, -depth)])
        mesh.CreateFaceVertexCountsAttr([4])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    stage.GetRootLayer().Save()
    out = workdir / "near_plane.plan.usdc"
    code, line = _run_cli(["bake", str(path), "--res", "24x24", "-o", str(out)])
    return {"near": near, "focus_distance": 500.0, "exit_code": code, "message": line, "plan_written": out.exists()}


def bad_input(workdir, scene) -> list[dict]:
    """``scene``: a valid USD shot for the flag cases."""
    from pxr import Usd, UsdGeom

    workdir.mkdir(parents=True, exist_ok=True)
    stage_path = workdir / "nan_points.usda"
    stage = Usd.Stage.CreateNew(str(stage_path))
    mesh = UsdGeom.Mesh.Define(stage, "/World/Tri")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (float("nan"), 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.GetRootLayer().Save()
    scene = str(scene)
    cases = [("NaN point", ["ldi", str(stage_path), "--res", "16x16", "-o", str(workdir / "a.exr")]),
             ("infinite f-stop", ["reference", scene, "--res", "16x16", "--fstop", "inf", "-o", str(workdir / "b.exr")]),
             ("zero-size image", ["ldi", scene, "--res", "0x16", "-o", str(workdir / "c.exr")])]
    out = []
    for name, argv in cases:
        code, line = _run_cli(argv)
        out.append({"case": name, "exit_code": code, "message": line,
                    "output_written": any((workdir / f).exists() for f in ("a.exr", "b.exr", "c.exr"))})
    return out
