"""One command over a range of frames (``--frames``), as a farm task runs it.

Each frame runs the verb with ``--frame F`` and its paths numbered (:mod:`flowschema.frames`):
the verb's output (``-o``; the image writers number their own files, :mod:`gpu.outputs`), for
``replay`` the plan it reads (``plan.####.usdc``), for ``merge`` the part files, and a ``--root``
beauty with a frame token. Every frame is written atomically
(:mod:`flowschema.atomic`), so a killed task loses at most the frame in flight, and a rerun with
``--skip-existing`` finishes the range: a frame is skipped when its files exist (one atomic commit
writes all of a frame's files, so one of them stands for all).

A frame that fails with a user error (``minwarp: frame F: ...``) does not stop the others; the exit
code is then :data:`EXIT_SOME_FRAMES_FAILED`.
"""

from __future__ import annotations

import copy
import re
import sys
from pathlib import Path

from flowschema import frames as framelib
from usd_plugin.errors import MinwarpError

#: exit code when some frames of a range failed (the others were written)
EXIT_SOME_FRAMES_FAILED = 3
#: verbs whose output files the image writers number (frame token kept in the path they get)
IMAGE_VERBS = ("reference", "replay", "render", "merge")


def frame_args(args, frame: int):
    """A copy of ``args`` for one frame: ``--frame``, and the numbered paths (module doc)."""
    a = copy.copy(args)
    a.frame = float(frame)
    if args.verb not in IMAGE_VERBS:
        a.output = framelib.frame_path(args.output, frame)
    if args.verb == "replay":
        a.plan = framelib.frame_path(args.plan, frame)
    if getattr(args, "root", None) is not None and framelib.has_frame_token(args.root):
        a.root = framelib.frame_path(args.root, frame)  # --root beauty.####.exr: the frame's own beauty
    if args.verb == "merge":
        a.parts = [framelib.frame_path(p, frame) for p in args.parts]
    return a


def frame_files(output: Path, frame: int) -> list[Path]:
    """Files that frame ``frame`` of the numbered ``output`` left: the path itself for a verb that
    writes one file, and for the image verbs every file the writers name after that frame
    (``shot.0012.exr``, ``shot.0012.png``, ``shot.0012_3.exr``, ``shot.view_0_1.0012.exr``, ...)."""
    p = Path(output)
    token = framelib.frame_token(p.name)
    if token is None:
        return [p] if p.exists() else []
    width = framelib.token_width(token.group(0))
    prefix, rest = p.name[: token.start()], p.name[token.end():]
    stem_rest, suffix = (rest[: -len(p.suffix)], p.suffix) if rest.endswith(p.suffix) else (rest, "")
    pattern = re.compile(
        "^" + re.escape(prefix) + r"(?:[A-Za-z0-9_]+\.)?" + re.escape(framelib.format_frame(frame, width))
        + r"(?:_\d+)?" + re.escape(stem_rest) + r"\.(?:exr|png|usd|usda|usdc|usdz)$"
    )
    folder = p.parent
    if not folder.is_dir():
        return []
    return sorted(f for f in folder.iterdir() if pattern.match(f.name) and f.is_file())


def run_frames(args, frames, run_one, say=print, reporter=None) -> int:
    """Run ``run_one(args_for_frame)`` over ``frames`` (``args.frames`` parsed:
    :func:`flowschema.frames.parse_frames`; module doc); the exit code."""
    if args.frame is not None:
        raise MinwarpError("--frame and --frames: give one of them")
    numbered = ([("-o", args.output)] + ([("PLAN", args.plan)] if args.verb == "replay" else [])
                + [("PART", p) for p in getattr(args, "parts", None) or ()])
    for flag, path in numbered:
        framelib.frame_path(path, 0)  # a token in a folder, or two tokens, is an error now
        if len(frames) > 1 and not framelib.has_frame_token(path):
            raise MinwarpError(f"{flag} {path}: {len(frames)} frames need a frame token in the file name "
                               "(####, %04d or $F4)")
    failed: list[int] = []
    skipped = 0
    for i, frame in enumerate(frames):
        a = frame_args(args, frame)
        if reporter is not None:
            reporter.frame(i, frame)
        if getattr(args, "skip_existing", False):
            existing = frame_files(a.output, frame)
            if existing:
                skipped += 1
                say(f"frame {frame}: skipped, {existing[0]} exists")
                continue
        try:
            if reporter is not None:
                with reporter.watch():
                    run_one(a)
            else:
                run_one(a)
        except MinwarpError as err:
            print(f"minwarp: frame {frame}: {err}", file=sys.stderr, flush=True)
            failed.append(frame)
    done = len(frames) - skipped - len(failed)
    summary = f"{len(frames)} frames: {done} written, {skipped} skipped, {len(failed)} failed"
    if failed:
        summary += " (" + ",".join(str(f) for f in failed) + ")"
    if reporter is not None:
        reporter.finished(summary)
    say(summary)
    if failed:
        return EXIT_SOME_FRAMES_FAILED if len(frames) > 1 else 2
    return 0
