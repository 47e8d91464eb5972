"""The ``minwarp`` command: one function per verb.

Exit codes: 0 success; 1 internal error (a bug: the traceback is shown); 2 a user error (bad
file, prim, attribute or flag) or the environment's (a full disk, a read-only folder, too little
memory): one line ``minwarp: ...`` on stderr, no output file left; 3 some frames of a
``--frames`` range failed (the others were written, :mod:`tools.farm.run`); 130 interrupted
(SIGINT), 143 terminated (SIGTERM: a farm's cancel; nothing half-written is left); 141 the
reader of standard output went away (``minwarp info plan.usdc | head -1``).
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args, extra = parser.parse_known_args(argv)
    if extra and getattr(args, "verb", None) != "farm":
        parser.parse_args(argv)  # the usual usage error (exit 2) for an unknown flag
    args.extra = extra
    # imported after parsing, so that --help and usage errors never load USD (usd_plugin imports pxr)
    global EXIT_USER_ERROR, MinwarpError
    from usd_plugin.errors import EXIT_USER_ERROR, MinwarpError
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USER_ERROR
    _set_verbosity(args)
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        return _run(args)
    except MinwarpError as err:
        print(f"minwarp: {err}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("minwarp: interrupted", file=sys.stderr)
        return 130
    except Terminated:
        print("minwarp: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    except BrokenPipeError:
        _drop_stdout()
        return EXIT_BROKEN_PIPE
    except OSError as err:  # the environment's fault (permissions, a full disk, a vanished folder)
        where = f"{err.filename}: " if err.filename else ""
        print(f"minwarp: {where}{err.strerror or err}", file=sys.stderr)
        return EXIT_USER_ERROR
    except MemoryError:
        print("minwarp: out of memory: lower --res, --layers or --pilots, or free memory", file=sys.stderr)
        return EXIT_USER_ERROR
    finally:
        signal.signal(signal.SIGTERM, previous)


EXIT_BROKEN_PIPE = 141
EXIT_TERMINATED = 128 + signal.SIGTERM


class Terminated(BaseException):
    """SIGTERM arrived (a farm cancelling the task): unwinds like KeyboardInterrupt, so the writes
    in flight remove their temporaries (:mod:`flowschema.atomic`) and nothing half-written stays."""


def _terminate(signum, frame) -> None:
    raise Terminated()


#: -q: only warnings and errors; default: one summary line per file written; -v: progress lines from
#: the first second of every stage
VERBOSITY = 1


def _set_verbosity(args) -> None:
    global VERBOSITY
    VERBOSITY = 1 + int(getattr(args, "verbose", 0) or 0) - int(getattr(args, "quiet", 0) or 0)
    if VERBOSITY >= 2:
        import planner.progress

        planner.progress.QUIET_SECONDS = 0.0


def _say(message: str) -> None:
    """A result line on stdout (``wrote ...``), silenced by ``-q``."""
    if VERBOSITY >= 1:
        print(message, flush=True)


def _run(args) -> int:
    """The verb, inside :func:`usd_plugin.loading.strict_loading` when ``--strict`` was given (every
    stage it opens then refuses missing sublayers, references, payloads and textures), over the
    ``--frames`` range when given (:mod:`tools.farm.run`), with progress shown as ``--progress``
    says (:mod:`tools.farm.report`)."""
    if hasattr(args, "render_settings"):
        _strict(args, lambda: _apply_render_settings(args))
    if not hasattr(args, "progress"):  # plan, info, bench, farm, view: plain progress lines
        return _strict(args, lambda: int(args.func(args) or 0))
    from tools.farm.report import Reporter, resolve_mode
    from tools.farm.run import run_frames

    from flowschema.frames import parse_frames

    mode = "none" if VERBOSITY < 1 else resolve_mode(args.progress)
    frames = parse_frames(args.frames) if args.frames else None
    reporter = Reporter(mode, args.verb, len(frames) if frames else 1)
    if frames:
        return _strict(args, lambda: run_frames(args, frames, args.func, say=_say, reporter=reporter))

    def one() -> int:
        with reporter.watch():
            rc = int(args.func(args) or 0)
        reporter.finished()
        return rc

    return _strict(args, one)


DEFAULT_RESOLUTION = (256, 256)


def _apply_render_settings(args) -> int:
    """``--res`` and ``--camera`` from the stage's RenderSettings where the command line leaves
    them (:mod:`usd_plugin.render_settings`); ``--res`` falls back to :data:`DEFAULT_RESOLUTION`."""
    if args.res is not None and args.camera is not None and args.render_settings is None:
        return 0
    from usd_plugin.loading import open_stage
    from usd_plugin.render_settings import read_render_settings

    stage, _ = open_stage(args.scene)
    found = read_render_settings(stage, args.render_settings)
    if found is not None:
        used = []
        if args.res is None:
            args.res = found.resolution
            used.append(f"{found.resolution[0]}x{found.resolution[1]}")
        if args.camera is None and found.camera:
            args.camera = found.camera
            used.append(f"camera {found.camera}")
        if used:
            _err(f"minwarp: {' and '.join(used)} from {found.path}")
    if args.res is None:
        args.res = DEFAULT_RESOLUTION
    return 0


def _strict(args, work) -> int:
    if not getattr(args, "strict", False):
        return work()
    from usd_plugin.loading import strict_loading

    with strict_loading():
        return work()


def _drop_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    import os

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


# -- verbs ---------------------------------------------------------------------------------------


def cmd_ldi(args) -> int:
    """Render and shade the root LDI of a shot into a multi-part EXR."""
    from planner.effects import resolve_effects
    from planner.ldi import render_ldi
    from tools.shot import Shot

    out = _output_path(args.output, (".exr",))
    width, height = args.res
    _check_memory(args.res, args.layers)
    beauty = _root_image(args)  # a bad --root fails before the stage is loaded
    t0 = time.perf_counter()
    shot = Shot.open(args.scene, args.camera, args.frame)
    _print_warnings(shot.scene.warnings)
    effects = resolve_effects(shot, shot.camera, shot.frame, "none", args.shading)
    snap = shot.snapshot(effects.root_time)
    t1 = time.perf_counter()
    root = None
    if beauty is not None:
        from planner.external_root import place_root

        root = place_root(beauty, snap.camera, width, height)
    ldi = render_ldi(snap, width, height, args.layers, args.shading, shot.frame, str(args.scene), seed=args.seed,
                     gi=_gi_settings(args), spp=args.ldi_spp, root=root)
    t2 = time.perf_counter()
    if root is not None:
        from planner.external_root import RootReport

        _err(f"minwarp: {RootReport(**ldi.extra['root']).message()}")
    ldi.write_exr(out)
    t3 = time.perf_counter()
    rays = width * height * ldi.layer_count
    _say(
        f"wrote {out}: {ldi.layer_count} layers, {width}x{height}, {len(ldi.light_paths)} lights, "
        f"{snap.triangle_count} triangles | load {t1 - t0:.2f} s, LDI {t2 - t1:.2f} s "
        f"({rays / max(t2 - t1, 1e-9) / 1e6:.2f} M layer-rays/s), write {t3 - t2:.2f} s"
    )
    return 0


def _root_image(args):
    """``--root`` of ``minwarp ldi`` read and checked (:func:`planner.external_root.read_root`), or None."""
    if args.root is None:
        return None
    from planner.external_root import read_root

    if args.ldi_spp != 1:
        raise MinwarpError(f"--root {args.root}: needs --ldi-spp 1 (the beauty has one colour per pixel)")
    return read_root(args.root)


def cmd_reference(args) -> int:
    """Distribution ray tracing of a shot: the ground truth of every effect."""
    from flowschema.images import preview_path
    from flowschema.plan import OutputSpec
    from gpu.outputs import write_outputs
    from planner.effects import resolve_effects
    from tools.reference import check_reference_options, render_reference
    from tools.shot import Shot

    out = _output_path(args.output, (".exr",))
    if args.spp < 1:
        raise MinwarpError(f"--spp {args.spp}: must be >= 1")
    width, height = args.res
    view = (0.0, 0.0) if args.view is None else (_reference_numbers("--view", args.view, (1, 2)) + (0.0,))[:2]
    window = (-1.0, 1.0) if args.time_window is None else _reference_numbers("--time-window", args.time_window, (2,))
    time_filter = args.shutter or "box"
    if args.frame_tent is not None:
        if args.shutter == "box":
            raise MinwarpError(f"--frame-tent {args.frame_tent}: needs --shutter tent (or no --shutter)")
        time_filter = ("tent",) + _reference_numbers("--frame-tent", args.frame_tent, (2,))
    check_reference_options(view, args.baseline, window, time_filter)  # before loading the shot
    if args.shading_spp is not None:
        raise MinwarpError(f"--shading-spp {args.shading_spp}: the reference traces one GI path per sample; raise --spp")
    gi = _gi_settings(args)
    t0 = time.perf_counter()
    shot = Shot.open(args.scene, args.camera, args.frame, args.fstop, args.focus_distance)
    _print_warnings(shot.scene.warnings)
    effects = resolve_effects(shot, shot.camera, shot.frame, args.effects, args.shading)
    for effect, reason in effects.skipped:
        _err(f"minwarp: {effect} off: {reason}")
    t1 = time.perf_counter()
    result = render_reference(
        shot, shot.camera, shot.frame, width, height, args.spp, effects, args.shading, args.seed,
        view=view, baseline=args.baseline, time_window=window, time_filter=time_filter, gi=gi,
        photons=args.photons, wavelength_bins=args.wavelength_bins,
    )
    meta = {
        "minwarp:effects": ",".join(effects.names) or "none",
        "minwarp:spp": args.spp,
        "minwarp:seed": args.seed,
        "minwarp:shading": args.shading,
        **({"minwarp:bounces": gi.bounces} if args.shading == "gi" else {}),
        "minwarp:frame": shot.frame,
        "minwarp:camera": shot.camera_at(shot.frame).prim_path,
    }
    if args.view is not None:
        meta["minwarp:view"] = list(view)
    if args.baseline is not None:
        meta["minwarp:baseline"] = args.baseline
    if args.time_window is not None:
        meta["minwarp:time_window"] = list(window)
    if time_filter != "box":
        meta["minwarp:shutter"] = list(time_filter) if isinstance(time_filter, tuple) else time_filter
    write_outputs(out, {"beauty": result.rgba}, (OutputSpec("beauty", "single"),), meta, premultiplied=True,
                  shot_frame=_whole(shot.frame))
    _say(
        f"wrote {out} and {preview_path(out).name}: {width}x{height}, {args.spp} spp, effects "
        f"{meta['minwarp:effects']} | load {t1 - t0:.2f} s, trace {result.seconds:.2f} s "
        f"({result.rays / max(result.seconds, 1e-9) / 1e6:.2f} M samples/s, {result.time_steps} time steps)"
    )
    return 0


def _whole(frame) -> int | None:
    """``frame`` as an int when it is a whole number (files are numbered by whole frames), else None."""
    return int(frame) if frame is not None and float(frame).is_integer() else None


def _reference_numbers(flag: str, text: str, counts: tuple[int, ...]) -> tuple[float, ...]:
    """``minwarp reference``'s comma lists of numbers (``--view U[,V]``, ``--time-window T0,T1``, ...)."""
    import math

    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) not in counts or not all(math.isfinite(v) for v in values):
        want = {"--view": "U or U,V", "--time-window": "T0,T1", "--frame-tent": "C,H", "--intrinsics": "FX,FY,CX,CY",
                "--camera-motion": "TX,TY,TZ or TX,TY,TZ,RX,RY,RZ"}[flag]
        raise MinwarpError(f"{flag} {text}: expected {want} (finite numbers)")
    return values


