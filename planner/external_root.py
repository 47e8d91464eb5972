"""A root shaded by another renderer (issue 13 item 2): ``--root BEAUTY.exr`` on ldi, flow, bake, render.

The paper's roots were shaded once by RenderMan (§6, Table 2); minimal warping then adds depth of
field, motion blur, stereo and light fields to that one image. Here the beauty of any renderer
replaces the shading of the root LDI's front layer, and the geometry behind each of its pixels
(object, triangle, barycentrics, normal, position) comes from the USD stage: the pixel's pinhole
ray through the LDI's camera (:class:`planner.camera.ThinLensCamera`, the lens centre) is cast
with embree (:meth:`planner.raytrace.RayScene.all_hits`, as for every LDI) and its front hit is
accepted where its depth matches the beauty's within :data:`DEPTH_TOLERANCE` (relative).

What the file must hold (read with OpenImageIO, the first subimage):

- ``R``, ``G``, ``B`` (required) and ``A`` (optional, 1 when absent): premultiplied beauty, as
  OpenEXR stores it; a texel takes ``RGB / A``, the colour of the surface itself.
- a depth channel, told apart by its name (:data:`VIEW_DEPTH_CHANNELS`,
  :data:`RAY_DISTANCE_CHANNELS`): ``Z``, camera-space depth along the view axis as OpenEXR and
  RenderMan write it (scene units, ``-z_camera`` in USD's camera space); or ``depth`` (Mitsuba's
  ``aov`` integrator, ``depth.T`` inside its film), the distance from the pinhole along the
  pixel's ray, converted here to view depth (``z = t cos theta``, theta the ray's angle to the
  view axis, :func:`view_depth_of`). A pixel without a surface has ``A = 0`` or a depth that is
  not finite, <= 0 (Mitsuba's misses) or >= :data:`NO_DEPTH` (RenderMan's ``1e30``).
- colour in the file's colour space: ``oiio:ColorSpace`` (an EXR's ``colorInteropID``) is
  converted to scene-linear Rec.709 through OpenImageIO's OCIO (:func:`usd_plugin.textures.convert`,
  the config ``$OCIO`` or ``ocio://default``); else the ``chromaticities`` attribute (primaries
  and white, :func:`chromaticity_matrix`, Bradford adaptation to D65); untagged files are
  scene-linear Rec.709.
- size: the display window is the frame (``--res``); a data window larger than it (overscan,
  the origin then negative) fills the LDI's guard band (:mod:`planner.guard`) as far as it
  reaches. A file whose display and data windows are both the frame plus the guard band is
  taken as that extended frame. Guard-band pixels outside the data window are shaded by minwarp.
- the shot's camera at the root time (shutter centre), pinhole, no motion blur: the same rays
  as the LDI. When the file has ``worldToCamera`` (OpenEXR's standard attribute, row vectors),
  its eye and view axis are checked against the USD camera (:func:`check_camera`).

Where the stage has no surface at the given depth (anti-aliased silhouettes, whose depth is an
average; geometry the other renderer does not have), the pixel is counted, reported in one line
and shaded by minwarp with ``--shading``; so are back layers and guard-band texels the beauty
does not cover. Only the front hit is matched: an averaged silhouette depth can equal a back
face's, and taking that would punch the front surface out. If fewer than
:data:`MIN_MATCHED_FRACTION` of the pixels that show a surface (in the beauty or on the stage)
match, the file does not belong to this shot and camera: one line, exit 2.

Light layers: the beauty already holds its shadows, integrated over each area light by the other
renderer; warping them (``shadows``, the light dimensions) would need the beauty split into
unshadowed irradiance and visibility per light, which it does not carry. So an external root
turns ``shadows`` off (``--effects auto``) or refuses it (``--effects shadows``): soft shadows
come as the other renderer rendered them. Matched texels carry no light channels (irradiance
and visibility 0): nothing of minwarp's shading is added to them.

A deep OpenEXR (OpenImageIO reads its samples) is several layers: each pixel's samples, sorted
by depth, are surfaces with their own premultiplied colour and alpha and an exact depth (not an
average), and a texel of any LDI layer takes the colour ``RGB / A`` of the sample its depth
matches. So a silhouette pixel's foreground and background both come from the beauty, and a
transparent surface's back layers too; the checks above count the front layer only.
Precision: pixels are read as float32; depths and the conversion are float64.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usd_plugin.errors import MinwarpError
from usd_plugin.snapshot import CameraState

#: channel names read as camera-space depth along the view axis (OpenEXR, RenderMan)
VIEW_DEPTH_CHANNELS = ("Z",)
#: channel names read as distance along the pixel's ray (Mitsuba's ``aov`` depth; its film calls
#: a one-channel AOV ``<name>.T``)
RAY_DISTANCE_CHANNELS = ("depth", "depth.T", "depth.Y", "depth.y", "dd.y")
#: a depth at or above this means "no surface" (RenderMan writes 1e30 where nothing was hit)
NO_DEPTH = 1.0e30
#: relative depth difference within which the stage's front hit is the beauty's surface: 2 %
#: covers a depth averaged over a pixel of a surface seen at 80 deg at 1/100 rad per pixel
DEPTH_TOLERANCE = 0.02
#: fewest of the pixels showing a surface that must match for the file to be this shot's
MIN_MATCHED_FRACTION = 0.5
#: camera check tolerances: the eye, relative to its distance from the world origin plus one unit,
#: and the view axis, radians
EYE_TOLERANCE = 1.0e-3
AXIS_TOLERANCE = math.radians(0.5)
#: Rec.709 / sRGB primaries and D65 white, CIE xy: (Rx, Ry, Gx, Gy, Bx, By, Wx, Wy)
REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)


@dataclass(frozen=True)
class RootImage:
    """The beauty as the file holds it (display-window pixel coordinates).

    ``rgb``: (h, w, S, 3) float32 premultiplied, scene-linear Rec.709 (converted); ``alpha``: (h, w, S)
    float32; ``depth``: (h, w, S) float64 as stored (scene units), NaN where no surface; S = 1 for
    a flat image, the most samples of a pixel for a deep one (sorted by depth, padded with NaN);
    ``depth_kind``: ``"view"`` (``Z``) or ``"ray"`` (distance along the ray); ``channel``: the depth
    channel's name; ``origin``: the data window's (x, y) relative to the display window's, pixels;
    ``display``: the display window's (width, height); ``world_to_camera``: (4, 4) float64 row-vector
    matrix of the file's header, or None; ``color_space``: where the colour came from.
    """

    path: str
    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    depth_kind: str
    channel: str
    origin: tuple[int, int]
    display: tuple[int, int]
    world_to_camera: np.ndarray | None = None
    color_space: str = "lin_rec709_scene (untagged)"
    deep: bool = False

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the data window, pixels."""
        return int(self.depth.shape[1]), int(self.depth.shape[0])


