"""Benchmark of the foundation: LDI rays per second and reference render time (DESIGN.md §6).

    python -m tools.bench_foundation [--res 1024x1024] [--spp 16] [--shots a,b] [--json PATH]

For each example shot (authored into a temporary folder) and each shared-asset scene given
with ``--assets``: scene load, the LDI's all-hit ray casting alone (reported as rays per second:
one per pixel and layer found, plus the final misses), the whole LDI render with shading (shadow
rays, dome occlusion rays), and a ground-truth reference at ``--spp`` samples per pixel
(reported as seconds and as samples per second). Each timing is the median of ``--repeat``
runs. Prints a Markdown table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path


def _median_time(fn, repeat: int):
    times, result = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), result


def bench_shot(path: Path, width: int, height: int, spp: int, repeat: int, layers: int) -> dict:
    from planner.effects import resolve_effects
    from planner.ldi import render_ldi
    from tools.reference import render_reference
    from tools.shot import Shot

    from planner.camera import ThinLensCamera
    from planner.raytrace import RayScene

    t_load, shot = _median_time(lambda: Shot.open(path), 1)
    effects = resolve_effects(shot, shot.camera, shot.frame, "auto", "lit")
    snap = shot.snapshot(effects.root_time)
    rs = RayScene(snap)
    cam = ThinLensCamera(snap.camera, width, height)
    origins, dirs = cam.world_rays(*cam.pixel_centres())
    t_hits, hits = _median_time(lambda: rs.all_hits(origins, dirs, layers), repeat)
    # rays cast: one per pixel per layer found, plus the final misses
    cast = width * height + sum(int(h.hit.sum()) for h in hits)
    t_ldi, ldi = _median_time(lambda: render_ldi(snap, width, height, layers, "lit", shot.frame, ray_scene=rs), repeat)
    t_ref, ref = _median_time(
        lambda: render_reference(shot, shot.camera, shot.frame, width, height, spp, effects, "lit", progress=_Quiet()),
        1,
    )
    return {
        "scene": path.stem,
        "triangles": snap.triangle_count,
        "lights": len(snap.lights),
        "effects": ",".join(effects.names) or "none",
        "resolution": [width, height],
        "load_s": t_load,
        "ldi_s": t_ldi,
        "ldi_layers": ldi.layer_count,
        "all_hits_s": t_hits,
        "ldi_rays_per_s": cast / t_hits,
        "ldi_shading_s": t_ldi - t_hits,
        "reference_spp": spp,
        "reference_s": t_ref,
        "reference_samples_per_s": ref.rays / t_ref,
        "reference_ms_per_full_frame_sample": 1000.0 * t_ref / spp,
    }


class _Quiet:
    def step(self, done):
        pass

    def close(self):
        pass


def main(argv=None) -> int:
    import examples

    p = argparse.ArgumentParser(prog="python -m tools.bench_foundation", description=__doc__.splitlines()[0])
    p.add_argument("--res", default="1024x1024")
    p.add_argument("--spp", type=int, default=16)
    p.add_argument("--layers", type=int, default=4)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--shots", default=",".join(sorted(examples.SHOTS)))
    p.add_argument("--assets", nargs="*", default=[], type=Path, help="extra USD scenes to time")
    p.add_argument("--json", type=Path, default=Path("out/bench_foundation.json"))
    args = p.parse_args(argv)
    width, height = (int(v) for v in args.res.lower().split("x"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        paths = [examples.SHOTS[s].author(Path(tmp) / s / f"{s}.usda") for s in args.shots.split(",") if s]
        for path in paths + list(args.assets):
            row = bench_shot(Path(path), width, height, args.spp, args.repeat, args.layers)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    machine = {"cpu_count": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({"machine": machine, "rows": rows}, indent=2))
    print(f"| scene | tris | lights | effects | layers | all-hit rays s | M LDI rays/s | LDI + shading s | "
          f"ref s ({args.spp} spp) | ms / full-frame sample |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['scene']} | {r['triangles']} | {r['lights']} | {r['effects']} | {r['ldi_layers']} | "
            f"{r['all_hits_s']:.2f} | {r['ldi_rays_per_s'] / 1e6:.2f} | {r['ldi_s']:.2f} | {r['reference_s']:.1f} | "
            f"{r['reference_ms_per_full_frame_sample']:.0f} |"
        )
    print(f"machine: {machine}; json: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
