"""Primvar values per triangle corner (``constant`` / ``uniform`` / ``vertex`` / ``varying`` / ``faceVarying``).

A primvar of a mesh is expanded to (M, 3, k) float32 for the M triangles of a
:class:`~usd_plugin.geometry.Triangulation`: ``uniform`` values follow the authored face,
``vertex`` / ``varying`` the point index, ``faceVarying`` the face-varying slot of each corner.
Indexed primvars are flattened first (``ComputeFlattened``).
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom

from .geometry import Triangulation


def find_primvar(prim: Usd.Prim, name: str) -> UsdGeom.Primvar | None:
    """The primvar ``name`` on ``prim`` or inherited from an ancestor (constant ones), if it has a value."""
    pv = UsdGeom.PrimvarsAPI(prim).FindPrimvarWithInheritance(name)
    if pv and pv.HasValue():
        return pv
    return None


def flattened(pv: UsdGeom.Primvar, time: float) -> np.ndarray | None:
    """The primvar's values at ``time`` with indices applied, (V, k) float64, or None."""
    value = pv.ComputeFlattened(time)
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        # a scalar-typed primvar (float[]) or a single tuple value (color3f): make (V, k)
        arr = arr.reshape(-1, 1) if pv.GetTypeName().isArray else arr.reshape(1, -1)
    return arr


def corner_values(
    pv: UsdGeom.Primvar, tri: Triangulation, n_faces: int, n_points: int, time: float
) -> tuple[np.ndarray | None, str | None]:
    """(M, 3, k) float32 corner values of ``pv`` on a triangulated mesh, or (None, reason).

    ``n_faces`` / ``n_points`` are the authored face and point counts, used to check the
    primvar's length against its interpolation. Values are read at ``time`` (frames).
    """
    values = flattened(pv, time)
    if values is None or len(values) == 0:
        return None, "has no values"
    interp = pv.GetInterpolation()
    m = tri.count
    if interp == UsdGeom.Tokens.constant:
        return np.broadcast_to(values[0], (m, 3, values.shape[1])).astype(np.float32), None
    if interp == UsdGeom.Tokens.uniform:
        need, lookup = n_faces, np.repeat(tri.face_index[:, None], 3, axis=1)
    elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
        need, lookup = n_points, tri.triangles
    elif interp == UsdGeom.Tokens.faceVarying:
        need = int(tri.corner_fv.max()) + 1 if m else 0
        lookup = tri.corner_fv
    else:
        return None, f"has unknown interpolation {interp!r}"
    if len(values) < need:
        return None, f"has {len(values)} {interp} values, needs {need}"
    return values[lookup].astype(np.float32), None


def uniform_corner_values(pv: UsdGeom.Primvar, m: int, time: float) -> np.ndarray | None:
    """(M, 3, k) float32 of the primvar's first value, for gprims without authored faces."""
    values = flattened(pv, time)
    if values is None or len(values) == 0:
        return None
    return np.broadcast_to(values[0], (m, 3, values.shape[1])).astype(np.float32)