def read_root(path) -> RootImage:
    """Read ``path`` (module doc); MinwarpError naming the file and what is wrong."""
    import OpenImageIO as oiio

    path = Path(path)
    if not path.is_file():
        raise MinwarpError(f"--root {path}: {'a folder, not an image' if path.is_dir() else 'no such file'}")
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise MinwarpError(f"--root {path}: not a readable image ({_one_line(oiio.geterror())})")
    try:
        spec = inp.spec()
        names = tuple(spec.channelnames)
        if spec.deep:
            pixels = _read_deep(inp, spec, path)
        else:
            pixels = inp.read_image(0, 0, 0, spec.nchannels, oiio.FLOAT)
            if pixels is None:
                raise MinwarpError(f"--root {path}: cannot read its pixels ({_one_line(inp.geterror())})")
            pixels = np.asarray(pixels, np.float32).reshape(spec.height, spec.width, 1, spec.nchannels)
        attrs = {a.name: a.value for a in spec.extra_attribs}
        origin = (spec.x - spec.full_x, spec.y - spec.full_y)
        display = (spec.full_width, spec.full_height)
    finally:
        inp.close()
    missing = [c for c in "RGB" if c not in names]
    if missing:
        raise MinwarpError(f"--root {path}: no {', '.join(missing)} channel (it has {', '.join(names)})")
    view = [c for c in VIEW_DEPTH_CHANNELS if c in names]
    ray = [c for c in RAY_DISTANCE_CHANNELS if c in names]
    if not view and not ray:
        raise MinwarpError(f"--root {path}: no depth channel: expected Z (depth along the view axis) or depth "
                           f"(distance along the ray; it has {', '.join(names)})")
    channel, kind = (view[0], "view") if view else (ray[0], "ray")
    rgb = pixels[..., [names.index(c) for c in "RGB"]]
    alpha = pixels[..., names.index("A")] if "A" in names else np.ones(pixels.shape[:3], np.float32)
    depth = pixels[..., names.index(channel)].astype(np.float64)
    if not np.all(np.isfinite(rgb)) or not np.all(np.isfinite(alpha)):
        raise MinwarpError(f"--root {path}: R, G, B or A holds NaN or infinite values")
    with np.errstate(invalid="ignore"):
        empty = ~np.isfinite(depth) | (depth <= 0.0) | (depth >= NO_DEPTH) | (alpha <= 0.0)
    depth = np.where(empty, np.nan, depth)
    h, w, n = depth.shape
    rgb, space = _to_scene_linear(path, rgb.reshape(h, w * n, 3), attrs)
    w2c = attrs.get("worldToCamera")
    w2c = None if w2c is None else np.asarray(w2c, np.float64).reshape(4, 4)
    return RootImage(str(path), np.ascontiguousarray(rgb.reshape(h, w, n, 3), np.float32),
                     np.ascontiguousarray(alpha), depth, kind, channel, origin, display, w2c, space, bool(spec.deep))


