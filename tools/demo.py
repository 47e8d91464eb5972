"""``make demo``: the main job on the example shots, each against its ground truth.

    python -m tools.demo --out out/demo [--shots a,b] [--passes lit:128x128,albedo:256x256] [--spp 64]
                         [--backend auto]

For every pass (shading and resolution) and shot: author it, ``minwarp render`` it (bake + replay,
timed per stage), render the ground truth with ``minwarp reference --spp SPP`` (seed 0), and
then the competitor a user would otherwise run: the same ray tracer with an independent seed (1)
at 1, 2, 4, ... samples per pixel until it reaches minimal warping's SSIM (at most SPP / 2). The
table prints both methods' times (each a whole command: load, render, write) and both errors
against the ground truth, SSIM (Wang 2004: Gaussian sigma 1.5, sRGB, data range 1) and PSNR,
and the speed-up of minimal warping over ray tracing at equal SSIM (below 1 where ray tracing
wins; marked ``>`` when ray tracing did not reach that SSIM within SPP / 2 samples, so the
factor is a lower bound). Writes the images and a JSON of the table. A ``gi:WxH`` pass shades both
methods with path-traced global illumination (``--shading gi``, :mod:`planner.gi`; the root once,
the ray tracer every sample): paper Table 3's setting, where shading once should pay.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from flowschema.atomic import write_atomically
from planner.shading import SHADING_MODES
from tools import cli


def image_error(test_path: Path, ref_path: Path) -> tuple[float, float]:
    """(SSIM, PSNR dB) of an RGBA EXR against a reference EXR (:func:`tools.quality.ssim_psnr`)."""
    from flowschema.images import read_rgba
    from tools.quality import ssim_psnr

    return ssim_psnr(read_rgba(test_path), read_rgba(ref_path))


#: what ``make demo`` runs: the lit shots at 128 x 128, and geometry and camera alone (albedo) at
#: 256 x 256, where the pixel filter of the reference (which the LDI's one sample per pixel does
#: not have, paper §7) weighs less: at 128 x 128 it caps Dancing Dummies' albedo SSIM near .97
DEFAULT_PASSES = "lit:128x128,albedo:256x256"


def run_pass(shots, out_dir: Path, res: str, shading: str, spp: int, backend: str) -> list[dict] | int:
    """Render, reference and race every shot at ``res`` with ``shading``: the table rows, or an exit code."""
    import examples

    rows = []
    for name in shots:
        out = out_dir / name
        scene = examples.SHOTS[name].author(out / f"{name}.usda")
        common = [str(scene), "--res", res, "--shading", shading]
        t = time.perf_counter()
        rc = cli.main(["render", *common, "--backend", backend, "-o", str(out / "render.exr")])
        t_render = time.perf_counter() - t
        rc = rc or cli.main(["reference", *common, "--spp", str(spp), "-o", str(out / "reference.exr")])
        if rc:
            print(f"demo: {name} failed with exit code {rc}", file=sys.stderr)
            return rc
        ssim, psnr = image_error(out / "render.exr", out / "reference.exr")
        race = _ray_trace_to(ssim, common, out, spp)
        if isinstance(race, int):
            return race
        rows.append({"scene": name, "effects": examples.SHOTS[name].EFFECTS, "res": res, "shading": shading,
                     "render_s": t_render, "ssim": ssim, "psnr": psnr, "reference_spp": spp, **race,
                     "speedup": race["raytrace_s"] / t_render})
    return rows


def _ray_trace_to(target_ssim: float, common: list[str], out: Path, spp: int) -> dict | int:
    """Ray trace with seed 1 at 1, 2, 4, ... spp (at most ``spp // 2``) until SSIM >= ``target_ssim``."""
    n, row = 1, None
    while True:
        path = out / f"raytrace_{n}spp.exr"
        t = time.perf_counter()
        rc = cli.main(["reference", *common, "--spp", str(n), "--seed", "1", "-o", str(path)])
        if rc:
            return rc
        seconds = time.perf_counter() - t
        ssim, psnr = image_error(path, out / "reference.exr")
        row = {"raytrace_spp": n, "raytrace_s": seconds, "raytrace_ssim": ssim, "raytrace_psnr": psnr,
               "raytrace_reached": ssim >= target_ssim}
        if row["raytrace_reached"] or 2 * n > max(spp // 2, 1):
            return row
        n *= 2


def main(argv=None) -> int:
    import examples

    p = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--shots", default=",".join(sorted(examples.DEMO_NAMES)))
    p.add_argument("--passes", default=DEFAULT_PASSES, help="comma list of SHADING:WxH (default %(default)s)")
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--backend", choices=("auto", "gl", "cpu"), default="auto")
    args = p.parse_args(argv)

    shots = [s for s in args.shots.split(",") if s]
    for name in shots:
        if name not in examples.SHOTS:
            print(f"demo: unknown shot {name!r}; choose from {', '.join(sorted(examples.SHOTS))}", file=sys.stderr)
            return 2
    passes = []
    for item in args.passes.split(","):
        shading, _, res = item.partition(":")
        if shading not in SHADING_MODES or "x" not in res:
            print(f"demo: --passes {item!r}: expected lit:WxH, albedo:WxH or gi:WxH", file=sys.stderr)
            return 2
        passes.append((shading, res))
    t_all = time.perf_counter()
    tables = []
    for shading, res in passes:
        rows = run_pass(shots, args.out / f"{shading}_{res}", res, shading, args.spp, args.backend)
        if isinstance(rows, int):
            return rows
        tables.append(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    text = json.dumps([r for t in tables for r in t], indent=2)
    write_atomically(args.out / "demo.json", lambda tmp: tmp.write_text(text))
    for (shading, res), rows in zip(passes, tables):
        print(f"\nminwarp demo, {res}, shading {shading}, errors against the ground truth: ray tracing at "
              f"{args.spp} spp (minwarp = bake + replay, see the lines above for each stage; ray tracing = "
              f"the same tracer, another seed, the fewest spp that reach minwarp's SSIM)")
        print("| scene | effects | minwarp s | SSIM | PSNR dB | ray tracing spp | s | SSIM | PSNR dB | speed-up |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            bound = "" if r["raytrace_reached"] else ">"
            print(f"| {r['scene']} | {r['effects']} | {r['render_s']:.1f} | {r['ssim']:.3f} | {r['psnr']:.1f} | "
                  f"{r['raytrace_spp']} | {r['raytrace_s']:.1f} | {r['raytrace_ssim']:.3f} | "
                  f"{r['raytrace_psnr']:.1f} | {bound}{r['speedup']:.2f}x |")
    print(f"demo: done in {time.perf_counter() - t_all:.1f} s; images in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
