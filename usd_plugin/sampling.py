"""Attribute and transform sampling in float64, following the UsdGeom motion rules.

USD interpolates ``point3f[]`` time samples in float32. The planner differentiates positions
between nearby sub-frame times (paper §4.2.1, object motion flow), so here the authored float32
samples are read as they are and interpolated in float64:

- without velocities, ``points(t) = (1 - u) p_lo + u p_hi`` with ``u = (t - t_lo) / (t_hi - t_lo)``
  for the bracketing samples ``t_lo <= t <= t_hi`` (held when the stage interpolation is
  ``held`` or the two samples differ in size, as USD does);
- with velocities (and accelerations) whose samples line up with the points samples around
  ``base_time`` (the UsdGeom rule of ``UsdGeomPointBased::ComputePointsAtTime``), the points of the
  sample at or before ``base_time`` are extrapolated: ``p + dt (v + a dt / 2)`` with
  ``dt = (t - t_sample) / timeCodesPerSecond`` seconds.

Matrices are returned in the column-vector convention of :mod:`usd_plugin.snapshot`
(``p_w = M @ p``), i.e. the transpose of the row-vector ``Gf.Matrix4d``.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Usd, UsdGeom


def matrix_from_gf(m: Gf.Matrix4d) -> np.ndarray:
    """(4, 4) float64 column-vector matrix (``p' = M @ p``) from a row-vector ``Gf.Matrix4d``."""
    return np.array(m, dtype=np.float64).T.copy()


def transform_points(m: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) float64 column-vector affine matrix to (N, 3) points; returns (N, 3) float64."""
    return points @ m[:3, :3].T + m[:3, 3]


def read_array(attr: Usd.Attribute, time) -> np.ndarray | None:
    """The attribute's value at ``time`` as a float64 array, or None when unauthored / blocked."""
    value = attr.Get(time)
    if value is None:
        return None
    return np.asarray(value, dtype=np.float64)


def interpolated_array(attr: Usd.Attribute, time: float) -> np.ndarray | None:
    """Linear interpolation of the bracketing samples of ``attr`` at ``time``, in float64.

    Returns None when the attribute has no value. Held interpolation, a single sample, a time
    outside the samples or two samples of different sizes give the held (lower) value, as USD does.
    """
    bracket = attr.GetBracketingTimeSamples(time)
    if not bracket or bracket[0] == bracket[1]:
        return read_array(attr, Usd.TimeCode(time) if bracket else Usd.TimeCode.Default())
    lo, hi = bracket
    a = read_array(attr, lo)
    if attr.GetStage().GetInterpolationType() == Usd.InterpolationTypeHeld:
        return a
    b = read_array(attr, hi)
    if a is None or b is None or a.shape != b.shape:
        return a
    u = (float(time) - lo) / (hi - lo)
    return a * (1.0 - u) + b * u


def _bracket_for_transforms(attr: Usd.Attribute, base_time: float):
    """(sample_time, lo, hi) as ``_GetAttrForTransforms`` in UsdGeom samplingUtils, or None.

    ``sample_time`` is the lower bracketing sample of ``base_time``; when ``base_time`` sits
    exactly on a sample, the bracket is taken again a safe step later.
    """
    if not attr.HasAuthoredValue():
        return None
    bracket = attr.GetBracketingTimeSamples(base_time)
    if not bracket:
        return None
    sample_time, upper = bracket
    lo, hi = sample_time, upper
    if abs(lo - hi) <= np.finfo(float).eps:
        bracket = attr.GetBracketingTimeSamples(base_time + Usd.TimeCode.SafeStep())
        lo, hi = bracket
    return sample_time, lo, hi


def _aligned(a, b) -> bool:
    eps = np.finfo(float).eps
    return all(abs(x - y) <= eps for x, y in zip(a, b))


def points_at(
    point_based: UsdGeom.PointBased, time: float, base_time: float, tcps: float
) -> np.ndarray | None:
    """Local-space points (N, 3) float64 of a point-based gprim at ``time`` (frames).

    ``base_time`` is the frame being rendered: velocities and accelerations are used when their
    samples line up with the points samples around it (UsdGeom rule); ``tcps`` is the stage's
    timeCodesPerSecond (velocities are per second). None when ``points`` has no value.
    """
    pos_attr = point_based.GetPointsAttr()
    vel_attr = point_based.GetVelocitiesAttr()
    if vel_attr.HasAuthoredValue():
        pos_br = _bracket_for_transforms(pos_attr, base_time)
        vel_br = _bracket_for_transforms(vel_attr, base_time)
        if pos_br is not None and vel_br is not None and _aligned(pos_br, vel_br):
            t_s = pos_br[0]
            p = read_array(pos_attr, t_s)
            v = read_array(vel_attr, t_s)
            if p is not None and v is not None and v.shape == p.shape:
                dt = (float(time) - t_s) / tcps
                acc_attr = point_based.GetAccelerationsAttr()
                acc_br = _bracket_for_transforms(acc_attr, base_time)
                if acc_br is not None and _aligned(acc_br, vel_br):
                    a = read_array(acc_attr, t_s)
                    if a is not None and a.shape == p.shape:
                        v = v + a * (0.5 * dt)
                return p + v * dt
    return interpolated_array(pos_attr, time)


def attr_sample_times(attr: Usd.Attribute, t0: float, t1: float) -> set[float]:
    """Authored time samples of ``attr`` inside [t0, t1] (frames)."""
    if not attr or not attr.HasAuthoredValue():
        return set()
    return set(attr.GetTimeSamplesInInterval(Gf.Interval(t0, t1)))


def ancestors(prim: Usd.Prim):
    """``prim`` and its ancestors up to (excluding) the pseudo-root, nearest first."""
    while prim and not prim.IsPseudoRoot():
        yield prim
        prim = prim.GetParent()


def xform_sample_times(prim: Usd.Prim, t0: float, t1: float) -> set[float]:
    """Time samples in [t0, t1] of the xform ops of ``prim`` and all its ancestors."""
    times: set[float] = set()
    for p in ancestors(prim):
        xf = UsdGeom.Xformable(p)
        if xf:
            times.update(xf.GetTimeSamplesInInterval(Gf.Interval(t0, t1)))
    return times


def xform_might_vary(prim: Usd.Prim) -> bool:
    """Whether the local-to-world transform of ``prim`` might change over time."""
    for p in ancestors(prim):
        xf = UsdGeom.Xformable(p)
        if xf and xf.TransformMightBeTimeVarying():
            return True
    return False


def visibility_might_vary(prim: Usd.Prim) -> bool:
    """Whether the computed visibility of ``prim`` might change over time."""
    for p in ancestors(prim):
        im = UsdGeom.Imageable(p)
        if im and im.GetVisibilityAttr().ValueMightBeTimeVarying():
            return True
    return False


def visibility_sample_times(prim: Usd.Prim, t0: float, t1: float) -> set[float]:
    """Time samples in [t0, t1] of the visibility of ``prim`` and its ancestors."""
    times: set[float] = set()
    for p in ancestors(prim):
        im = UsdGeom.Imageable(p)
        if im:
            times |= attr_sample_times(im.GetVisibilityAttr(), t0, t1)
    return times