def _read_deep(inp, spec, path: Path) -> np.ndarray:
    """(h, w, S, C) float32 samples of a deep image, each pixel's sorted by its depth channel and
    padded with NaN depth (and 0 elsewhere) to the most samples S of any pixel."""
    dd = inp.read_native_deep_image(0, 0)
    if dd is None:
        raise MinwarpError(f"--root {path}: cannot read its deep samples ({_one_line(inp.geterror())})")
    names = tuple(spec.channelnames)
    z = next((names.index(c) for c in VIEW_DEPTH_CHANNELS + RAY_DISTANCE_CHANNELS if c in names), None)
    n_pix, n_ch = spec.width * spec.height, spec.nchannels
    counts = np.array([dd.samples(p) for p in range(n_pix)], np.int64)
    out = np.zeros((n_pix, max(1, int(counts.max(initial=0))), n_ch), np.float32)
    if z is not None:
        out[..., z] = np.nan
    for p in np.nonzero(counts)[0]:
        for k in range(counts[p]):
            for c in range(n_ch):
                out[p, k, c] = dd.deep_value(int(p), c, k)
        if z is not None and counts[p] > 1:
            out[p, :counts[p]] = out[p, np.argsort(out[p, :counts[p], z], kind="stable")]
    return out.reshape(spec.height, spec.width, out.shape[1], n_ch)


def _one_line(text: str) -> str:
    return " ".join(str(text or "no reason given").split())[:200]


def _to_scene_linear(path: Path, rgb: np.ndarray, attrs: dict) -> tuple[np.ndarray, str]:
    """``rgb`` (h, w, 3) float32 in scene-linear Rec.709 and the rule that chose its source space."""
    from usd_plugin.textures import RAW, SCENE_LINEAR, config_space, convert

    tagged = str(attrs.get("oiio:ColorSpace") or "")
    if tagged:
        space = config_space(tagged)
        if space is None:
            raise MinwarpError(f"--root {path}: colour space {tagged!r} (oiio:ColorSpace) is not in the OCIO config")
        if space == RAW:
            return rgb, f"{tagged} (data: not converted)"
        out = convert(rgb, space)
        if isinstance(out, str):
            raise MinwarpError(f"--root {path}: OCIO cannot convert it from {tagged!r}: {out}")
        return out, f"{tagged} (oiio:ColorSpace)"
    chroma = attrs.get("chromaticities")
    if chroma is not None:
        chroma = tuple(float(c) for c in np.ravel(chroma))
        if len(chroma) != 8 or not all(math.isfinite(c) for c in chroma):
            raise MinwarpError(f"--root {path}: its chromaticities attribute is not 8 finite numbers")
        if np.allclose(chroma, REC709_CHROMATICITIES, atol=1e-3):
            return rgb, f"{SCENE_LINEAR} (chromaticities)"
        m = chromaticity_matrix(chroma)
        return (rgb.reshape(-1, 3).astype(np.float64) @ m.T).reshape(rgb.shape).astype(np.float32), "chromaticities"
    return rgb, f"{SCENE_LINEAR} (untagged)"


