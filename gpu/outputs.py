"""Output writers: the executors' images as the files a compositor, a viewer or a display reads.

:func:`write_outputs` takes the executor result ``{output name: (H, W, 4) float32 RGBA}`` and
the plan's :class:`~flowschema.plan.OutputSpec` tuple and writes the layout their kinds ask
for (DESIGN.md "Images"). ``path`` is the main target, ``BASE.exr``; other files go beside it.

Layout
    ``single`` (``beauty``)
        ``BASE.exr`` (scene-linear float32 RGBA, ZIP, ``oiio:ColorSpace = lin_rec709_scene``)
        and the sRGB preview ``BASE.png``. Several ``single`` outputs (only in hand-made plans)
        become ``BASE.<name>.exr`` / ``.png`` each.
    ``stereo`` (``left``, ``right``)
        ONE multi-view EXR at ``BASE.exr`` in the *multi-part* convention that the OpenEXR
        multi-view document prefers (and Nuke, RV and OpenImageIO read): part 0 is ``left``
        (the default view), part 1 ``right``; each part is named after its view, carries the
        ``view`` attribute and plain ``R G B A`` channels, and no ``multiView`` attribute (the
        document forbids mixing the two conventions). OpenImageIO sees the views as subimages
        0 and 1 with ``spec['view']``. Preview: ``BASE.png``, side by side, left eye on the
        left (parallel viewing). With a ``single`` output too, the pair goes to
        ``BASE.stereo.exr`` / ``.png`` instead.
    ``lightfield`` (``view_<i>_<j>``, i < n along ``view_u``, j < m along ``view_v``)
        One EXR per view, ``BASE.view_<i>_<j>.exr`` (with ``view`` = its name and ``multiView`` =
        all of them in quilt order), and a quilt ``BASE.quilt_qs<n>x<m>a<aspect>.png`` named as
        Looking Glass software expects (:func:`quilt_suffix`; aspect = W / H of a view): n columns
        by m rows of tiles in the standard (Looking Glass) quilt order, view index
        ``k = j * n + i`` filling rows left to right starting at the **bottom-left** tile and
        moving up: view (i, j) is at column i, row j counted from the bottom of the image
        (``view_u`` left to right, ``view_v`` bottom to top). The tiles are the sRGB previews
        of the views; the PNG carries ``minwarp:quilt = "<n>x<m>"`` and ``minwarp:quilt_order``.
    ``upsample`` (``frame_<j:04d>``) and any output with a ``frame`` param
        A frame sequence. With the shot frame F known (``shot_frame``, what ``minwarp replay``
        passes), frame j of K is the *sub-frame* ``F_<j + 1>``, the sub-frame number padded to
        the digits of K: ``BASE.0012_1.exr`` ... ``BASE.0012_8.exr`` for ``upsample:8`` of frame
        12. Names sort in time order (all of frame 12's sub-frames before frame 13's) and never
        collide with another frame's files. Without a shot frame (hand-made plans), frame j is
        numbered ``first_frame + j`` (1-based by default). The frame is padded to 4 digits, or to
        the width of a frame token in ``path`` (``####``, one ``#`` per digit, ``%04d``, ``$F4``;
        :mod:`flowschema.frames`), which it replaces there (``shot_####.exr`` →
        ``shot_0012_1.exr``); a single output with a token in ``path`` gets the shot frame
        (``shot.####.exr`` → ``shot.0012.exr``). Combined with views, each kind keeps its layout
        per frame: a stereo sequence is one multi-view EXR per frame (``BASE.0001.exr`` with
        views left / right, or ``BASE.stereo.0001.exr`` next to a single sequence); a light
        field sequence is one sequence per view name, ``BASE.view_<i>_<j>.0001.exr``, and a quilt
        per frame ``BASE.quilt.0001_qs<n>x<m>a<aspect>.png``. The qualifier goes right before the frame number:
        ``PREFIX####SUFFIX`` → ``PREFIX<q>.####SUFFIX`` (a ``.`` is put between when the prefix
        does not end in ``.``, ``_`` or ``-``).

Guard band
    Executors return images of the LDI's extended frame, ``(H + 2 g) x (W + 2 g)`` for a
    ``W x H`` frame (:mod:`planner.guard`); :func:`crop_guard_band` cuts them to the frame, and
    every writer or comparison of executor images calls it first (``tools.bake.replay`` records
    g as ``minwarp:guard_band``).

Pixels and metadata
    EXR pixels are the input, bit for bit (float32). ``premultiplied`` says how the input RGB
    relates to alpha: the executors return straight RGB by default (alpha = coverage), so the
    default is ``False``; for compositor-standard associated alpha, run the executor with
    ``premultiplied=True`` and pass ``premultiplied=True`` here. The EXR header says which in
    ``minwarp:alpha`` (``straight`` | ``premultiplied``), with ``minwarp:output``,
    ``minwarp:kind``, ``minwarp:params`` (JSON) and every ``metadata`` item as a string
    attribute ``minwarp:<key>`` (keys already starting with ``minwarp:`` are kept; non-string
    values are JSON-encoded). PNG previews show the image over black: ``srgb(rgb * a)`` for
    straight input, ``srgb(rgb)`` for premultiplied, 8-bit, clamped.

Part files
    :func:`write_partial` / :func:`read_partial`: one part of a frame replayed across nodes
    (``minwarp replay --part I/N``, :mod:`gpu.parts`, :mod:`tools.farm.parts`): the executors'
    un-normalised sums (:class:`gpu.executor.Accumulators`) as a float32 multi-part EXR, which
    ``minwarp merge`` adds up and writes in the layout above.

Atomicity
    All files of one call are committed together by :func:`flowschema.atomic.commit`: each is
    written under a hidden temporary name beside its target, checked (non-empty, synced: a full
    disk is an error, never a "wrote"), and only when all of them are complete are they renamed
    into place. Any failure removes the temporaries and keeps the existing outputs untouched,
    with one line naming the file and the reason. Bad input (a missing image, a wrong shape, an
    unusable path) raises :class:`~usd_plugin.errors.MinwarpError` before anything is written.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from flowschema import atomic, frames
from flowschema.images import LINEAR_COLORSPACE, encode_exr, encode_png, preview_path, set_attribute, write_images
from flowschema.plan import OutputSpec
from flowschema.usd_io import minwarp_version
from usd_plugin.errors import MinwarpError

KINDS = ("single", "stereo", "lightfield", "upsample")
STEREO_VIEWS = ("left", "right")
QUILT_ORDER = "row-major from the bottom-left tile: view (i, j) at column i, row j from the bottom"

_FRAME_RE = re.compile(r"^(?:(.*)_)?frame_(\d+)$")
_VIEW_RE = re.compile(r"^view_(\d+)_(\d+)$")


# ----------------------------------------------------------------------------- public API


def write_outputs(path, images: dict[str, np.ndarray], outputs: tuple[OutputSpec, ...],
                  metadata: dict | None = None, *, premultiplied: bool = False,
                  first_frame: int = 1, shot_frame: int | None = None,
                  camera: dict[str, np.ndarray] | None = None) -> list[Path]:
    """Write ``images`` in the layout of ``outputs`` (module doc); the files written, in order.

    Every EXR carries ``Software`` (the minwarp release) and ``camera``'s matrices when given
    (``worldToCamera``, ``worldToNDC``: :func:`camera_matrices`); light-field views carry
    ``view`` (their name) and ``multiView`` (every view of the grid, in quilt order).
    Raises :class:`MinwarpError` for a missing image, a wrong shape, unknown kinds, an
    incomplete stereo pair or light-field grid, and a bad ``path``; nothing is left behind.
    """
    outputs = tuple(outputs)
    if not outputs:
        raise MinwarpError("write_outputs: the plan has no outputs")
    target = _check_path(path)
    pixels = _check_images(images, outputs)
    groups = _group(outputs)
    meta = _meta_strings(metadata)
    alpha = "premultiplied" if premultiplied else "straight"
    has_single = any(g[0] == "single" for g in groups)
    sequence = any(g[1] is not None for g in groups)
    sub_width = len(str(1 + max((g[1] for g in groups if g[1] is not None), default=0)))
    names = _Names(target, sequence, first_frame, shot_frame, sub_width)

    jobs: list[tuple[Path, object]] = []  # (final path, write(tmp) callable)
    for kind, frame, specs in groups:
        def header(spec: OutputSpec) -> dict:
            return {**meta, "minwarp:output": spec.name, "minwarp:kind": spec.kind,
                    "minwarp:params": json.dumps(spec.params, sort_keys=True, default=str),
                    "minwarp:alpha": alpha, "Software": f"minwarp {minwarp_version()}", **(camera or {})}

        if kind == "single":
            for spec in specs:
                q = spec.name if len(specs) > 1 else None
                exr = names.file(q, frame, target.suffix)
                jobs.append((exr, _exr_job(pixels[spec.name], header(spec))))
                jobs.append((preview_path(exr), _png_job(_over_black(pixels[spec.name], premultiplied))))
        elif kind == "stereo":
            views = specs
            exr = names.file("stereo" if has_single else None, frame, target.suffix)
            jobs.append((exr, _multiview_job([(v, pixels[s.name], header(s)) for v, s in views])))
            sbs = np.concatenate([_over_black(pixels[s.name], premultiplied) for _, s in views], axis=1)
            jobs.append((preview_path(exr), _png_job(sbs)))
        else:  # lightfield
            (n, m), cells = specs
            order = sorted(cells.items(), key=lambda c: (c[0][1], c[0][0]))  # quilt order: k = j n + i
            all_views = [f"view_{i}_{j}" for (i, j), _ in order]
            for (i, j), spec in order:
                exr = names.file(f"view_{i}_{j}", frame, target.suffix)
                jobs.append((exr, _exr_job(pixels[spec.name], {**header(spec), "view": f"view_{i}_{j}",
                                                                "multiView": all_views})))
            quilt = quilt_image({ij: _over_black(pixels[s.name], premultiplied) for ij, s in cells.items()}, n, m)
            h, w = pixels[order[0][1].name].shape[:2]
            png = names.file("quilt", frame, ".png")
            png = png.with_name(png.stem + quilt_suffix(n, m, w, h) + png.suffix)
            jobs.append((png, _png_job(quilt, {"minwarp:quilt": f"{n}x{m}", "minwarp:quilt_order": QUILT_ORDER})))

    finals = [p for p, _ in jobs]
    if len(set(finals)) != len(finals):
        raise MinwarpError(f"{target}: outputs {', '.join(o.name for o in outputs)} map to the same file")
    return atomic.commit(jobs)


def quilt_suffix(n: int, m: int, width: int, height: int) -> str:
    """Looking Glass quilt naming, ``_qs<columns>x<rows>a<aspect>`` (aspect = width / height of
    one view), which Looking Glass software reads to split the quilt: ``lf.quilt_qs5x9a0.75.png``."""
    return f"_qs{n}x{m}a{width / height:.4g}"


def camera_matrices(camera, width: int, height: int, guard: float = 0.0) -> dict[str, np.ndarray]:
    """``worldToCamera`` and ``worldToNDC`` of a ``W x H`` frame seen by ``camera``
    (:class:`usd_plugin.snapshot.CameraState`; the LDI's camera, widened by ``guard`` pixels a side
    when the LDI has a guard band): (4, 4) float64 in the row-vector convention of Imath and
    OpenEXR (``p' = p M``). Camera space is USD's (right-handed, looking down -Z); NDC is the
    OpenGL one of ``Gf.Frustum.ComputeProjectionMatrix`` (x, y, z in [-1, 1] after the divide
    by w; x = -1 the left edge of the frame, y = -1 its bottom)."""
    from pxr import Gf

    g = float(guard)
    scale = width / (width + 2.0 * g)  # the frame's share of the widened film back
    h_ap = camera.horizontal_aperture * scale
    v_ap = h_ap * height / width
    cam = Gf.Camera()
    cam.projection = Gf.Camera.Perspective
    cam.focalLength = camera.focal_length * 10.0  # Gf.Camera wants tenths of a scene unit, as USD
    cam.horizontalAperture = h_ap * 10.0
    cam.verticalAperture = v_ap * 10.0
    cam.horizontalApertureOffset = camera.horizontal_aperture_offset * 10.0
    cam.verticalApertureOffset = camera.vertical_aperture_offset * 10.0
    cam.clippingRange = Gf.Range1f(*camera.clipping_range)
    projection = np.array(cam.frustum.ComputeProjectionMatrix(), np.float64)
    world_to_camera = np.linalg.inv(np.asarray(camera.world_from_camera, np.float64)).T  # row vectors
    return {"worldToCamera": world_to_camera, "worldToNDC": world_to_camera @ projection}


def crop_guard_band(images: dict[str, np.ndarray], guard: int) -> dict[str, np.ndarray]:
    """The frame of each executor image: ``{name: (H + 2 g, W + 2 g, C)}`` → ``{name: (H, W, C)}``.

    The root LDI, its flow and the replay run on the frame widened by ``guard`` = g pixels on
    every side (:mod:`planner.guard`, ``Ldi.guard_band``); this cuts the band off, pixels
    unchanged (views of the input). Every consumer of executor images goes through it before
    writing or comparing them with a reference of the frame (``tools.bake.replay``, the bench).
    ``guard == 0`` returns ``images`` itself. MinwarpError when an image is not at least
    ``2 g + 1`` pixels on each side.
    """
    g = int(guard)
    if g == 0:
        return images
    if g < 0:
        raise MinwarpError(f"guard band {guard}: must be >= 0 pixels")
    out = {}
    for name, image in images.items():
        arr = np.asarray(image)
        if arr.ndim < 2 or min(arr.shape[:2]) <= 2 * g:
            raise MinwarpError(f"output '{name}': image shape {arr.shape} has no frame inside a {g} px guard band")
        out[name] = arr[g:-g, g:-g]
    return out


def quilt_image(tiles: dict[tuple[int, int], np.ndarray], n: int, m: int) -> np.ndarray:
    """Tile ``{(i, j): (H, W, C)}`` into an (m H, n W, C) quilt: (i, j) at column i, row j from the
    bottom (bottom-left first, the Looking Glass order)."""
    h, w, c = next(iter(tiles.values())).shape
    out = np.zeros((m * h, n * w, c), next(iter(tiles.values())).dtype)
    for (i, j), tile in tiles.items():
        row = m - 1 - j
        out[row * h:(row + 1) * h, i * w:(i + 1) * w] = tile
    return out


def quilt_tile(quilt: np.ndarray, i: int, j: int, n: int, m: int) -> np.ndarray:
    """The tile of view (i, j) in an n x m quilt (inverse of :func:`quilt_image`)."""
    h, w = quilt.shape[0] // m, quilt.shape[1] // n
    row = m - 1 - j
    return quilt[row * h:(row + 1) * h, i * w:(i + 1) * w]


# ----------------------------------------------------------------------------- checks & grouping


def _check_path(path) -> Path:
    if path is None or str(path) == "":
        raise MinwarpError("write_outputs: no output path")
    p = Path(path)
    if p.suffix.lower() != ".exr":
        raise MinwarpError(f"{p}: the output path must end in .exr")
    frames.frame_path(p, 0)  # one frame token at most, and only in the file name
    if p.is_dir():
        raise MinwarpError(f"{p}: is a folder")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise MinwarpError(f"{p}: {parent} is not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise MinwarpError(f"{p}: folder {parent} is not writable")
            break
    return p


def _check_images(images: dict, outputs: tuple[OutputSpec, ...]) -> dict[str, np.ndarray]:
    if not isinstance(images, dict):
        raise MinwarpError(f"write_outputs: images must be a dict of output name -> RGBA, got {type(images).__name__}")
    out: dict[str, np.ndarray] = {}
    shape = None
    for spec in outputs:
        if spec.name not in images:
            have = ", ".join(sorted(map(str, images))) or "none"
            raise MinwarpError(f"output '{spec.name}': no image for it (images: {have})")
        try:
            arr = np.asarray(images[spec.name])
        except Exception as err:
            raise MinwarpError(f"output '{spec.name}': not an array ({err})") from None
        if arr.ndim != 3 or arr.shape[2] != 4 or arr.shape[0] < 1 or arr.shape[1] < 1:
            raise MinwarpError(f"output '{spec.name}': image shape {arr.shape}, expected (H, W, 4) RGBA")
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise MinwarpError(f"output '{spec.name}': dtype {arr.dtype} is not numeric")
        if shape is None:
            shape = arr.shape
        elif arr.shape != shape:
            raise MinwarpError(f"output '{spec.name}': image shape {arr.shape} differs from {shape} of the others")
        out[spec.name] = np.ascontiguousarray(arr, np.float32)
    return out


def _frame_of(spec: OutputSpec) -> tuple[int | None, str]:
    """(0-based frame or None, view name without the frame suffix)."""
    m = _FRAME_RE.match(spec.name)
    frame = spec.params.get("frame") if isinstance(spec.params, dict) else None
    base = (m.group(1) or "") if m else spec.name
    if frame is None and m and (spec.kind == "upsample" or "frames" in spec.params):
        frame = int(m.group(2))
    if frame is None and spec.kind == "upsample":
        raise MinwarpError(f"output '{spec.name}': an upsample output needs a 'frame' param or a frame_<j> name")
    if frame is not None:
        try:
            frame = int(frame)
        except (TypeError, ValueError):
            raise MinwarpError(f"output '{spec.name}': frame {frame!r} is not an integer") from None
        if frame < 0:
            raise MinwarpError(f"output '{spec.name}': negative frame {frame}")
    return frame, base


def _group(outputs: tuple[OutputSpec, ...]) -> list:
    """[(kind, frame, payload)] in writing order (frame, then single / stereo / lightfield).

    single: payload = [OutputSpec]; stereo: [(view, OutputSpec)] left first;
    lightfield: ((n, m), {(i, j): OutputSpec})."""
    seen: set[str] = set()
    buckets: dict[tuple[str, int | None], list] = {}
    for spec in outputs:
        if spec.kind not in KINDS:
            raise MinwarpError(f"output '{spec.name}': unknown kind '{spec.kind}' (expected {', '.join(KINDS)})")
        if spec.name in seen:
            raise MinwarpError(f"output '{spec.name}' appears twice")
        seen.add(spec.name)
        frame, base = _frame_of(spec)
        kind = "single" if spec.kind == "upsample" else spec.kind
        buckets.setdefault((kind, frame), []).append((base, spec))
    order = {"single": 0, "stereo": 1, "lightfield": 2}
    groups = []
    for (kind, frame) in sorted(buckets, key=lambda kf: (-1 if kf[1] is None else kf[1], order[kf[0]])):
        items = buckets[(kind, frame)]
        if kind == "single":
            groups.append((kind, frame, [s for _, s in items]))
        elif kind == "stereo":
            views = {}
            for base, s in items:
                view = str(s.params.get("eye", base))
                if view not in STEREO_VIEWS or view in views:
                    raise MinwarpError(f"output '{s.name}': stereo view '{view}' is not one of left, right or repeats")
                views[view] = s
            missing = [v for v in STEREO_VIEWS if v not in views]
            if missing:
                raise MinwarpError(f"stereo outputs{_at(frame)}: no '{missing[0]}' view (a stereo file needs left and right)")
            groups.append((kind, frame, [(v, views[v]) for v in STEREO_VIEWS]))
        else:
            cells: dict[tuple[int, int], OutputSpec] = {}
            n = m = 0
            for base, s in items:
                mm = _VIEW_RE.match(base)
                try:
                    i = int(s.params["i"]) if "i" in s.params else int(mm.group(1))
                    j = int(s.params["j"]) if "j" in s.params else int(mm.group(2))
                except (AttributeError, TypeError, ValueError):
                    raise MinwarpError(f"output '{s.name}': a light-field view needs params i, j or a view_<i>_<j> name") from None
                if (i, j) in cells:
                    raise MinwarpError(f"output '{s.name}': light-field view ({i}, {j}) appears twice{_at(frame)}")
                cells[(i, j)] = s
                n = max(n, int(s.params.get("n", 0)), i + 1)
                m = max(m, int(s.params.get("m", 0)), j + 1)
            missing = [(i, j) for j in range(m) for i in range(n) if (i, j) not in cells]
            if missing:
                raise MinwarpError(f"light-field outputs{_at(frame)}: view_{missing[0][0]}_{missing[0][1]} is missing "
                                   f"from the {n}x{m} grid")
            groups.append((kind, frame, ((n, m), cells)))
    return groups


def _at(frame) -> str:
    return "" if frame is None else f" of frame {frame}"


def _meta_strings(metadata: dict | None) -> dict[str, str]:
    out = {}
    for k, v in (metadata or {}).items():
        key = str(k) if str(k).startswith("minwarp:") else f"minwarp:{k}"
        out[key] = v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
    return out


@dataclass
class _Names:
    """File names from the target: qualifier ``q`` (view / 'stereo' / 'quilt') and frame (module doc)."""

    target: Path
    sequence: bool
    first_frame: int
    shot_frame: int | None
    sub_width: int

    def file(self, q: str | None, frame: int | None, suffix: str) -> Path:
        name = self.target.name
        stem = name[: -len(self.target.suffix)]
        token = frames.frame_token(stem)
        if frame is None and (token is None or self.shot_frame is None):
            if token:
                raise MinwarpError(f"{self.target}: a frame token in the path, but the outputs are not a frame "
                                   "sequence and the shot frame is unknown")
            return self.target.with_name(stem + (f".{q}" if q else "") + suffix)
        if token is None:
            prefix, width, rest = stem + ".", 4, ""
        else:
            prefix, width, rest = stem[: token.start()], frames.token_width(token.group(0)), stem[token.end():]
        if q:
            sep = "" if (not prefix or prefix[-1] in "._-") else "."
            prefix = f"{prefix}{sep}{q}."
        if self.shot_frame is not None:
            number = frames.format_frame(self.shot_frame, width)
            if frame is not None:
                number += f"_{frame + 1:0{self.sub_width}d}"
        else:
            if self.first_frame + frame < 0:
                raise MinwarpError(f"{self.target}: frame number {self.first_frame + frame} is negative")
            number = f"{self.first_frame + frame:0{width}d}"
        return self.target.with_name(f"{prefix}{number}{rest}{suffix}")


# ----------------------------------------------------------------------------- writing


def _over_black(rgba: np.ndarray, premultiplied: bool) -> np.ndarray:
    """RGBA whose RGB is the image composited over black (what the PNG previews show)."""
    if premultiplied:
        return rgba
    out = rgba.astype(np.float64)
    out[..., :3] *= out[..., 3:4]
    return out


def _exr_job(rgba: np.ndarray, header: dict[str, str]):
    return lambda tmp: encode_exr(tmp, rgba, header)


def _png_job(rgba: np.ndarray, attrs: dict[str, str] | None = None):
    return lambda tmp: encode_png(tmp, rgba, attrs)


def _multiview_job(views: list[tuple[str, np.ndarray, dict[str, str]]]):
    """Multi-part multi-view EXR: one part per view, ``view`` attribute, R G B A channels."""

    def write(tmp: Path) -> None:
        specs = []
        for view, rgba, header in views:
            h, w, _ = rgba.shape
            spec = oiio.ImageSpec(w, h, 4, oiio.FLOAT)
            spec.channelnames = ("R", "G", "B", "A")
            spec.alpha_channel = 3
            spec.attribute("compression", "zip")
            spec.attribute("oiio:ColorSpace", LINEAR_COLORSPACE)
            spec.attribute("oiio:subimagename", view)
            spec.attribute("view", view)
            for k, v in header.items():
                set_attribute(spec, k, v)
            specs.append(spec)
        write_images(tmp, specs, [np.ascontiguousarray(v[1], np.float32) for v in views])

    return write


# ----------------------------------------------------------------------------- partial accumulators

#: ``format`` of a part file's metadata (:func:`write_partial`)
PART_FORMAT = "minwarp.part"
PART_VERSION = 1


def write_partial(path, acc, outputs: tuple[OutputSpec, ...], metadata: dict) -> Path:
    """One part of a frame replayed across nodes (:mod:`gpu.parts`): the un-normalised sums
    ``acc`` (:class:`gpu.executor.Accumulators` of the frame, guard band cut) as a multi-part
    float32 EXR, atomically (:func:`flowschema.exr_io.write_parts`).

    One EXR part per output, named after it, with channels ``R G B`` (sum of ``A rgb``), ``W``
    (sum of A; ``W.R W.G W.B`` for RGB weights) and ``C`` (sum of ``A coverage``). The JSON
    ``minwarp:metadata`` of every part holds ``format = "minwarp.part"``, ``version``, the
    outputs (name, kind, params), ``total`` (sum of A per output, float64 as JSON numbers) and
    ``metadata``'s items (the part index, the plan's content id, ...: :mod:`tools.farm.parts`).
    The float64 sums are rounded to float32 (relative 2^-24 per value)."""
    from flowschema.exr_io import write_parts

    outputs = tuple(outputs)
    if acc.rgb.shape[0] != len(outputs):
        raise MinwarpError(f"{path}: {acc.rgb.shape[0]} accumulators for {len(outputs)} outputs")
    n_c = acc.weight.shape[-1]
    parts = []
    for o, spec in enumerate(outputs):
        ch = {c: np.ascontiguousarray(acc.rgb[o, ..., k], np.float32) for k, c in enumerate("RGB")}
        names = ("W",) if n_c == 1 else ("W.R", "W.G", "W.B")
        ch.update({c: np.ascontiguousarray(acc.weight[o, ..., k], np.float32) for k, c in enumerate(names)})
        ch["C"] = np.ascontiguousarray(acc.coverage[o], np.float32)
        parts.append((spec.name, ch))
    meta = {**metadata, "format": PART_FORMAT, "version": PART_VERSION,
            "outputs": [{"name": s.name, "kind": s.kind, "params": s.params} for s in outputs],
            "total": np.asarray(acc.total, np.float64).tolist()}
    return write_parts(path, parts, meta)


def read_partial(path):
    """Inverse of :func:`write_partial`: ``(Accumulators (float64), outputs, metadata)``.
    MinwarpError naming the file when it is not a readable part file."""
    from flowschema.exr_io import read_parts
    from gpu.executor import Accumulators

    parts, meta = read_parts(path)
    if meta.get("format") != PART_FORMAT:
        raise MinwarpError(f"{path}: not a minwarp part file (format {meta.get('format')!r}, expected "
                           f"'{PART_FORMAT}': write parts with minwarp replay --part I/N)")
    if meta.get("version") != PART_VERSION:
        raise MinwarpError(f"{path}: part file version {meta.get('version')!r}; this minwarp reads {PART_VERSION}")
    try:
        outputs = tuple(OutputSpec(str(o["name"]), str(o["kind"]), dict(o.get("params") or {}))
                        for o in meta["outputs"])
        total = np.asarray(meta["total"], np.float64)
    except (KeyError, TypeError, ValueError) as err:
        raise MinwarpError(f"{path}: part file metadata lacks its outputs or totals ({err})") from None
    by_name = dict(parts)
    if [s.name for s in outputs] != [name for name, _ in parts] or total.shape[:1] != (len(outputs),):
        raise MinwarpError(f"{path}: the part file's images do not match its outputs")
    rgb, weight, cov = [], [], []
    for spec in outputs:
        ch = by_name[spec.name]
        names = ("W",) if "W" in ch else ("W.R", "W.G", "W.B")
        need = ("R", "G", "B", *names, "C")
        missing = [c for c in need if c not in ch]
        if missing or len({ch[c].shape for c in need}) != 1:
            raise MinwarpError(f"{path}: output '{spec.name}': channel {missing[0] if missing else 'sizes'} "
                               f"missing or mismatched")
        rgb.append(np.stack([ch[c] for c in "RGB"], axis=-1))
        weight.append(np.stack([ch[c] for c in names], axis=-1))
        cov.append(ch["C"])
    try:
        acc = Accumulators(np.asarray(rgb, np.float64), np.asarray(weight, np.float64), np.asarray(cov, np.float64),
                           total)
    except ValueError:
        raise MinwarpError(f"{path}: the outputs' images differ in size") from None
    if total.ndim != 2 or total.shape[1] != acc.weight.shape[-1]:
        raise MinwarpError(f"{path}: totals of shape {total.shape} do not match the weights")
    return acc, outputs, meta
