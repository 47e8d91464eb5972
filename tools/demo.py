"""``make demo``: the main job on the example shots, each against its ground truth.

    python -m tools.demo --out out/demo [--shots a,b] [--passes lit:128x128,albedo:256x256] [--spp 64]
                         [--backend auto]

For every pass (shading and resolution) and shot: author it, ``minwarp render`` it (bake + replay, timed per stage), ``minwarp
reference`` it, and print SSIM (Wang 2004: Gaussian sigma 1.5, sRGB, data range 1) and PSNR of
the render against the reference, with the times. Writes the images and a JSON of the table.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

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
    """Render and reference every shot at ``res`` with ``shading``: the table rows, or an exit code."""
    import examples

    rows = []
    for name in shots:
        out = out_dir / name
        scene = examples.SHOTS[name].author(out / f"{name}.usda")
        common = [str(scene), "--res", res, "--shading", shading]
        t = time.perf_counter()
        rc = cli.main(["render", *common, "--backend", backend, "-o", str(out / "render.exr")])
        t_render = time.perf_counter() - t
        t = time.perf_counter()
        rc = rc or cli.main(["reference", *common, "--spp", str(spp), "-o", str(out / "reference.exr")])
        t_ref = time.perf_counter() - t
        if rc:
            print(f"demo: {name} failed with exit code {rc}", file=sys.stderr)
            return rc
        ssim, psnr = image_error(out / "render.exr", out / "reference.exr")
        rows.append({"scene": name, "effects": examples.SHOTS[name].EFFECTS, "res": res, "shading": shading,
                     "render_s": t_render, "reference_s": t_ref, "ssim": ssim, "psnr": psnr})
    return rows


def main(argv=None) -> int:
    import examples

    p = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--shots", default=",".join(sorted(examples.SHOTS)))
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
        if shading not in ("lit", "albedo") or "x" not in res:
            print(f"demo: --passes {item!r}: expected lit:WxH or albedo:WxH", file=sys.stderr)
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
    (args.out / "demo.json").write_text(json.dumps([r for t in tables for r in t], indent=2))
    for (shading, res), rows in zip(passes, tables):
        print(f"\nminwarp demo, {res}, shading {shading}, reference {args.spp} spp "
              f"(render = bake + replay, see the lines above for each stage)")
        print("| scene | effects | render s | reference s | SSIM | PSNR dB |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['scene']} | {r['effects']} | {r['render_s']:.1f} | {r['reference_s']:.1f} | "
                  f"{r['ssim']:.3f} | {r['psnr']:.1f} |")
    print(f"demo: done in {time.perf_counter() - t_all:.1f} s; images in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
