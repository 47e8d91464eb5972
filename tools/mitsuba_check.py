"""Independent check (issue 11 item 6): the shared USD scenes with strong depth of field, rendered
by ``minwarp render``, ``minwarp reference`` and Mitsuba 3 (:mod:`tools.mitsuba`), each of ours
scored against Mitsuba.

    python -m tools.mitsuba_check [--res 256x256] [--spp 1024] [--reference-spp 256] [--scenes a,b]
                                  [--out out/mitsuba_check] [--json PATH]

Every scene of ``../shared/assets/usd`` with a camera (:data:`SCENES`), unlit (``--shading
albedo``: radiance = albedo, so only geometry, camera and textures are compared) with depth of
field alone (``--effects dof``: Mitsuba 3 has no motion blur). A camera's authored fStop and
focusDistance are used; where it has none, the focus is :data:`SCENES`' (StandardShaderBall:
23 cm, where the ball is) or the depth at the image centre, and the fStop is chosen so that the
largest circle of confusion of what the camera sees is :data:`TARGET_BLUR_PX` pixels
(:func:`choose_fstop`). The table gives, per scene, the lens, the largest blur, SSIM / PSNR
(:func:`tools.quality.ssim_psnr`) of ``render`` and ``reference`` against Mitsuba, each command's
seconds, and Mitsuba's own noise floor: SSIM / PSNR of its two half-sample renders (different
seeds) against each other — the full render is ~3 dB cleaner than either half.
Writes the images (``render.exr``, ``reference.exr``, ``mitsuba.exr`` per scene) and a JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tools import cli

ASSETS = Path(__file__).resolve().parents[2] / "shared" / "assets" / "usd"
#: largest circle-of-confusion diameter (pixels) the chosen fStop gives (issue 11: >= 8 px)
TARGET_BLUR_PX = 12.0


@dataclass(frozen=True)
class CheckScene:
    name: str
    path: str  # relative to ASSETS
    focus: float | None = None  # scene units, where the camera has no fStop; None: image centre


SCENES = (
    CheckScene("shaderball", "usd-wg-assets/full_assets/StandardShaderBall/standard_shader_ball_scene.usda", 23.0),
    CheckScene("pyramids", "usd-wg-assets/full_assets/SubdivisionSurfaces/Creases_SpinningPyramids.usda"),
    CheckScene("cube", "usd-wg-assets/test_assets/_common/animated_cube_translation.usda"),
    CheckScene("camera_moving",
               "OpenUSD/pxr/usdImaging/usdImagingGL/testenv/testUsdImagingGLAnimatedCamera/cameraMoving.usda"),
)


def visible_depths(snapshot, width: int, height: int) -> np.ndarray:
    """(n,) float64 camera depths (scene units) of the pinhole hits at pixel centres."""
    import dataclasses

    from planner.camera import ThinLensCamera
    from planner.raytrace import RayScene

    cam = ThinLensCamera(dataclasses.replace(snapshot.camera, f_stop=0.0), width, height)
    o, d = cam.world_rays(*cam.pixel_centres())
    t_near, t_far = cam.clip_distances(d)
    hits = RayScene(snapshot).intersect(o, d, t_far, t_near)
    forward = -(d @ snapshot.camera.world_from_camera[:3, :3])[:, 2]
    return (hits.t * forward)[hits.hit]


def blur_px(camera, depth: np.ndarray, width: int) -> np.ndarray:
    """Circle-of-confusion diameter (pixels) at camera depths ``depth`` (scene units) of the thin
    lens minwarp and Mitsuba share (a lens point moves a point at depth z by ``(1 - d / z)`` of
    its offset on the focal plane at d, seen at film scale ``f / d``): ``2 R f |z - d| / (z d)``
    on the film, times ``width / horizontalAperture``."""
    f, d = camera.focal_length, camera.focus_distance
    coc = 2.0 * camera.lens_radius * f * np.abs(depth - d) / (depth * d)
    return coc * width / camera.horizontal_aperture


def choose_fstop(camera, depth: np.ndarray, width: int, focus: float, target_px: float = TARGET_BLUR_PX) -> float:
    """The fStop whose largest blur over ``depth`` is ``target_px`` pixels when focused at ``focus``."""
    f = camera.focal_length  # blur_px with 2 R = f / fStop, solved for fStop
    k = float(np.max(np.abs(depth - focus) / depth)) * f / focus
    return f * k * width / camera.horizontal_aperture / target_px


def lens_for(scene: CheckScene, width: int, height: int) -> tuple[float | None, float | None, float, str]:
    """(--fstop, --focus-distance or None for the authored ones, largest blur px, 'authored' | 'chosen')."""
    import dataclasses

    from tools.shot import Shot

    shot = Shot.open(ASSETS / scene.path)
    snap = shot.snapshot(shot.frame)
    cam = snap.camera
    depth = visible_depths(snap, width, height)
    if depth.size == 0:  # smaller than a pixel: the depth of its bounds' centre
        centre = cam.camera_from_world @ np.append(0.5 * np.add(*snap.bounds()), 1.0)
        depth = np.array([max(-centre[2], 1e-9)])
    if cam.f_stop > 0.0 and cam.focus_distance > 0.0:
        return None, None, float(blur_px(cam, depth, width).max()), "authored"
    if scene.focus is not None:
        focus = scene.focus
    else:
        centre = visible_depths(dataclasses.replace(snap, camera=cam), 9, 9)
        focus = float(np.median(centre if centre.size else depth))
    fstop = choose_fstop(cam, depth, width, focus)
    lensed = dataclasses.replace(cam, f_stop=fstop, focus_distance=focus)
    return fstop, focus, float(blur_px(lensed, depth, width).max()), "chosen"


def check_scene(scene: CheckScene, out: Path, res: tuple[int, int], spp: int, ref_spp: int) -> dict:
    """One table row: render, reference and Mitsuba of ``scene``, scored against Mitsuba."""
    from flowschema.images import read_rgba
    from gpu.outputs import write_outputs
    from flowschema.plan import OutputSpec
    from planner.effects import resolve_effects
    from tools.mitsuba import render_mitsuba
    from tools.quality import ssim_psnr
    from tools.shot import Shot

    width, height = res
    fstop, focus, blur, lens = lens_for(scene, width, height)
    out.mkdir(parents=True, exist_ok=True)
    common = [str(ASSETS / scene.path), "--res", f"{width}x{height}", "--shading", "albedo", "--effects", "dof"]
    if fstop is not None:
        common += ["--fstop", f"{fstop:.6g}", "--focus-distance", f"{focus:.6g}"]
    seconds = {}
    for verb, extra in (("render", []), ("reference", ["--spp", str(ref_spp)])):
        t = time.perf_counter()
        rc = cli.main([verb, *common, *extra, "-o", str(out / f"{verb}.exr")])
        if rc:
            raise RuntimeError(f"minwarp {verb} {scene.name} exited {rc}")
        seconds[verb] = time.perf_counter() - t
    shot = Shot.open(ASSETS / scene.path, fstop=fstop, focus_distance=focus)
    effects = resolve_effects(shot, shot.camera, shot.frame, "dof", "albedo")
    snap = shot.snapshot(effects.root_time)
    half = max(1, spp // 2)
    a = render_mitsuba(snap, width, height, half, "albedo", seed=0)
    b = render_mitsuba(snap, width, height, half, "albedo", seed=1)
    mitsuba = 0.5 * (a.rgba + b.rgba)
    write_outputs(out / "mitsuba.exr", {"beauty": mitsuba}, (OutputSpec("beauty", "single"),),
                  {"minwarp:spp": 2 * half, "minwarp:renderer": "mitsuba3 " + _mitsuba_version()}, premultiplied=True)
    row = {"scene": scene.name, "res": f"{width}x{height}", "lens": lens,
           "fstop": shot.camera_at(shot.frame).f_stop, "focus": shot.camera_at(shot.frame).focus_distance,
           "blur_px": blur, "mitsuba_spp": 2 * half, "reference_spp": ref_spp,
           "mitsuba_s": a.seconds + b.seconds, "warnings": list(a.warnings)}
    for verb in ("render", "reference"):
        ssim, psnr = ssim_psnr(read_rgba(out / f"{verb}.exr"), mitsuba)
        row.update({f"{verb}_ssim": ssim, f"{verb}_psnr": psnr, f"{verb}_s": seconds[verb]})
    row["mitsuba_self_ssim"], row["mitsuba_self_psnr"] = ssim_psnr(a.rgba, b.rgba)
    return row


def _mitsuba_version() -> str:
    import mitsuba

    return mitsuba.__version__


def format_table(rows: list[dict]) -> str:
    head = (f"{'scene':14} {'lens':8} {'fStop':>6} {'focus':>8} {'blur px':>7} | {'render SSIM':>11} {'dB':>5} "
            f"{'s':>6} | {'reference SSIM':>14} {'dB':>5} {'s':>6} | {'Mitsuba spp':>11} {'s':>6} {'self dB':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['scene']:14} {r['lens']:8} {r['fstop']:6.3g} {r['focus']:8.4g} {r['blur_px']:7.1f} | "
            f"{r['render_ssim']:11.4f} {r['render_psnr']:5.1f} {r['render_s']:6.1f} | "
            f"{r['reference_ssim']:14.4f} {r['reference_psnr']:5.1f} {r['reference_s']:6.1f} | "
            f"{r['mitsuba_spp']:11d} {r['mitsuba_s']:6.1f} {r['mitsuba_self_psnr']:7.1f}"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.mitsuba_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("--res", type=cli._resolution, default=(256, 256), metavar="WxH", help="image size (default 256x256)")
    parser.add_argument("--spp", type=int, default=1024, help="Mitsuba samples per pixel (default 1024)")
    parser.add_argument("--reference-spp", type=int, default=256, help="minwarp reference spp (default 256)")
    parser.add_argument("--scenes", default=",".join(s.name for s in SCENES),
                        help=f"comma list of {', '.join(s.name for s in SCENES)} (default all)")
    parser.add_argument("--out", type=Path, default=Path("out/mitsuba_check"), metavar="DIR", help="output folder")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="JSON path (default OUT/check.json)")
    args = parser.parse_args(argv)
    by_name = {s.name: s for s in SCENES}
    names = [n for n in args.scenes.split(",") if n]
    unknown = [n for n in names if n not in by_name]
    if unknown or args.spp < 2 or args.reference_spp < 1:
        what = f"--scenes {','.join(unknown)}: not one of {', '.join(by_name)}" if unknown else "--spp must be >= 2, --reference-spp >= 1"
        print(f"mitsuba_check: {what}", file=sys.stderr)
        return 2
    if not ASSETS.is_dir():
        print(f"mitsuba_check: {ASSETS}: the shared assets are missing", file=sys.stderr)
        return 2
    rows = [check_scene(by_name[n], args.out / n, args.res, args.spp, args.reference_spp) for n in names]
    print(format_table(rows))
    from flowschema.atomic import write_atomically

    path = args.json or args.out / "check.json"
    write_atomically(path, lambda tmp: Path(tmp).write_text(json.dumps(rows, indent=2)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