def cmd_flow(args) -> int:
    """Root LDI + distribution-flow model (pilots, RBF), written as a plan layer with EXR side-cars."""
    from flowschema import usd_io
    from tools.bake import BakeSettings, build_flow

    out = _output_path(args.output, (".usdc", ".usda", ".usd", ".usdz"))
    _check_memory(args.res, args.layers, args.pilots)
    settings = BakeSettings(
        camera=args.camera, frame=args.frame, res=args.res, effects=args.effects, pilots=args.pilots,
        layers=args.layers, fstop=args.fstop, focus_distance=args.focus_distance, shading=args.shading,
        seed=args.seed, baseline=args.baseline, precision=args.precision, gi=_gi_settings(args),
        ldi_spp=args.ldi_spp, root=args.root, photons=args.photons,
    )
    _, _, domain, ldi, model, seconds = build_flow(args.scene, settings, args.views, log=_err)
    t = time.perf_counter()
    usd_io.write_flow(out, ldi, model, args.scene, precision=args.precision)
    seconds["write"] = time.perf_counter() - t
    n_shadow = sum(src.startswith("shadow") for src in model.layer_sources)
    _say(
        f"wrote {out}: domain [{', '.join(domain.names) or 'none'}], {model.n_pilots} pilots, "
        f"{ldi.layer_count} LDI layers + {n_shadow} shadow layers, cond {model.condition_number:.2e} "
        f"(a = {model.kernel_scale:g}) | " + ", ".join(f"{k} {v:.2f} s" for k, v in seconds.items())
    )
    return 0


