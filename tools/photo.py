"""Acquired input (issue 16): depth of field, camera motion, novel views and light fields from an
RGB-D photo or one image of a rectified stereo pair with its disparity (paper Fig. 14, 15).

The photo becomes a small USD shot that the usual pipeline renders (bake, replay), so every effect,
output and executor works on it unchanged:

Camera. A ``UsdGeom.Camera`` with the photo's pinhole intrinsics (fx, fy, cx, cy in pixels; pixel
i's centre at x = i, OpenCV's convention): ``horizontalAperture = W / fx * focalLength`` and the
principal point as aperture offsets; square pixels only (``|fx - fy| <= 1 %``). The focal length in
scene units (metres) is ``fx * sensor_width / W`` (``--sensor-width`` mm, default 36: the 35 mm
equivalent), which sets the physical aperture of ``--fstop``; ``--aperture D`` (metres) sets
fStop = focal / D instead. Without either the camera is a pinhole.

Surface. One mesh of a quad per valid pixel, lying at the pixel's depth: each quad corner is at
the mean depth of the (up to 4) pixels around that corner whose depth is within
:data:`EDGE_TOLERANCE` (relative) of the quad's own, so neighbours on one surface share corners
(no cracks when warped) and quads across a depth edge do not (the foreground is never smeared
onto the background; the gap is a disocclusion). Texture coordinates put the pixel centre on its
texel centre, so the root LDI reproduces the photo's colours. Colour: 8/16-bit files are
decoded as sRGB, float files taken as scene-linear Rec.709; stored as a linear EXR texture.

Views. A depth photo is view 0. A disparity photo is the left eye of its pair, view -1:
the shot's camera (view 0) sits half a baseline to its right, ``--baseline`` defaults to the
pair's, so the eyes of ``--outputs stereo`` are the pair's two cameras: without depth of field
the views converge at ``baseline * f / doffs`` about the mean principal point, which gives each
eye its own camera's principal point (doffs = the right's minus the left's, pixels; with doffs 0
they converge at :data:`FAR_FOCUS`); with depth of field they converge at the focus distance,
minwarp's stereo convention. depth = baseline * f / (disparity + doffs)
(Middlebury ``calib.json``); the root LDI, rendered from view 0, keeps the left image's surfaces
behind the front one as further layers. ``--view=U`` moves the shot's camera to view U (its
position and the principal point minwarp's views have there), so one novel view is rendered from
its own root: the photo resampled once. Measured on Middlebury Motorcycle at 185x125: the right
view by ``--view 1`` scores 28.8 dB PSNR on the co-visible pixels, a z-buffered splat 27.3 dB, the
right eye of ``--outputs stereo`` (two resamplings, through view 0) 23.8 dB.

Holes. Output pixels no source reaches (alpha < :data:`DEFINED_ALPHA`) are filled by pull-push
(:func:`planner.pullpush.pull_push` of the straight colour, weights = alpha, so a partly covered
pixel keeps its share of its own colour) and count as defined (alpha 1); a mask
``BASE.filled.png`` marks them (white) and the EXR header gives ``minwarp:filledFraction``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usd_plugin.errors import MinwarpError

#: relative depth difference above which two neighbouring pixels lie on different surfaces
EDGE_TOLERANCE = 0.03
#: output alpha below which a pixel counts as a hole to fill
DEFINED_ALPHA = 0.99
DEFAULT_SENSOR_MM = 36.0
#: focus distance (metres) of a stereo photo without depth of field: its views converge "at infinity"
FAR_FOCUS = 1.0e6
CAMERA_PATH = "/Photo/Camera"


@dataclass(frozen=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class Photo:
    """A photo as the shot needs it: ``color`` (H, W, 3) float64 linear, ``depth`` (H, W) float64
    metres along the optical axis (NaN where invalid), intrinsics, and the stereo pair's
    ``baseline`` (metres, None for a depth photo) and ``doffs``."""

    color: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    baseline: float | None = None
    doffs: float = 0.0  # pixels: the right camera's principal point minus the left's (rectified pair)

    @property
    def size(self) -> tuple[int, int]:
        return self.color.shape[1], self.color.shape[0]


# -- reading -------------------------------------------------------------------------------------

def read_color(path: Path) -> np.ndarray:
    """(H, W, 3) float64 scene-linear: integer files through the sRGB EOTF, float files as they are."""
    import OpenImageIO as oiio

    from flowschema.images import srgb_decode

    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise MinwarpError(f"{path}: cannot read the photo ({oiio.geterror().strip() or 'unknown format'})")
    try:
        spec = inp.spec()
        pixels = inp.read_image(oiio.FLOAT)
    finally:
        inp.close()
    if pixels is None or spec.nchannels < 1:
        raise MinwarpError(f"{path}: no pixels")
    img = np.asarray(pixels, np.float64).reshape(spec.height, spec.width, spec.nchannels)
    img = np.repeat(img[..., :1], 3, axis=-1) if spec.nchannels < 3 else img[..., :3]
    if spec.format.basetype in (oiio.UINT8, oiio.UINT16, oiio.INT8, oiio.INT16):
        img = srgb_decode(img)
    return img


def read_map(path: Path, scale: float, what: str) -> np.ndarray:
    """(H, W) float64 = stored value x ``scale`` (16-bit PNG / TIFF counts, EXR floats, .npy, .npz
    key ``arr_0`` or its only array); 0, inf and NaN become NaN (invalid)."""
    path = Path(path)
    if not path.is_file():
        raise MinwarpError(f"--{what} {path}: no such file")
    if path.suffix.lower() in (".npy", ".npz"):
        data = np.load(path)
        if isinstance(data, np.lib.npyio.NpzFile):
            keys = list(data.keys())
            if not keys:
                raise MinwarpError(f"--{what} {path}: empty .npz")
            data = data["arr_0"] if "arr_0" in keys else data[keys[0]]
        values = np.asarray(data, np.float64)
    else:
        import OpenImageIO as oiio

        inp = oiio.ImageInput.open(str(path))
        if inp is None:
            raise MinwarpError(f"--{what} {path}: cannot read ({oiio.geterror().strip() or 'unknown format'})")
        try:
            spec = inp.spec()
            raw = spec.format.basetype in (oiio.UINT8, oiio.UINT16, oiio.UINT32, oiio.INT16)
            pixels = inp.read_image(spec.format if raw else oiio.FLOAT)
        finally:
            inp.close()
        values = np.asarray(pixels, np.float64).reshape(spec.height, spec.width, spec.nchannels)[..., 0]
    if values.ndim != 2:
        raise MinwarpError(f"--{what} {path}: expected one channel, got shape {values.shape}")
    values = values * float(scale)
    values[~np.isfinite(values) | (values == 0)] = np.nan
    return values


def load_photo(color: Path, depth: Path | None = None, disparity: Path | None = None, *, depth_scale: float | None = None,
               disparity_scale: float = 1.0, intrinsics: tuple[float, float, float, float] | None = None,
               focal: float | None = None, pair_baseline: float | None = None, doffs: float | None = None) -> Photo:
    """A :class:`Photo` from files and flags; missing intrinsics come from ``calib.json`` or
    ``camera_primesense.json`` beside the colour image (the shared assets' formats)."""
    color = Path(color)
    if (depth is None) == (disparity is None):
        raise MinwarpError("photo: give one of --depth or --disparity")
    if not color.is_file():
        raise MinwarpError(f"{color}: no such file")
    for flag, path in (("--depth", depth), ("--disparity", disparity)):
        if path is not None and not Path(path).is_file():
            raise MinwarpError(f"{flag} {path}: no such file")
    rgb = read_color(color)
    h, w = rgb.shape[:2]
    calib = _calibration(color.parent)
    if intrinsics is not None:
        k = Intrinsics(*intrinsics)
    elif focal is not None:
        k = Intrinsics(focal, focal, (w - 1) / 2.0, (h - 1) / 2.0)
    elif calib is not None:
        k = calib[0]
    else:
        raise MinwarpError(f"{color}: no intrinsics: give --intrinsics fx,fy,cx,cy or --focal, or put calib.json / "
                           "camera_primesense.json beside the photo")
    if not all(math.isfinite(v) for v in (k.fx, k.fy, k.cx, k.cy)) or k.fx <= 0 or k.fy <= 0:
        raise MinwarpError(f"--intrinsics {k.fx},{k.fy},{k.cx},{k.cy}: fx, fy must be > 0 pixels")
    if abs(k.fx - k.fy) > 0.01 * k.fx:
        raise MinwarpError(f"--intrinsics: fx {k.fx:g} and fy {k.fy:g} differ: only square pixels are supported")
    baseline, pair_doffs = None, 0.0
    if depth is not None:
        scale = depth_scale if depth_scale is not None else (calib[2] if calib and calib[2] else 1.0)
        z = read_map(depth, scale, "depth")
    else:
        d = read_map(disparity, disparity_scale, "disparity")
        b = pair_baseline if pair_baseline is not None else (calib[1].get("baseline") if calib else None)
        off = doffs if doffs is not None else (calib[1].get("doffs", 0.0) if calib else 0.0)
        if b is None:
            raise MinwarpError(f"--disparity {disparity}: no baseline: give --pair-baseline (metres) or a calib.json")
        with np.errstate(divide="ignore", invalid="ignore"):
            z = b * k.fx / (d + off)
        baseline = float(b)
        pair_doffs = float(off)
    if z.shape != (h, w):
        raise MinwarpError(f"{depth or disparity}: {z.shape[1]}x{z.shape[0]}, the photo is {w}x{h}")
    z[~(z > 0) | ~np.isfinite(z)] = np.nan
    if not np.isfinite(z).any():
        raise MinwarpError(f"{depth or disparity}: no valid depth")
    return Photo(rgb, z, k, baseline, pair_doffs)


def _calibration(folder: Path):
    """(Intrinsics, pair {baseline, doffs}, depth scale) from calib.json / camera_primesense.json."""
    middlebury, primesense = folder / "calib.json", folder / "camera_primesense.json"
    try:
        if middlebury.is_file():
            c = json.loads(middlebury.read_text())
            f = float(c["focal_px"])
            pair = {"baseline": float(c["baseline_mm"]) / 1000.0, "doffs": float(c.get("doffs_px", 0.0))}
            return Intrinsics(f, f, float(c["cx"]), float(c["cy"])), pair, None
        if primesense.is_file():
            m = [float(v) for v in json.loads(primesense.read_text())["intrinsic_matrix"]]  # column-major 3x3
            return Intrinsics(m[0], m[4], m[6], m[7]), {}, 1.0 / 5000.0  # TUM: metres = value / 5000
    except (KeyError, ValueError, TypeError, IndexError) as err:
        raise MinwarpError(f"{folder}: unreadable calibration ({err})") from None
    return None


# -- the shot ------------------------------------------------------------------------------------

def quad_corners(depth: np.ndarray, tolerance: float = EDGE_TOLERANCE) -> np.ndarray:
    """(H, W, 2, 2) corner depths of each pixel's quad (module doc): [y, x, top/bottom, left/right]."""
    h, w = depth.shape
    pad = np.pad(depth, 1, constant_values=np.nan)
    out = np.empty((h, w, 2, 2))
    own = depth
    for cy in (0, 1):
        for cx in (0, 1):
            acc = np.zeros((h, w))
            cnt = np.zeros((h, w))
            for dy in (cy - 1, cy):
                for dx in (cx - 1, cx):
                    nb = pad[1 + dy: 1 + dy + h, 1 + dx: 1 + dx + w]
                    ok = np.isfinite(nb) & (np.abs(nb - own) <= tolerance * own)
                    acc += np.where(ok, nb, 0.0)
                    cnt += ok
            out[:, :, cy, cx] = np.where(cnt > 0, acc / np.maximum(cnt, 1), own)
    return out


def author_stage(photo: Photo, folder: Path, *, fstop: float = 0.0, aperture: float | None = None,
                 sensor_width_mm: float = DEFAULT_SENSOR_MM, focus_distance: float | None = None,
                 camera_motion: tuple[float, ...] | None = None, view: float = 0.0,
                 baseline: float | None = None) -> Path:
    """Write the photo's shot (module doc) as ``folder/photo.usdc`` + its texture; the stage path.

    ``view`` (``--view=U``, in half baselines; ``baseline`` metres, default the pair's): the shot's
    camera is view U instead of view 0, with the principal point minwarp's views have there (they
    converge at the focus distance), so the root LDI is rendered from U and a pinhole render is the
    novel view itself, one resampling of the photo. For a pair, view 1 is the right camera exactly."""
    from pxr import Usd, UsdGeom

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stage = Usd.Stage.CreateNew(str(folder / "photo.usdc"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Photo")
    stage.SetDefaultPrim(root.GetPrim())
    _author_surface(stage, photo, folder)
    _author_camera(stage, photo, fstop=fstop, aperture=aperture, sensor_width_mm=sensor_width_mm,
                   focus_distance=focus_distance, camera_motion=camera_motion, view=view, baseline=baseline)
    stage.SetStartTimeCode(1.0)
    stage.SetEndTimeCode(1.0)
    stage.GetRootLayer().Save()
    return folder / "photo.usdc"


def _author_surface(stage, photo: Photo, folder: Path) -> None:
    """``/Photo/Surface``: a quad per valid pixel at its depth (corners shared within
    :data:`EDGE_TOLERANCE`, module doc), textured with the photo (``folder/photo.color.exr``,
    linear, pixel centres on texel centres) through a UsdPreviewSurface."""
    from pxr import Sdf, UsdGeom, UsdShade, Vt

    from flowschema.images import encode_exr

    w, h = photo.size
    k = photo.intrinsics
    z = photo.depth
    valid = np.isfinite(z)
    corners = quad_corners(z)
    ys, xs = np.nonzero(valid)
    # corner pixel coordinates (x right, y down): pixel i spans [i - 0.5, i + 0.5]
    cx_off = np.array([-0.5, 0.5])
    pts = []
    for cy in (0, 1):
        for cxi in (0, 1):
            zc = corners[ys, xs, cy, cxi]
            u = xs + cx_off[cxi]
            v = ys + cx_off[cy]
            pts.append(np.stack([(u - k.cx) / k.fx * zc, -(v - k.cy) / k.fy * zc, -zc], axis=-1))
    # quad vertex order counter-clockwise seen from the camera: (0,0) (1,0) -> bottom-left, bottom-right, ...
    tl, tr, bl, br = pts
    n = xs.size
    points = np.stack([bl, br, tr, tl], axis=1).reshape(-1, 3)
    st_x = np.stack([xs - 0.5, xs + 0.5, xs + 0.5, xs - 0.5], axis=1) + 0.5
    st_y = np.stack([ys + 0.5, ys + 0.5, ys - 0.5, ys - 0.5], axis=1) + 0.5
    st = np.stack([st_x / w, 1.0 - st_y / h], axis=-1).reshape(-1, 2)

    texture = folder / "photo.color.exr"
    encode_exr(texture, np.concatenate([photo.color, np.ones((h, w, 1))], axis=-1).astype(np.float32))
    mesh = UsdGeom.Mesh.Define(stage, "/Photo/Surface")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n, 4, np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.arange(4 * n, dtype=np.int32)))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateDoubleSidedAttr(True)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec2fArray.FromNumpy(st.astype(np.float32)))
    material = UsdShade.Material.Define(stage, "/Photo/Material")
    surface = UsdShade.Shader.Define(stage, "/Photo/Material/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    reader = UsdShade.Shader.Define(stage, "/Photo/Material/St")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    tex = UsdShade.Shader.Define(stage, "/Photo/Material/Color")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("./" + texture.name)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("raw")
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)



