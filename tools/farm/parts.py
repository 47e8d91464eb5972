"""One heavy frame across nodes: ``minwarp replay PLAN --part I/N`` and ``minwarp merge`` (issue 14
item 4).

``replay --part I/N -o part.exr`` replays part I of the N balanced parts of the plan's sample tree
(:mod:`gpu.parts`: a contiguous range of the traversal, which it aggregates, reached through
its first sample's root path, which it warps but does not aggregate) and writes the partial
accumulators (:func:`gpu.outputs.write_partial`: the un-normalised sums of every output, the
frame inside the guard band) tagged with the plan's content id and a digest of its values, the
part ``I/N``, the outputs and the sample counts. ``-o`` may carry a frame token (``####``), which
the plan's shot frame replaces (``replay --frames``). Both executors (``--backend cpu|gl``),
``--progressive`` (the parts of the progressive prefix) and every output kind work.

**Stop rule.** The stop rule of nested levels decides per tile from the whole image's
accumulators at each level's end, which a part cannot see, so parts replay the fixed plan:
every level, no tile stopped (``--tolerance 0``, implied; a ``--tolerance`` above 0 is refused).
The merged image equals ``minwarp replay PLAN --tolerance 0`` of one process within 1e-5
absolute (float32 part files; float32 accumulators on GL).

``merge PARTS... -o out.exr`` reads the N parts, sums them and writes the outputs ``replay``
writes (:func:`gpu.outputs.write_outputs`: EXR + PNG previews, the same header keys, plus
``minwarp:parts``; ``minwarp:estimatedError`` is ``n/a``: no part sees two whole levels). It
refuses, with one line and nothing written, parts of different plans (content id or values), a
missing or repeated part, parts that disagree on N or on the progressive fraction, and files that
are not part files. ``merge --frames`` numbers the parts' paths and ``-o`` as ``replay`` does.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from usd_plugin.errors import MinwarpError


def plan_content_id(path) -> str:
    """``customData["minwarp:contentId"]`` of a plan layer (:func:`flowschema.usd_io.content_id`;
    '' when absent)."""
    from pxr import Usd

    from flowschema import usd_io

    stage = Usd.Stage.Open(str(path), Usd.Stage.LoadNone)
    prim = stage.GetDefaultPrim() or stage.GetPrimAtPath(usd_io.PLAN_PATH)
    return str(prim.GetCustomDataByKey(usd_io.CONTENT_ID) or "") if prim else ""


def part_path(out_path, frame) -> Path:
    """``-o`` of a part with its frame token replaced by the shot frame (a path without a token as
    given)."""
    from flowschema import frames

    out = Path(out_path)
    if not frames.has_frame_token(out):
        return out
    if frame is None or not float(frame).is_integer():
        raise MinwarpError(f"-o {out}: a frame token, but the plan's frame {frame} is not a whole number")
    return frames.frame_path(out, int(frame))


def replay_part(plan_path, out_path, part: str, backend: str = "auto", progressive: float = 1.0, log=print,
                frame=None, tolerance: float | None = None) -> tuple[Path, dict]:
    """Replay part ``part`` (``"I/N"``) of the plan at ``plan_path`` into a part file (module
    doc); returns (the file, the replay's stats)."""
    from flowschema import usd_io
    from gpu import parts as gp
    from planner.progress import Progress
    from tools.bake import make_executor

    index, count = gp.parse_part(part)
    if tolerance is not None and not tolerance == 0.0:
        raise MinwarpError(f"--tolerance {tolerance} with --part: parts replay the fixed plan (every level; the stop "
                           "rule needs the whole image), so give --tolerance 0 or leave it out")
    if not 0.0 < progressive <= 1.0:
        raise MinwarpError(f"--progressive {progressive}: must be in (0, 1]")
    t0 = time.perf_counter()
    ldi, flow, plan, _ = usd_io.read_plan(plan_path, ldi_fields="replay")
    if frame is not None and float(frame) != float(ldi.frame):
        raise MinwarpError(f"{plan_path}: holds frame {ldi.frame:g}, not frame {float(frame):g}")
    out = part_path(out_path, ldi.frame)
    whole = gp.prefix(plan, progressive)
    ranges = gp.split(whole, count)
    rng = ranges[index - 1]
    if rng.start == rng.stop:  # more parts than samples: this one adds nothing
        log(f"part {index}/{count}: empty, {gp.describe(ranges, whole)}")
        return _write(out, _zero_sums(ldi, whole), plan, plan_path, rng, whole, 0, ldi, "none", {}, 0.0, progressive,
                      log)
    sub = gp.part_plan(whole, rng)
    log(f"part {index}/{count}: steps {rng.start}-{rng.stop - 1} of {whole.n_samples} through a root path of "
        f"{len(rng.path)}; {gp.describe(ranges, whole)}")
    progress = Progress(f"replay part {index}/{count}", sub.n_samples, log, unit="samples")
    executor = make_executor(backend, on_step=progress.update, tolerance=0.0)
    got: list = []
    executor.on_accumulators = got.append
    if executor.name == "cpu":
        from gpu.cpu import warmup

        warmup()
    stats: dict = {}
    t1 = time.perf_counter()
    progress.start = time.monotonic()
    try:
        executor.replay(ldi, flow, sub, stats=stats)
    finally:
        release = getattr(executor, "release", None)
        if release:
            release()
    progress.close()
    seconds = time.perf_counter() - t1
    log(f"replay part {index}/{count}: {executor.name}, {sub.n_samples} samples ({len(rng.path)} on the root "
        f"path), {stats.get('samples_warped', 0.0):.1f} samples warped | read {t1 - t0:.2f} s, replay {seconds:.2f} s")
    return _write(out, got[0].crop(ldi.guard_band), plan, plan_path, rng, whole, sub.n_samples, ldi, executor.name,
                  stats, seconds, progressive, log)


def _zero_sums(ldi, plan):
    """The accumulators of no sample (an empty part), of the frame inside the guard band."""
    from gpu.executor import Accumulators

    width, height = ldi.frame_size
    n_o, n_c = plan.n_outputs, 3 if np.ndim(plan.aggregation[2]) == 2 else 1
    return Accumulators(np.zeros((n_o, height, width, 3)), np.zeros((n_o, height, width, n_c)),
                        np.zeros((n_o, height, width)), np.zeros((n_o, n_c)))


def _write(out, acc, plan, plan_path, rng, whole, steps, ldi, backend, stats, seconds, progressive, log):
    """The part file (module doc); returns (the file, stats)."""
    from gpu import parts as gp
    from gpu.outputs import camera_matrices, write_partial

    width, height = ldi.frame_size
    camera = camera_matrices(ldi.camera, width, height, ldi.guard_band)
    meta = {
        "contentId": plan_content_id(plan_path), "planDigest": gp.plan_digest(plan),
        "part": rng.index, "parts": rng.count, "plan": str(plan_path), "backend": backend,
        "samples": plan.n_samples, "steps": whole.n_samples, "partSteps": steps,
        "aggregated": [rng.start, rng.stop], "pathSteps": int(len(rng.path)), "cost": rng.cost,
        "progressive": progressive, "guardBand": ldi.guard_band, "frame": float(ldi.frame),
        "camera": {k: np.asarray(v).tolist() for k, v in camera.items()},
        "samplesWarped": float(stats.get("samples_warped", 0.0)), "stepsReplayed": int(stats.get("steps", 0)),
        "replaySeconds": seconds,
    }
    write_partial(out, acc, plan.outputs, meta)
    log(f"replay part {rng.index}/{rng.count}: wrote {out}")
    return out, stats


def read_parts(paths) -> tuple[object, tuple, list[dict]]:
    """The summed accumulators, the outputs and each part's metadata (in part order) of a
    complete set of parts; MinwarpError (one line, naming the file) otherwise."""
    from gpu.outputs import read_partial

    paths = [Path(p) for p in paths]
    if not paths:
        raise MinwarpError("merge: no part files given")
    read = [(p, *read_partial(p)) for p in paths]
    p0, _, outputs0, m0 = read[0]
    by_index: dict[int, Path] = {}
    for p, acc, outputs, meta in read:
        for key, what in (("contentId", "content id"), ("planDigest", "plan values")):
            if meta.get(key) != m0.get(key):
                raise MinwarpError(f"{p}: a part of another plan than {p0} ({what} {meta.get(key)} vs {m0.get(key)})")
        if meta.get("parts") != m0.get("parts"):
            raise MinwarpError(f"{p}: part {meta.get('part')}/{meta.get('parts')}, but {p0} is part "
                               f"{m0.get('part')}/{m0.get('parts')}: the parts split the plan differently")
        if meta.get("progressive") != m0.get("progressive") or tuple(outputs) != tuple(outputs0):
            raise MinwarpError(f"{p}: replayed with other settings than {p0} (--progressive or outputs differ)")
        if acc.rgb.shape != read[0][1].rgb.shape:
            raise MinwarpError(f"{p}: images of {acc.rgb.shape[2]}x{acc.rgb.shape[1]}, {p0} of "
                               f"{read[0][1].rgb.shape[2]}x{read[0][1].rgb.shape[1]}")
        i = meta.get("part")
        if i in by_index:
            raise MinwarpError(f"{p}: part {i}/{meta.get('parts')} again (also {by_index[i]})")
        by_index[i] = p
    count = int(m0["parts"])
    missing = [i for i in range(1, count + 1) if i not in by_index]
    if missing:
        raise MinwarpError(f"merge: part {missing[0]}/{count} of {m0.get('plan')} is missing "
                           f"({len(missing)} of {count} missing)")
    read.sort(key=lambda r: r[3]["part"])
    total = read[0][1]
    for _, acc, _, _ in read[1:]:
        total = total + acc
    return total, outputs0, [r[3] for r in read]


def merge(paths, out_path, log=print, frame=None) -> list[Path]:
    """Sum the part files ``paths`` and write the frame's outputs at ``out_path`` (module doc);
    ``frame``: the frame the caller expects (``merge --frames``). The files written."""
    from gpu.outputs import write_outputs

    acc, outputs, metas = read_parts(paths)
    m0 = metas[0]
    if frame is not None and float(frame) != float(m0["frame"]):
        raise MinwarpError(f"{paths[0]}: a part of frame {m0['frame']:g}, not frame {float(frame):g}")
    images = acc.finalize(premultiplied=True)
    shot_frame = int(m0["frame"]) if float(m0["frame"]).is_integer() else None
    backends = sorted({m["backend"] for m in metas if m["backend"] != "none"}) or ["none"]
    files = write_outputs(out_path, {s.name: images[o] for o, s in enumerate(outputs)}, outputs, premultiplied=True,
                          shot_frame=shot_frame, camera={k: np.asarray(v) for k, v in m0["camera"].items()},
                          metadata={
        "minwarp:plan": m0["plan"], "minwarp:backend": "+".join(backends), "minwarp:samples": m0["samples"],
        "minwarp:progressive": m0["progressive"], "minwarp:guard_band": m0["guardBand"], "minwarp:frame": m0["frame"],
        "minwarp:tolerance": 0.0, "minwarp:estimatedError": "n/a",
        "minwarp:samplesWarped": f"{sum(m['samplesWarped'] for m in metas):.6g}",
        "minwarp:stepsReplayed": int(sum(m["stepsReplayed"] for m in metas)),
        "minwarp:parts": len(metas), "minwarp:contentId": m0["contentId"],
    })
    slowest = max(m["replaySeconds"] for m in metas)
    log(f"merge: {len(metas)} parts of {m0['plan']} ({sum(m['partSteps'] for m in metas)} steps for "
        f"{m0['steps']}; slowest part {slowest:.2f} s) | wrote " + ", ".join(str(f) for f in files))
    return files