def cmd_plan(args) -> int:
    """Plan the minimal warps of a flow file: samples, tree, stack, tiles, aggregation."""
    import os

    from flowschema import usd_io
    from planner.plan import DEFAULT_MAX_SAMPLES, make_plan

    out = _output_path(args.output, (".usdc", ".usda", ".usd", ".usdz"))
    max_samples = DEFAULT_MAX_SAMPLES if args.max_samples is None else args.max_samples
    if max_samples < 1:
        raise MinwarpError(f"--max-samples {max_samples}: must be >= 1")
    t0 = time.perf_counter()
    usd_io.probe_layer(args.flow)
    ldi, flow, meta = usd_io.read_flow(args.flow)
    t1 = time.perf_counter()
    plan = make_plan(
        flow, p=args.p, tile=args.tile, clusters=args.clusters, outputs=args.outputs,
        max_samples=max_samples, raise_p=args.raise_p, seed=args.seed, shutter=args.shutter,
        tolerance=args.tolerance,
    )
    t2 = time.perf_counter()
    usd_io.write_plan(out, ldi, flow, plan, meta["scene_path"], precision=meta["precision"])
    t3 = time.perf_counter()
    stages = ", ".join(f"{k} {v:.3f}" for k, v in plan.planning_seconds.items())
    size = sum(os.path.getsize(f) for f in out.parent.glob(out.stem + ".*") if f.is_file())
    _say(
        f"wrote {out}: n_s {plan.n_samples}, b [{', '.join(f'{v:.2f}' for v in plan.b)}] at p {plan.p:g}, "
        f"tree depth {plan.tree_depth}, stack {plan.max_stack_depth}, {plan.cluster_bounds.shape[0]} clusters, "
        f"{100 * plan.skipped_tile_fraction:.1f} % tiles skipped, outputs {', '.join(o.name for o in plan.outputs)}, "
        f"{size / 1e6:.2f} MB | read {t1 - t0:.2f} s, plan {t2 - t1:.2f} s ({stages}), write {t3 - t2:.2f} s"
    )
    return 0


def _bake_settings(args):
    from tools.bake import BakeSettings

    return BakeSettings(
        camera=args.camera, frame=args.frame, res=args.res, effects=args.effects, outputs=args.outputs, p=args.p,
        pilots=args.pilots, layers=args.layers, fstop=args.fstop, focus_distance=args.focus_distance,
        shading=args.shading, seed=args.seed, tile=args.tile, clusters=args.clusters, shutter=args.shutter,
        max_samples=args.max_samples, raise_p=args.raise_p, baseline=args.baseline, precision=args.precision,
        gi=_gi_settings(args),
        tolerance=args.tolerance,
        ldi_spp=args.ldi_spp, root=getattr(args, "root", None), photons=getattr(args, "photons", 1 << 20),
    )


def _gi_settings(args):
    """``--bounces`` / ``--shading-spp`` as :class:`planner.gi.GiSettings` (checked; None unless --shading gi)."""
    from planner.gi import GiSettings

    if args.shading != "gi":
        given = [f for f, v in (("--bounces", args.bounces), ("--shading-spp", args.shading_spp)) if v is not None]
        if given:
            raise MinwarpError(f"{given[0]} {getattr(args, given[0][2:].replace('-', '_'))}: needs --shading gi")
        return None
    return GiSettings(GiSettings.bounces if args.bounces is None else args.bounces,
                      GiSettings.spp if args.shading_spp is None else args.shading_spp).check()


def cmd_bake(args) -> int:
    """LDI, flow model and plan in one go, written beside the untouched scene."""
    from tools.bake import bake

    out = _output_path(args.output, (".usdc", ".usda", ".usd", ".usdz"))
    _check_memory(args.res, args.layers, args.pilots)
    bake(args.scene, out, _bake_settings(args), log=_log)
    return 0


def cmd_replay(args) -> int:
    """Execute a plan file and write its outputs (EXR + PNG previews)."""
    from tools.bake import replay

    from flowschema.usd_io import probe_layer

    out = _output_path(args.output, (".exr",))
    probe_layer(args.plan)
    if args.part is not None:  # one part of the frame, for minwarp merge (tools.farm.parts)
        from tools.farm.parts import replay_part

        replay_part(args.plan, out, args.part, args.backend, args.progressive, log=_log, frame=args.frame,
                    tolerance=args.replay_tolerance)
        return 0
    replay(args.plan, out, args.backend, args.progressive, log=_log, tolerance=args.replay_tolerance, frame=args.frame)
    return 0


def cmd_merge(args) -> int:
    """Sum the parts of a frame (replay --part I/N) into the outputs replay writes (tools.farm.parts)."""
    from tools.farm.parts import merge

    merge(args.parts, _output_path(args.output, (".exr",)), log=_log, frame=args.frame)
    return 0


def cmd_render(args) -> int:
    """bake + replay: the main job. The plan is kept beside the output (``out.plan.usdc``; with a
    frame token and a frame, numbered as the images: ``shot.####.exr`` → ``shot.0012.plan.usdc``)."""
    from flowschema.frames import frame_path, frame_token
    from tools.bake import bake, replay

    out = _output_path(args.output, (".exr",))
    _check_memory(args.res, args.layers, args.pilots)
    stem = out.stem
    if frame_token(stem) is not None:
        if args.frame is not None and float(args.frame).is_integer():
            stem = frame_path(stem, int(args.frame)).name
        else:
            m = frame_token(stem)
            stem = (stem[: m.start()] + stem[m.end():]).replace("..", ".").strip("._-")
    plan_path = out.with_name(stem + ".plan.usdc")
    t = time.perf_counter()
    bake(args.scene, plan_path, _bake_settings(args), log=_log)
    replay(plan_path, out, args.backend, args.progressive, log=_log)  # the plan's tolerance
    _log(f"render: {out} in {time.perf_counter() - t:.2f} s")
    return 0


def _estimate_frame(scene: Path, frame: int, bake_args: list[str], res: tuple[int, int]) -> dict:
    """``farm template --parts auto``: bake ``frame`` at the pre-plan's resolution into a temporary
    folder and estimate its full-resolution replay (:func:`tools.farm.openjd.estimate_replay_seconds`)."""
    import tempfile

    from tools.farm import openjd

    global VERBOSITY
    args, lo = openjd.pre_plan(bake_args, res)
    budget = next((int(args[i + 1]) for i, a in enumerate(args[:-1]) if a == "--max-samples"), None)
    with tempfile.TemporaryDirectory(prefix="minwarp-preplan-") as tmp:
        out = Path(tmp) / "pre.usdc"
        verbosity = VERBOSITY  # the quiet bake must not silence this command
        try:
            rc = main(["bake", str(scene), "--frame", str(frame), *args, "--res", f"{lo[0]}x{lo[1]}", "-q",
                       "-o", str(out)])
        finally:
            VERBOSITY = verbosity
        if rc != 0:
            raise MinwarpError(f"farm template --parts auto: the pre-plan of frame {frame} failed (exit {rc})")
        return openjd.estimate_replay_seconds(out, res, budget)


def _depth_range(depth) -> list[float]:
    return [float(depth.min()), float(depth.max())] if depth.size else [0.0, 0.0]


def _log(message: str) -> None:
    """Result lines on stdout (silenced by ``-q``); ``minwarp: ...`` warnings and notes on stderr."""
    if message.startswith("minwarp:"):
        if VERBOSITY >= 1 or "warning" in message:
            print(message, file=sys.stderr, flush=True)
    else:
        _say(message)


def _err(message: str) -> None:
    """Notes on stderr (``flow``'s stage lines); under ``-q`` only warnings."""
    if VERBOSITY >= 1 or "warning" in message:
        print(message, file=sys.stderr, flush=True)


