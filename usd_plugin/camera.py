"""``UsdGeom.Camera`` -> :class:`~usd_plugin.snapshot.CameraState`, and the auto-framing camera.

USD stores ``focalLength`` and the apertures (and their offsets) in tenths of a scene unit; they
are divided by 10 here. ``focusDistance`` and ``clippingRange`` are in scene units,
``shutter:open`` / ``shutter:close`` in frames relative to the frame being rendered.
``clippingRange`` (near, far) bounds the depth (``-z`` in camera space) of what the camera
sees: the LDI, the reference and the accumulation buffer drop surfaces outside it.
Only perspective cameras are supported. ``world_from_camera`` is the camera's local-to-world
transform with any scale removed (the nearest rotation, by polar decomposition) and a warning
("scale removed"); a singular transform (a scale of 0) is refused.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from pxr import Usd, UsdGeom

from .errors import SceneError
from .sampling import matrix_from_gf
from .snapshot import CameraState

TENTHS = 0.1  # scene units per USD camera lens unit (focalLength, apertures)
SCALE_TOLERANCE = 1e-6  # relative; a camera matrix whose axes differ more from unit length warns
SINGULAR_TOLERANCE = 1e-9  # smallest / largest singular value of the camera's 3x3 below this: refused

# The auto-framing camera: a 36 x 24 (tenths of a unit) back and a 50 focal length, pulled back
# until the bounds fit with AUTO_MARGIN on each side.
AUTO_FOCAL_LENGTH = 50.0 * TENTHS
AUTO_H_APERTURE = 36.0 * TENTHS
AUTO_V_APERTURE = 24.0 * TENTHS
AUTO_MARGIN = 1.1
AUTO_PATH = "<auto>"


def _rigid(m: np.ndarray) -> tuple[np.ndarray, bool]:
    """(4, 4) matrix with its 3x3 part replaced by the nearest rotation; and whether it had scale."""
    r = m[:3, :3]
    lengths = np.linalg.norm(r, axis=0)
    scaled = bool(np.any(np.abs(lengths - 1.0) > SCALE_TOLERANCE))
    u, _, vt = np.linalg.svd(r)
    rot = u @ vt
    if np.linalg.det(rot) < 0.0:  # mirrored: flip camera X to keep a right-handed frame
        rot[:, 0] = -rot[:, 0]
        scaled = True
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = m[:3, 3]
    return out, scaled


def _check(path: str, name: str, value: float, ok: bool, need: str) -> None:
    """SceneError ``<prim>.<attribute> = <value>: <need>`` unless ``value`` is finite and ``ok``."""
    if not (ok and np.isfinite(value)):
        raise SceneError(f"{path}.{name} = {value:g}: {need}")


def camera_state(
    prim: Usd.Prim, time: float, warn: Callable[[str], None] | None = None
) -> CameraState:
    """The camera ``prim`` at ``time`` (frames), validated.

    Raises SceneError for an orthographic projection, ``fStop < 0``, ``focalLength <= 0``,
    ``horizontalAperture <= 0``, ``focusDistance < 0``, any non-finite value (shutter, apertures,
    offsets), a clippingRange that is not finite ``0 < near < far`` or a singular transform,
    naming ``prim.attribute``.
    """
    cam = UsdGeom.Camera(prim)
    path = str(prim.GetPath())
    projection = cam.GetProjectionAttr().Get(time)
    if projection != UsdGeom.Tokens.perspective:
        raise SceneError(f"{path}.projection is {projection!r}: only perspective cameras are supported")
    focal = float(cam.GetFocalLengthAttr().Get(time))
    h_ap = float(cam.GetHorizontalApertureAttr().Get(time))
    v_ap = float(cam.GetVerticalApertureAttr().Get(time))
    f_stop = float(cam.GetFStopAttr().Get(time))
    _check(path, "focalLength", focal, focal > 0.0, "must be > 0")
    _check(path, "horizontalAperture", h_ap, h_ap > 0.0, "must be > 0")
    _check(path, "fStop", f_stop, f_stop >= 0.0, "must be >= 0 (0 = no depth of field)")
    focus = float(cam.GetFocusDistanceAttr().Get(time))
    _check(path, "focusDistance", focus, focus >= 0.0, "must be >= 0 scene units")
    h_off = float(cam.GetHorizontalApertureOffsetAttr().Get(time))
    v_off = float(cam.GetVerticalApertureOffsetAttr().Get(time))
    _check(path, "verticalAperture", v_ap, True, "must be a finite number")
    _check(path, "horizontalApertureOffset", h_off, True, "must be a finite number")
    _check(path, "verticalApertureOffset", v_off, True, "must be a finite number")
    shutter_open = float(cam.GetShutterOpenAttr().Get(time))
    shutter_close = float(cam.GetShutterCloseAttr().Get(time))
    _check(path, "shutter:open", shutter_open, True, "must be a finite number of frames")
    _check(path, "shutter:close", shutter_close, True, "must be a finite number of frames")
    near, far = (float(v) for v in cam.GetClippingRangeAttr().Get(time))
    if not (np.isfinite(near) and np.isfinite(far) and 0.0 < near < far):
        raise SceneError(f"{path}.clippingRange = ({near:g}, {far:g}): need finite 0 < near < far "
                         "(scene units, depths along the view axis)")
    m = matrix_from_gf(UsdGeom.Imageable(prim).ComputeLocalToWorldTransform(time))
    if not np.all(np.isfinite(m)):
        raise SceneError(f"{path}.xformOpOrder gives a non-finite transform at time {time:g}")
    sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    if not sv[0] > 0.0 or sv[-1] < SINGULAR_TOLERANCE * sv[0]:
        raise SceneError(f"{path}.xformOpOrder gives a singular transform at time {time:g} "
                         f"(a scale of 0 or a flattened axis: singular values {', '.join(f'{v:.3g}' for v in sv)})")
    world_from_camera, scaled = _rigid(m)
    if scaled and warn is not None:
        warn(f"camera {path} has a scaled or mirrored transform: scale removed")
    return CameraState(
        prim_path=path,
        world_from_camera=world_from_camera,
        focal_length=focal * TENTHS,
        horizontal_aperture=h_ap * TENTHS,
        vertical_aperture=v_ap * TENTHS,
        horizontal_aperture_offset=h_off * TENTHS,
        vertical_aperture_offset=v_off * TENTHS,
        clipping_range=(near, far),
        f_stop=f_stop,
        focus_distance=focus,
        shutter_open=shutter_open,
        shutter_close=shutter_close,
    )


def auto_camera(lo: np.ndarray, hi: np.ndarray, up_axis: str) -> CameraState:
    """A perspective camera looking at the centre of the world bounds ``lo``, ``hi`` ((3,) each).

    It looks from the front: from +Z towards -Z for a Y-up stage, from -Y towards +Y (Z up) for
    a Z-up stage, at the distance where the box fits the 36 x 24 back with ~10 % margin.
    """
    centre = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo), 1e-9)
    rot = np.eye(3)
    if up_axis == "Z":  # camera X -> world X, camera Y -> world Z, camera Z -> world -Y
        rot = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    # half extents in camera axes: (right, up, depth)
    right, up, depth = np.abs(rot.T) @ half
    tan_h = 0.5 * AUTO_H_APERTURE / AUTO_FOCAL_LENGTH
    tan_v = 0.5 * AUTO_V_APERTURE / AUTO_FOCAL_LENGTH
    distance = depth + AUTO_MARGIN * max(right / tan_h, up / tan_v)
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = centre + rot[:, 2] * distance
    radius = float(np.linalg.norm(half))
    near = max(distance - radius, 0.0) * 0.5 or distance * 1e-3
    return CameraState(
        prim_path=AUTO_PATH,
        world_from_camera=m,
        focal_length=AUTO_FOCAL_LENGTH,
        horizontal_aperture=AUTO_H_APERTURE,
        vertical_aperture=AUTO_V_APERTURE,
        clipping_range=(near, 2.0 * (distance + radius)),
        f_stop=0.0,
        focus_distance=float(distance),
    )
