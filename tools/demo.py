"""``make demo``: the main job on the example shots, each against its ground truth.

    python -m tools.demo --out out/demo [--shots a,b] [--res 128x128] [--spp 64] [--backend auto]

For every shot: author it, ``minwarp render`` it (bake + replay, timed per stage), ``minwarp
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


def main(argv=None) -> int:
    import examples

    p = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--shots", default=",".join(sorted(examples.SHOTS)))
    p.add_argument("--res", default="128x128")
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--shading", choices=("lit", "albedo"), default="lit")
    p.add_argument("--backend", choices=("auto", "gl", "cpu"), default="auto")
    args = p.parse_args(argv)

    rows = []
    t_all = time.perf_counter()
    for name in [s for s in args.shots.split(",") if s]:
        if name not in examples.SHOTS:
            print(f"demo: unknown shot {name!r}; choose from {', '.join(sorted(examples.SHOTS))}", file=sys.stderr)
            return 2
        out = args.out / name
        scene = examples.SHOTS[name].author(out / f"{name}.usda")
        common = [str(scene), "--res", args.res, "--shading", args.shading]
        t = time.perf_counter()
        rc = cli.main(["render", *common, "--backend", args.backend, "-o", str(out / "render.exr")])
        t_render = time.perf_counter() - t
        t = time.perf_counter()
        rc = rc or cli.main(["reference", *common, "--spp", str(args.spp), "-o", str(out / "reference.exr")])
        t_ref = time.perf_counter() - t
        if rc:
            print(f"demo: {name} failed with exit code {rc}", file=sys.stderr)
            return rc
        ssim, psnr = image_error(out / "render.exr", out / "reference.exr")
        rows.append({"scene": name, "effects": examples.SHOTS[name].EFFECTS, "render_s": t_render,
                     "reference_s": t_ref, "ssim": ssim, "psnr": psnr})
    (args.out / "demo.json").write_text(json.dumps(rows, indent=2))
    print(f"\nminwarp demo, {args.res}, shading {args.shading}, reference {args.spp} spp "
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