def cmd_info(args) -> int:
    """What a minwarp file holds (plan / flow layer, or LDI EXR), as text or JSON."""
    import json

    data = describe_file(args.file)
    if args.json:
        print(json.dumps(data, indent=2, sort_keys=True))
        return 0
    for key in sorted(data):
        value = data[key]
        if isinstance(value, list) and value and isinstance(value[0], dict):
            print(f"{key}:")
            for item in value:
                print("  - " + ", ".join(f"{k}={v}" for k, v in item.items()))
        elif isinstance(value, list) and value and all(isinstance(v, str) for v in value):
            print(f"{key}:")
            for item in value:
                print(f"  - {item}")
        else:
            print(f"{key}: {value}")
    return 0


def cmd_farm(args) -> int:
    """``farm template``: an OpenJD job (bake, then replay) over a frame range (tools.farm.openjd)."""
    from flowschema.frames import parse_frames
    from tools.farm import openjd

    frames = parse_frames(args.frames)
    if args.chunk < 1:
        raise MinwarpError(f"--chunk {args.chunk}: must be >= 1")
    if args.parts != "auto" and (not args.parts.isdigit() or int(args.parts) < 1):
        raise MinwarpError(f"--parts {args.parts}: expected a whole number >= 1 or auto")
    if not args.split_above > 0:
        raise MinwarpError(f"--split-above {args.split_above}: must be > 0 seconds")
    replay_flags = {"--backend": 1, "--progressive": 1}
    bake_args, replay_args, extra = [], [], list(args.extra)
    while extra:
        flag = extra.pop(0)
        key = flag.split("=", 1)[0]
        if key in replay_flags:
            replay_args.append(flag)
            if "=" not in flag and extra:
                replay_args.append(extra.pop(0))
        else:
            bake_args.append(flag)
    for verb, flags in (("bake", [str(args.scene), *bake_args, "-o", "x.usdc"]), ("replay", ["x.usdc", *replay_args, "-o", "x.exr"])):
        try:
            _parser().parse_args([verb, *flags])
        except SystemExit:
            raise MinwarpError(f"farm template: the {verb} flags {' '.join(flags[1:-2]) or '(none)'} are not valid "
                               f"(see minwarp {verb} --help)") from None
    for flag in ("--frames", "--frame", "-o", "--output", "--progress", "--skip-existing"):
        if any(a.split("=", 1)[0] == flag for a in bake_args + replay_args):
            raise MinwarpError(f"farm template: {flag} is set by the job itself")
    if not args.scene.is_file():
        raise MinwarpError(f"{args.scene}: no such file")
    out_dir = args.out_dir or args.output.parent / "out"
    parts = 1 if args.parts == "auto" else int(args.parts)
    if args.parts == "auto":  # a pre-plan of the first frame at low resolution (tools.farm.openjd)
        res = next((bake_args[i + 1] for i, a in enumerate(bake_args[:-1]) if a == "--res"), None)
        res = _resolution(res) if res else DEFAULT_RESOLUTION
        est = _estimate_frame(args.scene, frames[0], bake_args, res)
        parts = openjd.auto_parts(est["seconds"], args.split_above)
        _log(f"minwarp: farm template: frame {frames[0]} is predicted to replay in {est['seconds']:.0f} s on the CPU "
             f"(about {est['samples']:.0f} samples from a pre-plan of {est['pre_plan_samples']}); "
             + (f"split into {parts} parts (--split-above {args.split_above:g} s)" if parts > 1
                else f"not split (--split-above {args.split_above:g} s)"))
    args.parts = parts
    template = openjd.job_template(args.scene, frames, out_dir, bake_args, replay_args, chunk=args.chunk,
                                   name=args.name, template_dir=args.output if args.bundle else args.output.parent,
                                   parts=args.parts)
    openjd.check(template)
    given = openjd.missing_parameters(template, args.scene, out_dir)
    if args.bundle:
        files = openjd.write_bundle(args.output, template, given)
        _say(f"wrote the Deadline Cloud job bundle {args.output}: " + ", ".join(f.name for f in files))
    else:
        openjd.write_template(_output_path(args.output, (".yaml", ".yml")), template)
        steps = ", ".join(s["name"] for s in template["steps"])
        last = template["steps"][-1]["name"]
        _say(f"wrote {args.output}: {len(frames)} frames in {-(-len(frames) // args.chunk)} tasks per step "
             f"({steps}" + (f"; Replay: {args.parts} parts per frame" if args.parts > 1 else "")
             + f"); run it with: openjd run {args.output} --step {last} --run-dependencies"
             + "".join(f" -p {k}={v}" for k, v in given.items())
             + (" --extensions TASK_CHUNKING" if args.chunk > 1 else ""))
    return 0


def cmd_validate(args) -> int:
    """UsdValidation on a USD file (core, schema-domain and, on a plan layer, minwarp's validators):
    one line per problem; exit 0 when it finds no error, 2 when it does (warnings alone: 0)."""
    from usd_plugin.validators import validate_all

    problems = validate_all(str(args.file))
    for kind, message in problems:
        print(f"{kind}: {message}")
    errors = sum(kind == "error" for kind, _ in problems)
    if errors:
        print(f"minwarp: {args.file}: {errors} error(s), {len(problems) - errors} warning(s)", file=sys.stderr)
        return EXIT_USER_ERROR
    _say(f"{args.file}: valid" + (f" ({len(problems)} warning(s))" if problems else ""))
    return 0


def cmd_package(args) -> int:
    """A plan layer, its EXR side-cars (and its scene) packed into one .usdz."""
    from flowschema.usd_io import package_usdz, probe_layer

    if not args.plan.is_file():
        raise MinwarpError(f"{args.plan}: no such file")
    probe_layer(args.plan)
    out = package_usdz(args.plan, _output_path(args.output, (".usdz",)))
    _say(f"wrote {out}: {out.stat().st_size / 1e6:.2f} MB")
    return 0


