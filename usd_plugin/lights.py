"""UsdLux lights -> :class:`~usd_plugin.snapshot.Light` at one time code.

``radiance = intensity * 2**exposure * color`` (times the colour-temperature tint when
``enableColorTemperature``); with ``normalize`` it is divided by the light's world-space area:
rect ``w h |sx sy|``, disk ``pi r^2 |sx sy|``, sphere ``4 pi r^2 s^2`` with ``s^2 = |sx sy sz|^(2/3)``
(``sx, sy, sz`` = lengths of the world_from_light columns). Distant and dome lights are never
normalised (their radiance is an irradiance / a constant environment colour), nor is a
``treatAsPoint`` sphere (its area would be 0).

Values are checked (:func:`read_light`): a non-finite or negative intensity / colour, a
non-finite exposure, a rect width / height or disk radius that is not finite and > 0, a
negative sphere radius or a distant angle outside [0, 180) is a SceneError naming
``prim.attribute`` (exit 2), not a light silently dropped or black.

Supported: DistantLight, SphereLight (incl. treatAsPoint), RectLight, DiskLight, DomeLight(_1)
(constant colour only: an authored ``texture:file`` is warned about and ignored). Other UsdLux
lights (Cylinder, Portal, Geometry, plugin lights) are warned about and skipped.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom, UsdLux

from .errors import SceneError
from .sampling import matrix_from_gf
from .snapshot import Light

LIGHT_KINDS = {
    "DistantLight": "distant",
    "SphereLight": "sphere",
    "RectLight": "rect",
    "DiskLight": "disk",
    "DomeLight": "dome",
    "DomeLight_1": "dome",
}


def is_light(prim: Usd.Prim) -> bool:
    """Whether ``prim`` is a UsdLux light (has the LightAPI, built in or applied)."""
    return prim.HasAPI(UsdLux.LightAPI)


def light_kind(prim: Usd.Prim) -> str | None:
    """'distant' | 'sphere' | 'rect' | 'disk' | 'dome', or None when unsupported."""
    return LIGHT_KINDS.get(str(prim.GetTypeName()))


def unsupported_reason(prim: Usd.Prim) -> str | None:
    """A one-line warning for a light minwarp skips or simplifies, or None."""
    kind = light_kind(prim)
    if kind is None:
        return f"light {prim.GetPath()} of type {prim.GetTypeName() or 'untyped'} is not supported: skipped"
    if kind in ("dome", "rect"):
        tex = prim.GetAttribute("inputs:texture:file")
        if tex and tex.HasAuthoredValue() and tex.Get() and tex.Get().path:
            return (f"light {prim.GetPath()}: texture {tex.Get().path!r} is not supported: "
                    "using its constant colour")
    return None


def _wyman_cie(lam: np.ndarray) -> np.ndarray:
    """CIE 1931 2-degree colour matching functions (Wyman et al. 2013 multi-lobe fit), (L, 3)."""

    def g(x, mu, s1, s2):
        s = np.where(x < mu, s1, s2)
        return np.exp(-0.5 * ((x - mu) / s) ** 2)

    x = 1.056 * g(lam, 599.8, 37.9, 31.0) + 0.362 * g(lam, 442.0, 16.0, 26.7) - 0.065 * g(
        lam, 501.1, 20.4, 26.2)
    y = 0.821 * g(lam, 568.8, 46.9, 40.5) + 0.286 * g(lam, 530.9, 16.3, 31.1)
    z = 1.217 * g(lam, 437.0, 11.8, 36.0) + 0.681 * g(lam, 459.0, 26.0, 13.8)
    return np.stack([x, y, z], axis=1)


def blackbody_rgb(kelvin: float) -> np.ndarray:
    """Linear Rec.709 tint (3,) float64 of a blackbody at ``kelvin``, normalised to luminance 1.

    Uses ``UsdLux.BlackbodyTemperatureAsRgb`` when this pxr has it; otherwise integrates Planck's
    law against the CIE 1931 observer (same normalisation, Y = 1).
    """
    fn = getattr(UsdLux, "BlackbodyTemperatureAsRgb", None)
    if fn is not None:
        return np.asarray(fn(float(kelvin)), dtype=np.float64)
    lam = np.arange(380.0, 781.0, 5.0)
    m = lam * 1e-9
    planck = 1.0 / (m**5 * (np.exp(1.4387769e-2 / (m * float(kelvin))) - 1.0))
    xyz = (_wyman_cie(lam) * planck[:, None]).sum(axis=0)
    xyz_to_rgb = np.array(
        [[3.2404542, -1.5371385, -0.4985314], [-0.9692660, 1.8760108, 0.0415560],
         [0.0556434, -0.2040259, 1.0572252]]
    )
    rgb = xyz_to_rgb @ (xyz / xyz[1])
    return np.maximum(rgb, 0.0)


def _value(prim: Usd.Prim, attr: Usd.Attribute, time: float, ok, need: str):
    """``attr`` at ``time`` as float64 (a number or an array); SceneError naming
    ``prim.attribute`` when it is not finite or ``ok(value)`` is false."""
    raw = attr.Get(time)
    if raw is None:
        raise SceneError(f"{prim.GetPath()}.{attr.GetName()} has no value at time {time:g} (blocked?): {need}")
    value = np.asarray(raw, np.float64)
    if not (np.all(np.isfinite(value)) and bool(np.all(ok(value)))):
        shown = f"{float(value):g}" if value.ndim == 0 else "(" + ", ".join(f"{v:g}" for v in value.ravel()) + ")"
        raise SceneError(f"{prim.GetPath()}.{attr.GetName()} = {shown} at time {time:g}: {need}")
    return float(value) if value.ndim == 0 else value


def base_radiance(prim: Usd.Prim, time: float) -> np.ndarray:
    """(3,) float64 ``intensity * 2**exposure * color [* blackbody(colorTemperature)]``.

    SceneError naming the attribute for a non-finite or negative intensity or colour, a
    non-finite exposure or a colour temperature that is not finite and > 0 (when enabled).
    """
    api = UsdLux.LightAPI(prim)
    intensity = _value(prim, api.GetIntensityAttr(), time, lambda v: v >= 0.0, "must be a finite number >= 0")
    exposure = _value(prim, api.GetExposureAttr(), time, lambda v: True, "must be a finite number (stops)")
    color = _value(prim, api.GetColorAttr(), time, lambda v: v >= 0.0, "must be finite and >= 0 (linear RGB)")
    radiance = intensity * 2.0**exposure * color
    if not np.all(np.isfinite(radiance)):
        raise SceneError(f"{prim.GetPath()}.inputs:exposure = {exposure:g} at time {time:g}: "
                         "intensity * 2^exposure overflows")
    if api.GetEnableColorTemperatureAttr().Get(time):
        kelvin = _value(prim, api.GetColorTemperatureAttr(), time, lambda v: v > 0.0,
                        "must be a finite number > 0 (kelvin)")
        radiance = radiance * blackbody_rgb(kelvin)
    return radiance


def world_area(kind: str, width: float, height: float, radius: float, m: np.ndarray) -> float:
    """World-space emitting area (scene units^2) of a rect / disk / sphere light; 0 otherwise."""
    sx, sy, sz = np.linalg.norm(m[:3, :3], axis=0)
    if kind == "rect":
        return abs(width * height * sx * sy)
    if kind == "disk":
        return abs(np.pi * radius**2 * sx * sy)
    if kind == "sphere":
        return abs(4.0 * np.pi * radius**2 * abs(sx * sy * sz) ** (2.0 / 3.0))
    return 0.0


def read_light(prim: Usd.Prim, time: float, xf_cache: UsdGeom.XformCache) -> Light:
    """The light ``prim`` (a supported kind) at ``time`` (frames).

    SceneError naming ``prim.attribute`` for values no light can have (module doc) and for a
    non-finite transform.
    """
    kind = light_kind(prim)
    m = matrix_from_gf(xf_cache.GetLocalToWorldTransform(prim))
    if not np.all(np.isfinite(m)):
        raise SceneError(f"{prim.GetPath()}.xformOpOrder gives a non-finite transform at time {time:g}")
    width = height = radius = angle = 0.0
    treat_as_point = False
    positive = (lambda v: v > 0.0), "must be a finite number > 0 (scene units)"
    if kind == "rect":
        light = UsdLux.RectLight(prim)
        width = _value(prim, light.GetWidthAttr(), time, *positive)
        height = _value(prim, light.GetHeightAttr(), time, *positive)
    elif kind == "disk":
        radius = _value(prim, UsdLux.DiskLight(prim).GetRadiusAttr(), time, *positive)
    elif kind == "sphere":
        light = UsdLux.SphereLight(prim)
        radius = _value(prim, light.GetRadiusAttr(), time, lambda v: v >= 0.0,
                        "must be a finite number >= 0 (scene units; 0 = a point light)")
        treat_as_point = bool(light.GetTreatAsPointAttr().Get(time))
    elif kind == "distant":
        angle = _value(prim, UsdLux.DistantLight(prim).GetAngleAttr(), time, lambda v: (v >= 0.0) & (v < 180.0),
                       "must be in [0, 180) degrees")
    normalize = bool(UsdLux.LightAPI(prim).GetNormalizeAttr().Get(time))
    radiance = base_radiance(prim, time)
    if normalize and kind in ("rect", "disk", "sphere") and not treat_as_point:
        area = world_area(kind, width, height, radius, m)
        if area > 0.0:
            radiance = radiance / area
    return Light(
        prim_path=str(prim.GetPath()),
        kind=kind,
        radiance=radiance,
        world_from_light=m,
        width=width,
        height=height,
        radius=radius,
        angle=angle,
        treat_as_point=treat_as_point,
        normalize=normalize,
    )