def _xyz_from_rgb(c) -> np.ndarray:
    """(3, 3) RGB → XYZ of primaries and white ``c`` = (Rx, Ry, Gx, Gy, Bx, By, Wx, Wy) (white Y = 1)."""
    xy = np.asarray(c, np.float64).reshape(4, 2)
    if np.any(xy[:, 1] <= 0.0):
        raise MinwarpError(f"chromaticities {tuple(c)}: a y of 0")
    cols = np.stack([xy[:3, 0] / xy[:3, 1], np.ones(3), (1.0 - xy[:3, 0] - xy[:3, 1]) / xy[:3, 1]])  # (3, 3)
    white = np.array([xy[3, 0] / xy[3, 1], 1.0, (1.0 - xy[3, 0] - xy[3, 1]) / xy[3, 1]])
    return cols * np.linalg.solve(cols, white)[None, :]


#: Bradford cone response matrix (Lam 1985), XYZ → LMS
_BRADFORD = np.array([[0.8951, 0.2664, -0.1614], [-0.7502, 1.7135, 0.0367], [0.0389, -0.0685, 1.0296]])


def chromaticity_matrix(chroma) -> np.ndarray:
    """(3, 3) float64 linear RGB of primaries and white ``chroma`` (OpenEXR ``chromaticities`` order:
    red, green, blue, white, CIE xy) → linear Rec.709 (D65), white adapted with Bradford."""
    src, dst = _xyz_from_rgb(chroma), _xyz_from_rgb(REC709_CHROMATICITIES)
    w_src, w_dst = src @ np.ones(3), dst @ np.ones(3)
    adapt = np.linalg.inv(_BRADFORD) @ np.diag((_BRADFORD @ w_dst) / (_BRADFORD @ w_src)) @ _BRADFORD
    return np.linalg.inv(dst) @ adapt @ src