def cmd_photo(args) -> int:
    """Distribution effects from an RGB-D photo or a stereo image with its disparity (tools.photo)."""
    import shutil
    import tempfile

    import numpy as np

    from flowschema.images import preview_path
    from tools import photo as ph
    from tools.bake import BakeSettings, bake, replay
    from tools.view.window import write_png

    out = _output_path(args.output, (".exr",))
    intrinsics = _reference_numbers("--intrinsics", args.intrinsics, (4,)) if args.intrinsics else None
    motion = _reference_numbers("--camera-motion", args.camera_motion, (3, 6)) if args.camera_motion else None
    t = time.perf_counter()
    shot = ph.load_photo(args.color, args.depth, args.disparity, depth_scale=args.depth_scale,
                         disparity_scale=args.disparity_scale, intrinsics=intrinsics, focal=args.focal,
                         pair_baseline=args.pair_baseline, doffs=args.doffs)
    folder = Path(args.keep_usd) if args.keep_usd else Path(tempfile.mkdtemp(prefix=".minwarp-photo-", dir=out.parent))
    try:
        if args.view and args.outputs != "single":
            raise MinwarpError(f"--view {args.view:g} with --outputs {args.outputs}: one novel view is a single output")
        baseline = args.baseline if args.baseline is not None else shot.baseline
        stage = ph.author_stage(shot, folder, fstop=args.fstop or 0.0, aperture=args.aperture,
                                sensor_width_mm=args.sensor_width, focus_distance=args.focus_distance,
                                camera_motion=motion, view=args.view, baseline=baseline)
        w, h = shot.size
        settings = BakeSettings(camera=ph.CAMERA_PATH, frame=1.0, res=(w, h), effects=args.effects, outputs=args.outputs,
                                p=args.p, pilots=args.pilots, layers=args.layers, shading="albedo", seed=args.seed,
                                max_samples=args.max_samples, raise_p=args.raise_p, baseline=baseline)
        plan_path = out.with_name(out.stem + ".plan.usdc")
        bake(stage, plan_path, settings, log=_log)
        holes: dict = {}

        header: dict = {}  # read by replay after fill() ran

        def fill(images):
            filled, masks = ph.fill_holes(images)
            holes.update(masks)
            header["minwarp:filledFraction"] = float(np.mean([m.mean() for m in masks.values()]))
            return filled

        replay(plan_path, out, args.backend, log=_log, post=fill, metadata=header)
        first = next(iter(holes.values()))
        write_png(out.with_name(out.stem + ".filled.png"), np.repeat((first * 255).astype(np.uint8)[..., None], 3, -1))
        filled = header["minwarp:filledFraction"]
        _say(f"photo: {args.color.name} {w}x{h}, {100 * filled:.1f} % of output pixels filled | "
             f"{time.perf_counter() - t:.2f} s | wrote {out}, {preview_path(out).name}, {out.stem}.filled.png")
    finally:
        if not args.keep_usd:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


def cmd_view(args) -> int:
    """The shot in a window: progressive replay, output modes, click to focus (tools.view)."""
    import os

    from tools.view import window
    from tools.view.session import open_session

    if args.screenshot is not None and args.screenshot.suffix.lower() != ".png":
        raise MinwarpError(f"--screenshot {args.screenshot}: expected a .png file")
    from tools.view.display import ocio_display

    display = ocio_display(args.ocio_display, args.ocio_view)
    session = open_session(args.scene, _bake_settings(args), backend=args.backend, reference=args.reference, log=_err,
                           display=display)
    if args.mode not in session.modes():
        raise MinwarpError(f"--mode {args.mode}: this plan's outputs offer {', '.join(session.modes())}")
    session.set_mode(args.mode)  # the mode the window opens in (and --screenshot saves)
    session.scrub(args.index)
    if args.screenshot is not None and not os.environ.get("DISPLAY"):  # headless: the same pixels, no window
        session.start_replay()
        session.wait()
        if session.status.message:
            raise MinwarpError(session.status.message)
        window.write_png(args.screenshot, session.viewport())
        _say(f"wrote {args.screenshot}: {session.status.done} samples, {session.status.ms_per_sample:.1f} ms/sample "
             "(no DISPLAY: without a window)")
        return 0
    return window.run(session, args.screenshot, save_dir=args.screenshot.parent if args.screenshot else Path("."),
                      log=_say)


def cmd_bench(args) -> int:
    """Run time against error of minimal warping beside every competitor (tools/bench)."""
    from tools.bench import report

    report.run(args.quick, args.out, args.json)
    return 0


def describe_file(path: Path) -> dict:
    """JSON-ready description of a plan/flow layer (.usd*) or an LDI (.exr)."""
    if not path.exists():
        raise MinwarpError(f"{path}: no such file")
    if path.suffix.lower() == ".exr":
        from flowschema.ldi import Ldi

        ldi = Ldi.read_exr(path)
        return {
            "file": str(path),
            "kind": "ldi",
            "resolution": [ldi.width, ldi.height],
            "ldi_layers": [
                {
                    "name": f"layer{k}",
                    "part": f"layer{k}",
                    "coverage": float(ldi.coverage[k].mean()),
                    "depth_range": _depth_range(ldi.depth[k][ldi.coverage[k]]),
                }
                for k in range(ldi.layer_count)
            ],
            "lights": [{"path": p, "kind": k} for p, k in zip(ldi.light_paths, ldi.light_kinds)],
            "time_code": ldi.time,
            "frame": ldi.frame,
            "camera": ldi.camera.prim_path,
            "shading": ldi.shading,
            "scene": ldi.scene_path,
            **_layer_record(ldi.extra),
        }
    from flowschema import usd_io

    usd_io.probe_layer(path)
    data = usd_io.info(path)
    data.update(_layer_record(data.pop("ldi_extra", {})))
    return data


def _layer_record(extra: dict) -> dict:
    """``ldi_spp`` and ``layer_choice`` (planner.layers: the layers kept and why) of an LDI header's extra."""
    out = {"ldi_spp": int(extra.get("ldi_spp", 1))}
    choice = extra.get("layer_choice")
    if isinstance(choice, dict):
        out["layers_kept"] = choice.get("kept")
        out["layer_budget"] = choice.get("budget")
        out["layer_reasons"] = list(choice.get("reasons", []))
    return out


