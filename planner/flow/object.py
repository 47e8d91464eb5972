"""Object motion flow (paper §4.2.1): where the surface under an LDI pixel is at time t.

A pixel's surface point is (object id, triangle id, barycentrics) in the root LDI; at any time
code it is re-evaluated on the object's triangle at that time, which covers rigid motion
(xforms), deformation (point samples) and velocities alike, as the scene adapter evaluates them.
World space, scene units, float64.
"""

from __future__ import annotations

import numpy as np

from usd_plugin.snapshot import SceneSnapshot


def object_triangles(snapshot: SceneSnapshot, object_id: np.ndarray, prim_id: np.ndarray) -> np.ndarray:
    """(n, 3, 3) float64 world-space corners of triangles given by (object id, triangle id), NaN
    where the object is absent from the snapshot (it became invisible)."""
    out = np.full((object_id.shape[0], 3, 3), np.nan)
    by_id = {m.object_id: m for m in snapshot.meshes}
    for oid in np.unique(object_id):
        m = by_id.get(int(oid))
        if m is not None:
            sel = np.nonzero(object_id == oid)[0]
            out[sel] = m.points[m.triangles[prim_id[sel]]]
    return out


def surface_points(snapshot: SceneSnapshot, object_id: np.ndarray, prim_id: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(n, 3) float64 world positions of surface points in ``snapshot``.

    object_id, prim_id: (n,) int; bary: (n, 2) float. Points whose object is absent from the
    snapshot (it became invisible) are NaN.
    """
    tri = object_triangles(snapshot, object_id, prim_id)
    u = bary[:, 0:1].astype(np.float64)
    v = bary[:, 1:2].astype(np.float64)
    return (1.0 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]
