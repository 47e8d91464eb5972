"""The ``minwarp`` command: one function per verb.

Exit codes: 0 success; 1 internal error (a bug: the traceback is shown); 2 a user error (bad
file, prim, attribute or flag: one line ``minwarp: ...`` on stderr, no output file left).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from usd_plugin.errors import EXIT_USER_ERROR, MinwarpError


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USER_ERROR
    try:
        return int(args.func(args) or 0)
    except MinwarpError as err:
        print(f"minwarp: {err}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("minwarp: interrupted", file=sys.stderr)
        return 130


# -- verbs ---------------------------------------------------------------------------------------


def cmd_ldi(args) -> int:
    """Render and shade the root LDI of a shot into a multi-part EXR."""
    from planner.effects import resolve_effects
    from planner.ldi import render_ldi
    from tools.shot import Shot

    out = _output_path(args.output, (".exr",))
    width, height = args.res
    t0 = time.perf_counter()
    shot = Shot.open(args.scene, args.camera, args.frame)
    _print_warnings(shot.scene.warnings)
    effects = resolve_effects(shot, shot.camera, shot.frame, "none", args.shading)
    snap = shot.snapshot(effects.root_time)
    t1 = time.perf_counter()
    ldi = render_ldi(snap, width, height, args.layers, args.shading, shot.frame, str(args.scene), seed=args.seed)
    t2 = time.perf_counter()
    ldi.write_exr(out)
    t3 = time.perf_counter()
    rays = width * height * ldi.layer_count
    print(
        f"wrote {out}: {ldi.layer_count} layers, {width}x{height}, {len(ldi.light_paths)} lights, "
        f"{snap.triangle_count} triangles | load {t1 - t0:.2f} s, LDI {t2 - t1:.2f} s "
        f"({rays / max(t2 - t1, 1e-9) / 1e6:.2f} M layer-rays/s), write {t3 - t2:.2f} s"
    )
    return 0


def cmd_reference(args) -> int:
    """Distribution ray tracing of a shot: the ground truth of every effect."""
    from flowschema.images import preview_path, write_exr, write_png
    from planner.effects import resolve_effects
    from tools.reference import render_reference
    from tools.shot import Shot

    out = _output_path(args.output, (".exr",))
    if args.spp < 1:
        raise MinwarpError(f"--spp {args.spp}: must be >= 1")
    width, height = args.res
    t0 = time.perf_counter()
    shot = Shot.open(args.scene, args.camera, args.frame, args.fstop, args.focus_distance)
    _print_warnings(shot.scene.warnings)
    effects = resolve_effects(shot, shot.camera, shot.frame, args.effects, args.shading)
    for effect, reason in effects.skipped:
        print(f"minwarp: {effect} off: {reason}", file=sys.stderr)
    t1 = time.perf_counter()
    result = render_reference(
        shot, shot.camera, shot.frame, width, height, args.spp, effects, args.shading, args.seed
    )
    meta = {
        "minwarp:effects": ",".join(effects.names) or "none",
        "minwarp:spp": args.spp,
        "minwarp:seed": args.seed,
        "minwarp:shading": args.shading,
        "minwarp:frame": shot.frame,
        "minwarp:camera": shot.camera_at(shot.frame).prim_path,
    }
    write_exr(out, result.rgba, meta)
    write_png(preview_path(out), result.rgba)
    print(
        f"wrote {out} and {preview_path(out).name}: {width}x{height}, {args.spp} spp, effects "
        f"{meta['minwarp:effects']} | load {t1 - t0:.2f} s, trace {result.seconds:.2f} s "
        f"({result.rays / max(result.seconds, 1e-9) / 1e6:.2f} M samples/s, {result.time_steps} time steps)"
    )
    return 0


# -- argument parsing ----------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="minwarp", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(title="commands", metavar="COMMAND")

    ldi = sub.add_parser("ldi", help="render the root layered depth image (multi-part EXR)")
    _shot_args(ldi)
    ldi.add_argument("--layers", type=_positive_int, default=4, help="most LDI layers (default 4)")
    ldi.set_defaults(func=cmd_ldi)

    ref = sub.add_parser("reference", help="distribution ray tracing: the ground truth")
    _shot_args(ref)
    ref.add_argument("--spp", type=int, default=64, help="samples per pixel (default 64)")
    ref.add_argument("--effects", default="auto", help="auto | none | comma list of dof, mb, shadows")
    ref.add_argument("--fstop", type=float, default=None, help="override the camera's fStop (0 = pinhole)")
    ref.add_argument(
        "--focus-distance", type=float, default=None, help="override the camera's focusDistance (scene units)"
    )
    ref.set_defaults(func=cmd_reference)
    return p


def _shot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", type=Path, metavar="SCENE", help="USD stage (.usd, .usda, .usdc, .usdz)")
    p.add_argument("--camera", default=None, metavar="PRIM", help="camera prim path (default: the only one)")
    p.add_argument("--frame", type=float, default=None, help="frame (default: layer's minwarp:frame or start)")
    p.add_argument("--res", type=_resolution, default=(256, 256), metavar="WxH", help="image size (default 256x256)")
    p.add_argument("--shading", choices=("lit", "albedo"), default="lit", help="lit (default) or albedo")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="output file")


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WxH, e.g. 256x256") from None
    if w < 1 or h < 1 or w * h > 1 << 26:
        raise argparse.ArgumentTypeError(f"{text!r}: width and height must be >= 1 and W*H <= 67M")
    return w, h


def _positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text}: must be >= 1")
    return v


def _output_path(path: Path, suffixes: tuple[str, ...]) -> Path:
    if path.suffix.lower() not in suffixes:
        raise MinwarpError(f"-o {path}: expected a {' or '.join(suffixes)} file")
    if path.exists() and path.is_dir():
        raise MinwarpError(f"-o {path}: is a directory")
    return path


def _print_warnings(warnings) -> None:
    for w in warnings:
        print(f"minwarp: warning: {w}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