# -- argument parsing ----------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="minwarp", description=__doc__.splitlines()[0])
    p.add_argument("--version", action="version", version=f"minwarp {_version()}")
    sub = p.add_subparsers(title="commands", metavar="COMMAND")

    ldi = sub.add_parser("ldi", help="render the root layered depth image (multi-part EXR)")
    _shot_args(ldi)
    ldi.add_argument("--layers", type=_positive_int, default=4, help="most LDI layers (default 4)")
    _ldi_spp_arg(ldi)
    _root_arg(ldi)
    _farm_args(ldi)
    ldi.set_defaults(func=cmd_ldi, verb="ldi")

    ref = sub.add_parser("reference", help="distribution ray tracing: the ground truth")
    _shot_args(ref)
    ref.add_argument("--spp", type=int, default=64, help="samples per pixel (default 64)")
    _effect_args(ref)
    ref.add_argument("--view", default=None, metavar="U[,V]",
                     help="stereo / light-field view in [-1, 1] (left -1, right 1; default 0: the centre); "
                          "write --view=-1,0 when the value starts with '-'")
    ref.add_argument("--baseline", type=float, default=None,
                     help="view baseline in scene units (default focusDistance / 30, as bake)")
    ref.add_argument("--time-window", default=None, metavar="T0,T1",
                     help="part of the shutter to integrate, fractions in [-1, 1] (default -1,1; "
                          "write --time-window=-1,0)")
    ref.add_argument("--shutter", choices=("box", "tent"), default=None,
                     help="shutter filter over the time window (default box)")
    ref.add_argument("--frame-tent", default=None, metavar="C,H",
                     help="tent shutter centred at C with half-width H (shutter coordinates), clipped to "
                          "the window: frame j of upsample:K is C = -1 + 2 (j + 1) / (K + 1), H = 2 / (K + 1)")
    _farm_args(ref)
    ref.set_defaults(func=cmd_reference, verb="reference")

    flow = sub.add_parser("flow", help="root LDI + distribution-flow model as a plan layer (.usdc)")
    _shot_args(flow)
    _effect_args(flow)
    flow.add_argument("--layers", type=_positive_int, default=4,
                      help="most LDI layers: an upper bound, the layers the shot needs are kept (default 4)")
    _ldi_spp_arg(flow)
    _root_arg(flow)
    flow.add_argument("--pilots", type=int, default=12, help="pilot samples K besides s = 0, 1 to 256 (default 12)")
    flow.add_argument("--views", choices=("none", "stereo", "lightfield"), default="none",
                      help="view dimensions for stereo / light-field outputs (default none)")
    flow.add_argument("--baseline", type=float, default=None,
                      help="view baseline in scene units (default focusDistance / 30)")
    flow.add_argument("--precision", choices=("half", "float"), default="half",
                      help="EXR pixel type of the flow weights (default half)")
    _farm_args(flow)
    flow.set_defaults(func=cmd_flow, verb="flow")

    plan = sub.add_parser("plan", help="plan the minimal warps of a flow file")
    plan.add_argument("flow", type=Path, metavar="FLOW", help="flow layer written by minwarp flow")
    plan.add_argument("--p", type=float, default=1.0, help="largest pixel motion per warp (default 1)")
    plan.add_argument("--tile", type=int, default=16, help="tile size in pixels, a power of two (default 16)")
    plan.add_argument("--clusters", type=int, default=20, help="k-means tile clusters (default 20)")
    plan.add_argument("--outputs", default="single", help="single | stereo | lightfield:NxM | upsample:K (comma list)")
    plan.add_argument("--shutter", choices=("box", "tent"), default="box", help="shutter filter (default box)")
    plan.add_argument("--max-samples", type=int, default=None, help="sample budget, >= 1 (default 200000)")
    plan.add_argument("--raise-p", action="store_true", help="raise --p to fit --max-samples instead of failing")
    plan.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    _tolerance_arg(plan)
    plan.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="plan layer (.usdc)")
    _verbosity_args(plan)
    plan.set_defaults(func=cmd_plan, verb="plan")

    bake = sub.add_parser("bake", help="LDI + flow model + plan in one go (.usdc)")
    _shot_args(bake)
    _bake_args(bake)
    _root_arg(bake)
    _farm_args(bake)
    bake.set_defaults(func=cmd_bake, verb="bake")

    replay = sub.add_parser("replay", help="execute a plan file and write its outputs")
    replay.add_argument("plan", type=Path, metavar="PLAN", help="plan layer written by minwarp plan / bake")
    replay.add_argument("--tolerance", dest="replay_tolerance", type=float, default=None,
                        help="stop rule target on a plan with levels (default: the plan's; 0: every level)")
    _replay_args(replay)
    replay.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="output image (.exr)")
    replay.add_argument("--part", default=None, metavar="I/N",
                        help="replay part I of N balanced parts of the plan into partial sums for minwarp merge "
                             "(the fixed plan: --tolerance 0)")
    replay.add_argument("--frame", type=float, default=None, help=argparse.SUPPRESS)  # set per frame by --frames
    _farm_args(replay)
    replay.set_defaults(func=cmd_replay, verb="replay")

    merge = sub.add_parser("merge", help="sum the parts of a frame (replay --part I/N) into its outputs")
    merge.add_argument("parts", type=Path, nargs="+", metavar="PART", help="part files, all N of them (.exr)")
    merge.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="output image (.exr)")
    merge.add_argument("--frame", type=float, default=None, help=argparse.SUPPRESS)  # set per frame by --frames
    _farm_args(merge)
    merge.set_defaults(func=cmd_merge, verb="merge")

    render = sub.add_parser("render", help="bake + replay: the main job")
    _shot_args(render)
    _bake_args(render)
    _root_arg(render)
    _replay_args(render)
    _farm_args(render)
    render.set_defaults(func=cmd_render, verb="render")

    info = sub.add_parser("info", help="what a minwarp file holds")
    info.add_argument("file", type=Path, metavar="FILE", help="plan / flow layer (.usd*) or LDI (.exr)")
    info.add_argument("--json", action="store_true", help="print JSON (stable keys for scripts)")
    info.set_defaults(func=cmd_info)

    val = sub.add_parser("validate", help="UsdValidation (core and minwarp validators): one line per problem")
    val.add_argument("file", type=Path, metavar="FILE", help="a USD file (plan layer or scene)")
    _verbosity_args(val)
    val.set_defaults(func=cmd_validate, verb="validate")

    pkg = sub.add_parser("package", help="pack a plan layer with its side-cars (and scene) into a .usdz")
    pkg.add_argument("plan", type=Path, metavar="PLAN", help="plan layer (.usdc)")
    pkg.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="package (.usdz)")
    _verbosity_args(pkg)
    pkg.set_defaults(func=cmd_package, verb="package")

    from tools.view.overlay import keys_help

    view = sub.add_parser("view", help="the shot in a window: progressive replay, modes, click to focus",
                          description="Opens a window (pyglet through moderngl-window) on a scene (baked in memory) "
                                      "or a plan layer. " + keys_help())
    view.add_argument("scene", type=Path, metavar="SCENE|PLAN", help="USD stage or plan layer")
    view.add_argument("--strict", action="store_true", help="missing sublayers, references, payloads are errors")
    view.add_argument("--camera", default=None, metavar="PRIM", help="camera prim path (default: the only one)")
    view.add_argument("--frame", type=float, default=None, help="frame (default: layer's minwarp:frame or start)")
    view.add_argument("--res", type=_resolution, default=None, metavar="WxH",
                      help="image size (default: the stage's RenderSettings, else 256x256)")
    view.add_argument("--render-settings", default=None, metavar="PRIM", help="RenderSettings prim")
    view.add_argument("--shading", choices=("lit", "albedo", "gi"), default="lit", help="lit (default), albedo or gi")
    view.add_argument("--bounces", type=int, default=None, help="--shading gi: indirect diffuse bounces (default 3)")
    view.add_argument("--shading-spp", type=int, default=None, help="--shading gi: paths per LDI texel (default 16)")
    view.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    _bake_args(view)
    view.add_argument("--backend", choices=("auto", "gl", "cpu"), default="auto", help="replay backend (default auto)")
    view.add_argument("--reference", type=Path, default=None, metavar="REF.exr",
                      help="ground truth for the A/B key and SSIM / PSNR (e.g. from minwarp reference)")
    view.add_argument("--ocio-display", default=None, metavar="NAME",
                      help="show the image through this OCIO display ($OCIO, else OCIO's built-in CG config; "
                           "default: the PNG previews' sRGB encoding)")
    view.add_argument("--ocio-view", default=None, metavar="NAME",
                      help="the OCIO view of --ocio-display (default: the config's default view)")
    view.add_argument("--mode", choices=("beauty", "left", "right", "anaglyph", "layer", "depth", "flow"),
                      default="beauty", help="the output mode to open in (keys 1-7; default beauty)")
    view.add_argument("--index", type=int, default=0, metavar="K",
                      help="the scrubber's position to open at: light-field view, upsampled frame, LDI layer "
                           "or flow sample (0-based, clamped; default 0)")
    view.add_argument("--screenshot", type=Path, default=None, metavar="OUT.png",
                      help="save the viewport 1:1 once the replay has finished, then exit")
    _verbosity_args(view)
    view.set_defaults(func=cmd_view, verb="view")

    photo = sub.add_parser("photo", help="DOF, camera motion and views from an RGB-D photo or a stereo image")
    photo.add_argument("color", type=Path, metavar="COLOR", help="the photo (8/16-bit: sRGB; float: linear)")
    src = photo.add_mutually_exclusive_group(required=True)
    src.add_argument("--depth", type=Path, default=None, help="depth map (16-bit PNG / TIFF, EXR, .npy, .npz)")
    src.add_argument("--disparity", type=Path, default=None, help="disparity map of the left image of a rectified pair")
    photo.add_argument("--depth-scale", type=float, default=None, help="metres per stored depth unit "
                       "(default 1, or 1/5000 beside camera_primesense.json)")
    photo.add_argument("--disparity-scale", type=float, default=1.0, help="pixels per stored disparity unit (default 1)")
    photo.add_argument("--intrinsics", default=None, metavar="FX,FY,CX,CY", help="pinhole intrinsics in pixels")
    photo.add_argument("--focal", type=float, default=None, help="focal length in pixels (principal point at the centre)")
    photo.add_argument("--pair-baseline", type=float, default=None, help="stereo pair baseline, metres (default calib.json)")
    photo.add_argument("--doffs", type=float, default=None, help="disparity offset, pixels (default calib.json, else 0)")
    photo.add_argument("--effects", default="auto", help="auto | none | comma list of dof, mb")
    photo.add_argument("--fstop", type=float, default=None, help="f-number (with --sensor-width)")
    photo.add_argument("--aperture", type=float, default=None, help="aperture diameter, metres (instead of --fstop)")
    photo.add_argument("--sensor-width", type=float, default=36.0, help="sensor width, mm (default 36: 35 mm equivalent)")
    photo.add_argument("--focus-distance", type=float, default=None, help="metres (default: the median depth)")
    photo.add_argument("--camera-motion", default=None, metavar="TX,TY,TZ[,RX,RY,RZ]",
                       help="camera motion over the shutter, metres and degrees, camera space")
    photo.add_argument("--outputs", default="single", help="single | stereo | lightfield:NxM")
    photo.add_argument("--baseline", type=float, default=None, help="view baseline, metres (default: the pair's)")
    photo.add_argument("--view", type=float, default=0.0, metavar="U",
                       help="one novel view, in half baselines: -1 and 1 are the eyes (a stereo photo is view -1, "
                            "so 1 is the pair's right camera), 0 half-way (default 0)")
    photo.add_argument("--p", type=float, default=1.0, help="largest pixel motion per warp (default 1)")
    photo.add_argument("--pilots", type=int, default=12, help="pilot samples (default 12)")
    photo.add_argument("--layers", type=_positive_int, default=4, help="most LDI layers (default 4)")
    photo.add_argument("--max-samples", type=int, default=None, help="sample budget (default 200000)")
    photo.add_argument("--raise-p", action="store_true", help="raise --p to fit --max-samples")
    photo.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    photo.add_argument("--backend", choices=("auto", "gl", "cpu"), default="auto", help="replay backend")
    photo.add_argument("--keep-usd", type=Path, default=None, metavar="DIR", help="keep the photo's USD shot in DIR")
    photo.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="output image (.exr)")
    _verbosity_args(photo)
    photo.set_defaults(func=cmd_photo, verb="photo")

    farm = sub.add_parser("farm", help="farm jobs: an OpenJD template (bake, then replay) over a frame range")
    farm_sub = farm.add_subparsers(title="farm commands", metavar="ACTION", required=True)
    tpl = farm_sub.add_parser("template", allow_abbrev=False, help="write an Open Job Description job template (jobtemplate-2023-09)",
                              description="Any other flag is a bake flag (--res, --effects, --p, ...) or a replay "
                                          "flag (--backend, --progressive), passed to the job's steps.")
    tpl.add_argument("scene", type=Path, metavar="SCENE", help="USD stage")
    tpl.add_argument("--frames", required=True, metavar="RANGE", help="frames, e.g. 1001-1100x2 or 1001:1100x2")
    tpl.add_argument("--chunk", type=int, default=1, help="frames per task (default 1; > 1 uses TASK_CHUNKING)")
    tpl.add_argument("--parts", default="auto", metavar="N|auto",
                     help="replay each frame as N parts on N tasks (replay --part), then a Merge step; auto "
                          "(default): split when a low-resolution pre-plan of the first frame predicts a replay "
                          "above --split-above; 1: never")
    tpl.add_argument("--split-above", type=float, default=600.0, metavar="SECONDS",
                     help="--parts auto: split frames predicted to replay longer than this on the CPU (default 600)")
    tpl.add_argument("--out-dir", type=Path, default=None, metavar="DIR",
                     help="the job's output folder: DIR/plans/NAME.####.usdc and DIR/NAME.####.exr (default: out/ beside -o)")
    tpl.add_argument("--name", default=None, help="file name stem of plans and images (default: the scene's)")
    tpl.add_argument("--bundle", action="store_true", help="-o names a folder: write a Deadline Cloud job bundle there")
    tpl.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="job template (.yaml) or bundle folder")
    _verbosity_args(tpl)
    tpl.set_defaults(func=cmd_farm, verb="farm")

    bench = sub.add_parser("bench", help="time against error: minimal warping beside every competitor")
    bench.add_argument("--quick", action="store_true", help="the example shots at 64x64 (a few minutes)")
    bench.add_argument("--json", type=Path, default=None, metavar="PATH", help="JSON path (default OUT/bench.json)")
    bench.add_argument("--out", type=Path, default=Path("out/bench"), metavar="DIR",
                       help="directory for bench.md, pareto.png and the scenes (default out/bench)")
    bench.set_defaults(func=cmd_bench)
    return p