def _author_camera(stage, photo: Photo, *, fstop: float, aperture: float | None, sensor_width_mm: float,
                   focus_distance: float | None, camera_motion: tuple[float, ...] | None, view: float,
                   baseline: float | None) -> None:
    """:data:`CAMERA_PATH`: the photo's intrinsics, lens, focus distance (module doc), placed at
    view ``view`` (:func:`author_stage`), with ``camera_motion`` over the shutter."""
    from pxr import Gf, UsdGeom

    w, h = photo.size
    k = photo.intrinsics
    z = photo.depth
    valid = np.isfinite(z)
    cam = UsdGeom.Camera.Define(stage, CAMERA_PATH)
    focal_m = k.fx * sensor_width_mm / 1000.0 / w  # scene units (metres)
    cam.CreateFocalLengthAttr(focal_m * 10.0)  # USD: tenths of a scene unit
    cam.CreateHorizontalApertureAttr(w / k.fx * focal_m * 10.0)
    cam.CreateVerticalApertureAttr(h / k.fy * focal_m * 10.0)
    # principal point: the film centre is at pixel ((W - 1) / 2, (H - 1) / 2); offsets in film units
    zs = z[valid]
    cam.CreateClippingRangeAttr(Gf.Vec2f(float(0.5 * zs.min()), float(2.0 * zs.max())))
    if aperture is not None:
        if not (aperture > 0 and math.isfinite(aperture)):
            raise MinwarpError(f"--aperture {aperture}: must be > 0 metres")
        fstop = focal_m / aperture
    cam.CreateFStopAttr(float(fstop))
    if focus_distance is None:
        # minwarp's views converge at the focus distance (planner.flow.camera). A rectified pair's
        # cameras are parallel and their principal points differ by doffs: views converging at
        # baseline * f / doffs, about the mean principal point, are exactly the two cameras
        if photo.baseline and fstop <= 0:
            focus_distance = photo.baseline * k.fx / photo.doffs if photo.doffs > 0 else FAR_FOCUS
        else:
            focus_distance = float(np.median(zs))
    cam.CreateFocusDistanceAttr(float(focus_distance))
    view_baseline = photo.baseline if baseline is None else baseline
    if view and not (view_baseline and view_baseline > 0 and math.isfinite(view_baseline)):
        raise MinwarpError(f"--view {view:g}: needs a baseline (--baseline metres, or a stereo pair's)")
    if not math.isfinite(view):
        raise MinwarpError(f"--view {view}: must be a finite number of half baselines")
    shift = view * 0.5 * view_baseline if view else 0.0  # metres right of view 0
    # principal point: the film centre is at pixel ((W - 1) / 2, (H - 1) / 2); offsets in film units.
    # A pair's view 0 has the mean of the two principal points; view U's is shifted so that the
    # views converge at the focus distance (for a pair: baseline * f / doffs, so view 1 = the right camera)
    cx = k.cx + 0.5 * photo.doffs + shift * k.fx / focus_distance
    cam.CreateHorizontalApertureOffsetAttr(((w - 1) / 2.0 - cx) / k.fx * focal_m * 10.0)
    cam.CreateVerticalApertureOffsetAttr(-((h - 1) / 2.0 - k.cy) / k.fy * focal_m * 10.0)
    xform = UsdGeom.Xformable(cam)
    offset = Gf.Vec3d(0.5 * (photo.baseline or 0.0) + shift, 0.0, 0.0)
    if camera_motion:
        m = list(camera_motion) + [0.0] * (6 - len(camera_motion))
        translate, rotate = xform.AddTranslateOp(), xform.AddRotateXYZOp()
        for t, a in ((-0.5, -0.5), (0.5, 0.5)):  # the motion spans the shutter, centred on the photo
            translate.Set(offset + Gf.Vec3d(a * m[0], a * m[1], a * m[2]), 1.0 + t)
            rotate.Set(Gf.Vec3f(a * m[3], a * m[4], a * m[5]), 1.0 + t)
        cam.CreateShutterOpenAttr(-0.5)
        cam.CreateShutterCloseAttr(0.5)
    else:
        xform.AddTranslateOp().Set(offset)


def fill_holes(images: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Images with alpha < DEFINED_ALPHA filled by pull-push (premultiplied RGB, weight = alpha)
    and made opaque; returns (filled images, {name: (H, W) bool filled mask})."""
    from planner.pullpush import pull_push

    out, masks = {}, {}
    for name, img in images.items():
        img = np.asarray(img, np.float64)
        alpha = np.clip(img[..., 3], 0.0, 1.0)
        hole = alpha < DEFINED_ALPHA
        filled = img.copy()
        if hole.any() and (alpha > 0).any():
            straight = np.divide(img[..., :3], alpha[..., None], out=np.zeros_like(img[..., :3]), where=alpha[..., None] > 0)
            rgb = pull_push(straight, alpha)  # a partly covered pixel keeps its share of its own colour
            filled[..., :3] = np.where(hole[..., None], rgb, img[..., :3])
            filled[..., 3] = 1.0
        out[name], masks[name] = filled.astype(np.float32), hole
    return out, masks
