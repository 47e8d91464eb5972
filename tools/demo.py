"""``make demo``: author an example shot, render its root LDI and its ground truth, time each step.

    python -m tools.demo --out out/demo [--shot bouncing_cubes] [--res 256x256] [--spp 64]

Prints every file it wrote and how long each step took.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tools import cli


def main(argv=None) -> int:
    import examples

    p = argparse.ArgumentParser(prog="python -m tools.demo", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("out/demo"))
    p.add_argument("--shot", choices=sorted(examples.SHOTS), default="bouncing_cubes")
    p.add_argument("--res", default="256x256")
    p.add_argument("--spp", type=int, default=64)
    args = p.parse_args(argv)

    out = args.out / args.shot
    t0 = time.perf_counter()
    scene = examples.SHOTS[args.shot].author(out / f"{args.shot}.usda")
    print(f"demo: authored {scene} in {time.perf_counter() - t0:.2f} s")
    steps = [
        ("ldi", ["ldi", str(scene), "--res", args.res, "-o", str(out / "ldi.exr")]),
        ("reference", ["reference", str(scene), "--res", args.res, "--spp", str(args.spp), "-o", str(out / "reference.exr")]),
    ]
    for name, argv_step in steps:
        t = time.perf_counter()
        print(f"demo: minwarp {' '.join(argv_step)}", flush=True)
        rc = cli.main(argv_step)
        if rc != 0:
            print(f"demo: step {name} failed with exit code {rc}", file=sys.stderr)
            return rc
        print(f"demo: {name} took {time.perf_counter() - t:.2f} s")
    print(f"demo: done in {time.perf_counter() - t0:.2f} s; outputs in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