def _verbosity_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="count", default=0, help="only warnings and errors")
    g.add_argument("-v", "--verbose", action="count", default=0, help="progress lines from the start of every stage")


def _farm_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", default=None, metavar="RANGE",
                   help="frames to run, e.g. 1001-1100x2,1200 or USD's 1001:1100x2; paths take a frame token "
                        "(####: one # per digit, %%04d, $F4)")
    p.add_argument("--skip-existing", action="store_true", help="with --frames: skip frames whose files exist")
    p.add_argument("--progress", choices=("auto", "bar", "log", "openjd", "tractor", "none"), default="auto",
                   help="progress display (default auto: openjd / tractor lines under those farms, "
                        "a bar on a terminal, else log lines)")
    _verbosity_args(p)


def _version() -> str:
    """The release, without importing USD (``--version`` and ``--help`` stay fast; the lower layers'
    copy is :func:`flowschema.usd_io.minwarp_version`)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("minwarp")
    except PackageNotFoundError:
        return "unknown"


def _shot_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", type=Path, metavar="SCENE", help="USD stage (.usd, .usda, .usdc, .usdz)")
    p.add_argument("--strict", action="store_true",
                   help="a missing sublayer, reference, payload or texture is an error (exit 2), not a warning")
    p.add_argument("--camera", default=None, metavar="PRIM", help="camera prim path (default: the only one)")
    p.add_argument("--frame", type=float, default=None, help="frame (default: layer's minwarp:frame or start)")
    p.add_argument("--res", type=_resolution, default=None, metavar="WxH",
                   help="image size (default: the stage's RenderSettings, else 256x256)")
    p.add_argument("--render-settings", default=None, metavar="PRIM",
                   help="RenderSettings prim for resolution and camera (default: renderSettingsPrimPath, "
                        "or the only one)")
    p.add_argument("--shading", choices=("lit", "albedo", "gi"), default="lit",
                   help="lit (default), albedo, or gi (lit + path-traced diffuse indirect light)")
    p.add_argument("--bounces", type=int, default=None, help="--shading gi: indirect diffuse bounces (default 3)")
    p.add_argument("--shading-spp", type=int, default=None,
                   help="--shading gi: paths per LDI texel (default 16; reference: one path per --spp sample)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="PATH", help="output file")


#: sub-pixel rays per LDI pixel by default: 1, the paper's LDI (planner.ldi_aa's docstring has the
#: measurements: 4 rays gain 1-6 dB on every example shot and SSIM on DOF / motion-blur shots, but
#: cost shading time and, on shots that needed no back layers, the layers behind partly covered
#: silhouettes: asked for, not the default)
DEFAULT_LDI_SPP = 1


def _ldi_spp_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ldi-spp", type=_positive_int, default=DEFAULT_LDI_SPP, metavar="N",
                   help=f"sub-pixel rays per LDI pixel (one centred pattern): anti-aliased coverage and box-filtered shading; "
                        f"1 = one ray per pixel (default {DEFAULT_LDI_SPP})")


def _root_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--root", type=Path, default=None, metavar="BEAUTY.exr",
                   help="the front layer's colour from another renderer (planner.external_root): RGBA beauty of the "
                        "shot's camera at pinhole and the root time, with Z (depth along the view axis, OpenEXR / "
                        "RenderMan) or depth (distance along the ray, Mitsuba's aov); colour in the file's colour "
                        "space (untagged: scene-linear Rec.709); overscan fills the guard band; soft shadows come "
                        "as rendered (no light dimensions)")


def _bake_args(p: argparse.ArgumentParser) -> None:
    _effect_args(p)
    p.add_argument("--outputs", default="single", help="single | stereo | lightfield:NxM | upsample:K (comma list)")
    p.add_argument("--p", type=float, default=1.0, help="largest pixel motion per warp (default 1)")
    p.add_argument("--pilots", type=int, default=12, help="pilot samples K besides s = 0, 1 to 256 (default 12)")
    p.add_argument("--layers", type=_positive_int, default=4,
                   help="most LDI layers: an upper bound, the layers the shot needs are kept (default 4)")
    _ldi_spp_arg(p)
    p.add_argument("--tile", type=int, default=16, help="tile size in pixels, a power of two (default 16)")
    p.add_argument("--clusters", type=int, default=20, help="k-means tile clusters (default 20)")
    p.add_argument("--shutter", choices=("box", "tent"), default="box", help="shutter filter (default box)")
    p.add_argument("--max-samples", type=int, default=None, help="sample budget, >= 1 (default 200000)")
    p.add_argument("--raise-p", action="store_true", help="raise --p to fit --max-samples instead of failing")
    p.add_argument("--baseline", type=float, default=None, help="view baseline in scene units (default focusDistance / 30)")
    p.add_argument("--precision", choices=("half", "float"), default="half", help="EXR type of the flow data")
    _tolerance_arg(p)


#: ``--tolerance`` default, :data:`flowschema.plan.DEFAULT_TOLERANCE` (repeated here: ``--help``
#: imports no USD; tests/tools/test_tolerance_cli.py checks they agree)
DEFAULT_TOLERANCE = 0.005


def _tolerance_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help="estimated mean relative RGB error to stop refining at (nested levels, --p the finest "
                        f"step; 0: the fixed plan; default {DEFAULT_TOLERANCE:g})")


def _replay_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=("auto", "gl", "cpu"), default="auto",
                   help="gl (moderngl EGL), cpu (numba), auto: gl on a hardware GPU, else cpu")
    p.add_argument("--progressive", type=float, default=1.0,
                   help="replay this fraction of the traversal (a valid preview; default 1)")


def _effect_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--effects", default="auto", help="auto | none | comma list of dof, mb, shadows, aberration, caustics")
    p.add_argument("--photons", type=_positive_int, default=1 << 20, metavar="N",
                   help="caustics: photons per light of the root caustic (reference: per light and wavelength "
                        "bin; default 1048576)")
    p.add_argument("--wavelength-bins", type=_positive_int, default=8, metavar="K",
                   help="caustics: wavelength bins over 400-700 nm the reference's photons are stratified in "
                        "(default 8)")
    p.add_argument("--fstop", type=float, default=None, help="override the camera's fStop (0 = pinhole)")
    p.add_argument("--focus-distance", type=float, default=None, help="override the camera's focusDistance (scene units)")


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


LDI_BYTES_PER_LAYER_PIXEL = 128
"""Peak bytes of rendering an LDI per layer and pixel: ``minwarp ldi`` grew by 505 MB per megapixel
of 4 layers from 512² to 1024² (vehicle, measured with /usr/bin/time; the arrays alone are 68 B:
float32 colour, depth, position, normal, albedo, barycentrics, int32 ids, plus the ray-cast buffers)."""


def flow_bytes_per_layer_pixel(pilots: int) -> int:
    """float32 root flow (3), half pilot offsets (3 (K + 1): the default precision, planner.flowmodel)
    and the valid flag (flowschema.flow)."""
    return 4 * 3 + 2 * 3 * (pilots + 1) + 1


def _check_memory(res: tuple[int, int], layers: int, pilots: int | None = None) -> None:
    """Refuse a shot whose LDI (and flow model, with ``pilots``) alone cannot fit in the memory
    available now, before seconds of work end in a MemoryError. A lower bound (light channels,
    shadow flow layers and the executor come on top), so nothing that could fit is refused."""
    width, height = res
    need = width * height * layers * (LDI_BYTES_PER_LAYER_PIXEL + (flow_bytes_per_layer_pixel(pilots) if pilots else 0))
    have = _available_memory()
    if have is not None and need > have:
        what = "LDI and flow model" if pilots else "LDI"
        raise MinwarpError(f"--res {width}x{height}: the {what} of {layers} layers need at least "
                           f"{need / 2**30:.1f} GiB, {have / 2**30:.1f} GiB are available; lower --res or --layers"
                           + (" or --pilots" if pilots else ""))


def _available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``), None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def _print_warnings(warnings) -> None:
    for w in warnings:
        print(f"minwarp: warning: {w}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