def view_depth_of(distance: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """View depth (scene units, along the view axis) of a distance ``distance`` along rays whose
    unit directions make ``forward = cos theta`` with the view axis (arrays of one shape)."""
    return np.asarray(distance, np.float64) * np.asarray(forward, np.float64)


def check_camera(root: RootImage, camera: CameraState) -> None:
    """MinwarpError when the file's ``worldToCamera`` puts the eye elsewhere than ``camera`` or
    looks along another axis (up to sign: renderers differ in handedness). Nothing when absent."""
    if root.world_to_camera is None:
        return
    m = root.world_to_camera  # row vectors: p_camera = p_world M
    if not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise MinwarpError(f"--root {root.path}: its worldToCamera matrix is singular or not finite")
    camera_from_world_rows = np.linalg.inv(m)  # p_world = p_camera M^-1
    eye = camera_from_world_rows[3, :3]
    axis = camera_from_world_rows[2, :3] / np.linalg.norm(camera_from_world_rows[2, :3])
    w = np.asarray(camera.world_from_camera, np.float64)
    eye_usd, axis_usd = w[:3, 3], w[:3, 2] / np.linalg.norm(w[:3, 2])
    off = float(np.linalg.norm(eye - eye_usd))
    angle = math.acos(min(1.0, abs(float(axis @ axis_usd))))
    if off > EYE_TOLERANCE * (1.0 + float(np.linalg.norm(eye_usd))) or angle > AXIS_TOLERANCE:
        raise MinwarpError(
            f"--root {root.path}: its worldToCamera does not match {camera.prim_path}: eye {_vec(eye)} vs {_vec(eye_usd)}, "
            f"view axis {math.degrees(angle):.2f} deg apart (render the beauty through the shot's camera at the root time)")


def _vec(v) -> str:
    return "(" + ", ".join(f"{x:.4g}" for x in v) + ")"


@dataclass
class PlacedRoot:
    """The beauty on the LDI's pixel grid (the extended frame of :mod:`planner.guard`).

    ``color``: (H, W, S, 3) float32 scene-linear, unpremultiplied (``RGB / A``); ``depth``: (H, W, S)
    float64 view depth, scene units, NaN where the beauty has no surface or does not reach (S: the
    samples of a deep beauty, 1 for a flat one);
    ``inside``: (H, W) bool, the pixels the beauty's data window covers; ``tolerance``: relative
    depth tolerance of :meth:`match`.
    """

    root: RootImage
    color: np.ndarray
    depth: np.ndarray
    inside: np.ndarray
    tolerance: float = DEPTH_TOLERANCE

    def match(self, pixel: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Texels at LDI pixels ``pixel`` (n,) flat indices and view depths ``depth`` (n,): ((n,) bool
        whether a sample of the beauty lies there, (n, 3) float32 the colour of the nearest such)."""
        n_s = self.depth.shape[-1]
        given = self.depth.reshape(-1, n_s)[pixel]
        with np.errstate(invalid="ignore"):
            near = np.abs(given - depth[:, None]) <= self.tolerance * np.maximum(np.abs(depth), 1e-300)[:, None]
        first = np.argmax(near, axis=1)  # samples are sorted by depth: the nearest match
        return near.any(axis=1), self.color.reshape(-1, n_s, 3)[pixel, first]

    def surface(self) -> np.ndarray:
        """(H, W) bool: pixels where the beauty shows a surface."""
        return np.isfinite(self.depth).any(axis=-1)


def place_root(root: RootImage, camera: CameraState, width: int, height: int, guard: int = 0,
               tolerance: float = DEPTH_TOLERANCE) -> PlacedRoot:
    """``root`` on the grid of the LDI of a ``width x height`` frame with ``guard`` pixels a side.

    ``camera``: the LDI's camera (widened by the guard band, :func:`planner.camera.widen_camera`):
    ray distances become view depths along its pixel rays. MinwarpError for a size that is neither
    the frame nor the frame with its guard band, a data window that misses part of the frame, or
    a header camera that is not ``camera`` (:func:`check_camera`).
    """
    from planner.camera import ThinLensCamera

    check_camera(root, camera)
    ew, eh = width + 2 * guard, height + 2 * guard
    (dw, dh), (ox, oy), (fw, fh) = root.size, root.origin, root.display
    if (fw, fh) == (width, height):
        x0, y0 = ox + guard, oy + guard  # LDI pixel of the data window's first pixel
        if ox > 0 or oy > 0 or ox + dw < width or oy + dh < height:
            raise MinwarpError(f"--root {root.path}: its data window ({dw}x{dh} at {ox},{oy}) covers only part of "
                               f"its {fw}x{fh} display window")
    elif guard and (fw, fh) == (ew, eh) and (dw, dh) == (fw, fh) and (ox, oy) == (0, 0):
        x0, y0 = 0, 0
    else:
        band = f" or the {ew}x{eh} frame with its {guard}-pixel guard band" if guard else ""
        raise MinwarpError(f"--root {root.path}: a {fw}x{fh} image: expected the {width}x{height} frame (--res){band}")
    # the overlap of the data window with the LDI, in LDI pixels [lx0, lx1) x [ly0, ly1)
    lx0, ly0, lx1, ly1 = max(0, x0), max(0, y0), min(ew, x0 + dw), min(eh, y0 + dh)
    n_s = root.depth.shape[-1]
    color = np.zeros((eh, ew, n_s, 3), np.float32)
    depth = np.full((eh, ew, n_s), np.nan)
    inside = np.zeros((eh, ew), bool)
    src = (slice(ly0 - y0, ly1 - y0), slice(lx0 - x0, lx1 - x0))
    dst = (slice(ly0, ly1), slice(lx0, lx1))
    a = root.alpha[src]
    with np.errstate(invalid="ignore", divide="ignore"):
        color[dst] = np.where(a[..., None] > 0.0, root.rgb[src] / a[..., None], root.rgb[src])
    depth[dst] = root.depth[src]
    inside[dst] = True
    if root.depth_kind == "ray":
        cam = ThinLensCamera(camera, ew, eh)
        ys, xs = np.mgrid[ly0:ly1, lx0:lx1]
        _, d = cam.camera_rays(xs.ravel() + 0.5, ys.ravel() + 0.5)  # lens centre: the pinhole's rays
        depth[dst] = view_depth_of(depth[dst], -d[:, 2].reshape(xs.shape + (1,)))
    return PlacedRoot(root, color, depth, inside, tolerance)


@dataclass
class RootReport:
    """What the beauty gave the LDI: ``matched`` front texels took its colour; ``unmatched``
    pixels of the beauty where it and the stage disagree (a surface in one and not the other, or
    depths apart by more than the tolerance) were shaded by minwarp; ``uncovered``: front texels
    outside the beauty's data window (guard band), shaded by minwarp; ``surface``: pixels inside
    the beauty showing a surface in it or on the stage; ``back_matched``: back-layer texels that
    took a sample of a deep beauty."""

    path: str
    channel: str
    depth_kind: str
    color_space: str
    matched: int
    unmatched: int
    uncovered: int
    surface: int
    tolerance: float
    back_matched: int = 0  # back-layer texels that took a deep beauty's sample

    def as_extra(self) -> dict:
        """The JSON record kept in ``Ldi.extra["root"]`` (``RootReport(**record)`` rebuilds it)."""
        return dataclasses.asdict(self)

    def message(self) -> str:
        """One progress line: what came from the beauty and what minwarp shaded."""
        kind = "depth along the view axis" if self.depth_kind == "view" else "distance along the ray"
        line = (f"root {Path(self.path).name}: {self.matched} front texels take its colour ({self.color_space}; "
                f"{self.channel}: {kind}); {self.unmatched} pixels' depth matches no surface within "
                f"{100 * self.tolerance:g} % (shaded by minwarp)")
        if self.uncovered:
            line += f"; {self.uncovered} guard-band texels outside its data window (shaded by minwarp)"
        if self.back_matched:
            line += f"; {self.back_matched} back-layer texels take its deep samples"
        return line


def match_front(placed: PlacedRoot, pixel: np.ndarray, depth: np.ndarray, n_pixels: int) -> tuple[np.ndarray, RootReport]:
    """Match the front layer's texels against the beauty (module doc).

    ``pixel``: (n,) flat LDI indices of the front layer's texels, ``depth``: (n,) their view depth;
    ``n_pixels``: H * W. Returns ((n,) bool matched, (n, 3) their colours, the report); MinwarpError when fewer than
    :data:`MIN_MATCHED_FRACTION` of the surface pixels inside the beauty match.
    """
    ok, color = placed.match(pixel, depth)
    stage = np.zeros(n_pixels, bool)
    stage[pixel] = True
    inside = placed.inside.reshape(-1)
    surface = int(np.count_nonzero(inside & (stage | placed.surface().reshape(-1))))
    matched = int(np.count_nonzero(ok))
    root = placed.root
    report = RootReport(root.path, root.channel, root.depth_kind, root.color_space, matched, surface - matched,
                        int(np.count_nonzero(~inside[pixel])), surface, placed.tolerance)
    if surface and matched < MIN_MATCHED_FRACTION * surface:
        raise MinwarpError(
            f"--root {root.path}: the depth of only {100.0 * matched / surface:.0f} % of its {surface} surface pixels "
            f"matches the stage within {100 * placed.tolerance:g} %: another camera, frame or depth convention "
            f"({root.channel} read as {'depth along the view axis' if root.depth_kind == 'view' else 'distance along the ray'})")
    return ok, color, report


#: why an external root has no light dimensions (module doc, "Light layers")
NO_SHADOWS_REASON = ("--root: the beauty already holds its soft shadows, integrated by its renderer; warping them "
                     "needs per-light irradiance and visibility, which a beauty does not carry → no light dimensions")
NO_CAUSTICS_REASON = ("--root: the beauty already holds its caustics, integrated by its renderer; warping them "
                      "needs the caustic apart from the rest of the light, which a beauty does not carry")


def effects_for_root(effects, request):
    """``effects`` (:class:`planner.effects.Effects`) without ``shadows`` and ``caustics`` for an
    external root (the beauty holds both, integrated by its renderer; warping either needs the
    per-light terms a beauty does not carry); MinwarpError when ``request`` (``--effects``, a string
    or :func:`planner.effects.parse_effects`' result) names one of them explicitly."""
    from planner.effects import parse_effects

    req = parse_effects(request) if isinstance(request, str) else request
    reasons = {"shadows": NO_SHADOWS_REASON, "caustics": NO_CAUSTICS_REASON}
    for name in ("shadows", "caustics"):
        if not getattr(effects, name, False):
            continue
        if isinstance(req, tuple) and name in req:
            raise MinwarpError(f"--effects {name} is impossible with --root: {reasons[name].split(': ', 1)[1]}")
        effects = dataclasses.replace(effects, **{name: False}, skipped=effects.skipped + ((name, reasons[name]),))
    return effects