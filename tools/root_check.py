"""External root end to end (issue 13 item 2): Mitsuba 3 shades the root, minwarp adds the depth of field.

    python -m tools.root_check [--shot garden] [--res 128x128] [--mode gi] [--root-spp 256]
                               [--spp 1024] [--overscan 32] [--out out/root_check] [--json PATH]

1. Mitsuba renders the shot's root at pinhole (the lens centre, the shutter centre) with its
   ``path`` integrator (``--mode``: ``lit`` direct light, ``gi`` three diffuse bounces,
   :mod:`tools.mitsuba`) and its ``aov`` depth (distance along the ray), widened by
   ``--overscan`` pixels a side, written as ``beauty.exr``: display window the frame, data window
   the overscan, channels ``R G B A depth`` (:func:`write_beauty`).
2. ``minwarp render --root beauty.exr --shading <mode>`` adds the shot's depth of field.
3. Mitsuba renders the same shot through its ``thinlens`` sensor: the ground truth.
4. Scores (:func:`tools.quality.ssim_psnr` after one global gain, least squares, as issue 13
   allows) of the external-root render, and for comparison of ``minwarp render`` with its own
   root shading, against the thin-lens image; the seconds of every step.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np


def write_beauty(path, rgba: np.ndarray, depth: np.ndarray, channel: str = "Z", overscan: int = 0,
                 attributes: dict | None = None) -> Path:
    """Write a flat beauty EXR as another renderer would (atomically): ``rgba`` (h, w, 4) float32
    premultiplied, ``depth`` (h, w) in the ``channel`` named (``Z``: depth along the view axis,
    ``depth``: distance along the ray; see :mod:`planner.external_root`); ``overscan`` pixels a
    side beyond the display window (the data window starts at ``-overscan``); ``attributes``:
    header values (a (4, 4) array is written as a matrix, e.g. ``worldToCamera``)."""
    import OpenImageIO as oiio

    from flowschema.atomic import write_atomically
    from flowschema.images import set_attribute, write_images

    pixels = np.ascontiguousarray(np.concatenate([rgba[..., :4], depth[..., None]], axis=-1), np.float32)
    h, w = pixels.shape[:2]
    spec = oiio.ImageSpec(w, h, 5, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A", channel)
    spec.alpha_channel = 3
    spec.x, spec.y = -overscan, -overscan
    spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, w - 2 * overscan, h - 2 * overscan
    spec.attribute("compression", "zip")
    for k, v in (attributes or {}).items():
        set_attribute(spec, k, v)
    return write_atomically(path, lambda tmp: write_images(Path(tmp), [spec], [pixels]))


def mitsuba_root(snapshot, width: int, height: int, spp: int, mode: str = "gi", seed: int = 0,
                 overscan: int = 0, bounces: int = 3, depth_spp: int = 16) -> tuple[np.ndarray, np.ndarray, float]:
    """Mitsuba's pinhole beauty and ``aov`` depth of ``snapshot`` on a ``width x height`` frame
    widened by ``overscan`` pixels a side: ((h, w, 4) premultiplied RGBA, (h, w) distance from the
    pinhole along the ray (0 where nothing was hit), seconds).

    Two things of Mitsuba 3.9's depth AOV are undone here, as an exporter from it would: its
    rays start on the near clipping plane and ``t`` is measured from there (measured: 149.00 for
    a wall 150 units away behind a near clip of 1), so ``near / cos theta`` is added back (theta
    the pixel centre ray's angle to the view axis); and the film averages the depth of all of a
    pixel's samples, misses counting 0, so it is divided by the coverage (alpha) to give the mean
    depth of the samples that hit. The beauty is the ``path`` integrator's at ``spp``; the depth
    (with its coverage) a second render of the ``aov`` integrator at ``depth_spp`` (measured here:
    wrapping ``path`` in ``aov`` costs ~10x per sample in the scalar variant).
    """
    from planner.camera import ThinLensCamera, widen_camera
    from tools.mitsuba import mitsuba, scene_dict

    mi = mitsuba()
    cam = widen_camera(dataclasses.replace(snapshot.camera, f_stop=0.0), width, height, overscan)
    snap = dataclasses.replace(snapshot, camera=cam)
    w, h = width + 2 * overscan, height + 2 * overscan
    t = time.perf_counter()
    beauty = mi.load_dict(scene_dict(snap, w, h, spp, mode, bounces=bounces))
    rgba = np.asarray(mi.render(beauty, seed=seed, spp=spp), np.float32)[..., :4]
    scene = scene_dict(snap, w, h, depth_spp, "lit")  # lit: alpha is the coverage (emitters hidden;
    # with max_depth 1 Mitsuba reports alpha 0 everywhere)
    scene["integrator"] = {"type": "aov", "aovs": "depth:depth", "coverage": scene["integrator"]}
    out = np.asarray(mi.render(mi.load_dict(scene), seed=seed, spp=depth_spp), np.float32)
    seconds = time.perf_counter() - t
    alpha, distance = out[..., 3].astype(np.float64), out[..., 4].astype(np.float64)
    _, d = ThinLensCamera(cam, w, h).camera_rays(*ThinLensCamera(cam, w, h).pixel_centres())
    near = cam.clipping_range[0] / -d[:, 2].reshape(h, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        distance = np.where(alpha > 0.0, distance / alpha + near, 0.0)
    return np.ascontiguousarray(rgba), distance, seconds


def gained(theirs: np.ndarray, ours: np.ndarray) -> tuple[np.ndarray, float]:
    """``theirs`` RGBA with its RGB scaled by the least-squares gain onto ``ours``, and the gain."""
    a, b = ours[..., :3].astype(np.float64), theirs[..., :3].astype(np.float64)
    gain = float((a * b).sum() / max((b * b).sum(), 1e-300))
    return np.concatenate([theirs[..., :3] * gain, theirs[..., 3:]], axis=-1).astype(np.float32), gain


def run_check(shot_name: str, out: Path, res: tuple[int, int], mode: str, root_spp: int, spp: int,
              overscan: int, seed: int = 0) -> dict:
    """One row: the external-root render and minwarp's own against Mitsuba's thin-lens image."""
    import examples
    from flowschema.images import read_rgba
    from planner.effects import resolve_effects
    from tools import cli
    from tools.mitsuba import render_mitsuba
    from tools.quality import ssim_psnr
    from tools.shot import Shot

    width, height = res
    out.mkdir(parents=True, exist_ok=True)
    scene = examples.SHOTS[shot_name].author(out / f"{shot_name}.usda")
    shot = Shot.open(scene)
    effects = resolve_effects(shot, shot.camera, shot.frame, "dof", mode)
    snap = shot.snapshot(effects.root_time)
    row: dict = {"shot": shot_name, "res": f"{width}x{height}", "mode": mode, "root_spp": root_spp,
                 "mitsuba_spp": spp, "overscan": overscan}
    rgba, distance, row["mitsuba_root_s"] = mitsuba_root(snap, width, height, root_spp, mode, seed, overscan)
    beauty = write_beauty(out / "beauty.exr", rgba, distance, "depth", overscan)
    common = [str(scene), "--res", f"{width}x{height}", "--effects", "dof", "--shading", mode, "--backend", "cpu"]
    for name, extra in (("root", ["--root", str(beauty)]), ("own", [])):
        t = time.perf_counter()
        rc = cli.main(["render", *common, *extra, "-o", str(out / f"render_{name}.exr")])
        if rc:
            raise RuntimeError(f"minwarp render ({name}) exited {rc}")
        row[f"{name}_s"] = time.perf_counter() - t
    truth = render_mitsuba(snap, width, height, spp, mode, seed=seed + 1)
    row["mitsuba_thinlens_s"] = truth.seconds
    for name in ("root", "own"):
        ours = read_rgba(out / f"render_{name}.exr")
        theirs, gain = gained(truth.rgba, ours)
        row[f"{name}_ssim"], row[f"{name}_psnr"] = ssim_psnr(ours, theirs)
        row[f"{name}_gain"] = gain
    from flowschema.images import write_exr

    write_exr(out / "mitsuba_thinlens.exr", truth.rgba)
    return row


def main(argv: list[str] | None = None) -> int:
    import examples
    from tools import cli

    parser = argparse.ArgumentParser(prog="python -m tools.root_check", description=__doc__.split("\n\n")[0])
    parser.add_argument("--shot", default="garden", choices=sorted(examples.SHOTS), help="example shot (default garden)")
    parser.add_argument("--res", type=cli._resolution, default=(128, 128), metavar="WxH", help="frame (default 128x128)")
    parser.add_argument("--mode", choices=("lit", "gi"), default="gi", help="shading of both renderers (default gi)")
    parser.add_argument("--root-spp", type=int, default=256, help="Mitsuba spp of the root beauty (default 256)")
    parser.add_argument("--spp", type=int, default=1024, help="Mitsuba spp of the thin-lens truth (default 1024)")
    parser.add_argument("--overscan", type=int, default=32, help="beauty pixels beyond the frame a side (default 32)")
    parser.add_argument("--out", type=Path, default=Path("out/root_check"), metavar="DIR", help="output folder")
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="JSON path (default OUT/root_check.json)")
    args = parser.parse_args(argv)
    if args.root_spp < 1 or args.spp < 1 or args.overscan < 0:
        print("root_check: --root-spp and --spp must be >= 1, --overscan >= 0", file=sys.stderr)
        return 2
    row = run_check(args.shot, args.out, args.res, args.mode, args.root_spp, args.spp, args.overscan)
    print(json.dumps(row, indent=2))
    from flowschema.atomic import write_atomically

    path = args.json or args.out / "root_check.json"
    write_atomically(path, lambda tmp: Path(tmp).write_text(json.dumps(row, indent=2)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
