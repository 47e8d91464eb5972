"""Polygon mesh triangulation (``UsdGeom.Mesh`` faces -> triangles), vectorised per face size.

Every face of ``faceVertexCounts`` / ``faceVertexIndices`` becomes triangles, in face order:

- triangles are copied; convex n-gons are fanned from their first vertex, ``(0, i, i + 1)``;
- concave n-gons are ear-clipped (mapbox_earcut) in the face's best-fit plane, whose normal is
  Newell's normal (so the result keeps the authored winding);
- faces with fewer than 3 distinct vertices and the faces listed in ``holeIndices`` are skipped;
  fan triangles that repeat a vertex are dropped.

Winding is as authored (counter-clockwise seen from the front for ``rightHanded``);
:func:`flip_winding` reverses it for ``leftHanded`` or mirroring transforms.
"""

from __future__ import annotations

from dataclasses import dataclass

import mapbox_earcut
import numpy as np

# Relative tolerance of the convexity test: a turn of cross product above
# -CONVEX_EPS * (edge length)^2 still counts as convex (collinear vertices are fine for a fan).
CONVEX_EPS = 1e-9


@dataclass(frozen=True)
class Triangulation:
    """Triangles of a polygon mesh.

    ``triangles`` (M, 3) int32 point indices; ``face_index`` (M,) int32 authored face of each
    triangle (non-decreasing); ``corner_fv`` (M, 3) int32 face-varying slot (index into
    ``faceVertexIndices``) of each corner, to expand ``faceVarying`` primvars.
    """

    triangles: np.ndarray
    face_index: np.ndarray
    corner_fv: np.ndarray

    @property
    def count(self) -> int:
        return int(self.triangles.shape[0])


def flip_winding(corners: np.ndarray) -> np.ndarray:
    """Swap corners 1 and 2 of (M, 3, ...) per-corner data (reverses the winding)."""
    return corners[:, [0, 2, 1]]


def newell_normals(polys: np.ndarray) -> np.ndarray:
    """Newell normals (F, 3) float64 of polygons (F, n, 3); length = twice the polygon area."""
    nxt = np.roll(polys, -1, axis=1)
    return np.cross(polys, nxt).sum(axis=1)


def plane_basis(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (u, v), (F, 3) each, with ``u x v`` along each (non-zero) normal (F, 3)."""
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    helper = np.zeros_like(n)
    helper[np.arange(len(n)), np.argmin(np.abs(n), axis=1)] = 1.0
    u = np.cross(helper, n)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-300)
    return u, np.cross(n, u)


def _project(polys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2D coordinates (F, n, 2) in each polygon's Newell plane, and the (F,) degenerate mask."""
    normals = newell_normals(polys)
    flat = np.linalg.norm(normals, axis=1) <= 1e-300
    u, v = plane_basis(normals)
    centred = polys - polys.mean(axis=1, keepdims=True)
    q = np.stack([np.einsum("fnk,fk->fn", centred, u), np.einsum("fnk,fk->fn", centred, v)], -1)
    return q, flat


def convex_mask(q: np.ndarray) -> np.ndarray:
    """(F,) bool: 2D polygons (F, n, 2), counter-clockwise, turn left (or straight) at every vertex."""
    e = np.roll(q, -1, axis=1) - q
    e_next = np.roll(e, -1, axis=1)
    turn = e[..., 0] * e_next[..., 1] - e[..., 1] * e_next[..., 0]
    scale = (e**2).sum(axis=-1).max(axis=1, keepdims=True)
    return np.all(turn >= -CONVEX_EPS * scale, axis=1)


def _earcut(q: np.ndarray) -> np.ndarray:
    """Local corner indices (T, 3) of an ear-clipped 2D polygon (n, 2), counter-clockwise."""
    flat = mapbox_earcut.triangulate_float64(q, np.array([len(q)], dtype=np.uint32))
    tri = np.asarray(flat, dtype=np.int64).reshape(-1, 3)
    a, b, c = q[tri[:, 0]], q[tri[:, 1]], q[tri[:, 2]]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    tri[area < 0] = tri[area < 0][:, [0, 2, 1]]
    return tri


def _fan(n: int) -> np.ndarray:
    """Local corner indices (n - 2, 3) of a fan from corner 0."""
    i = np.arange(1, n - 1)
    return np.stack([np.zeros_like(i), i, i + 1], axis=1)


def _faces_of_size(n, faces, fv_start, indices, points):
    """Triangles (local corner ids) of the faces ``faces`` that all have ``n`` vertices.

    Returns (face ids (T,), face-varying slots (T, 3)) for the kept triangles.
    """
    fv = fv_start[faces][:, None] + np.arange(n)  # (F, n)
    if n == 3:
        return faces, fv
    q, flat = _project(points[indices[fv]])
    convex = convex_mask(q) | flat
    out_faces, out_fv = [], []
    fan = _fan(n)
    conv = np.nonzero(convex)[0]
    if len(conv):
        out_faces.append(np.repeat(faces[conv], n - 2))
        out_fv.append(fv[conv][:, fan].reshape(-1, 3))
    for k in np.nonzero(~convex)[0]:
        local = _earcut(q[k])
        out_faces.append(np.full(len(local), faces[k]))
        out_fv.append(fv[k][local])
    return np.concatenate(out_faces), np.concatenate(out_fv)


def triangulate(
    counts: np.ndarray, indices: np.ndarray, points: np.ndarray, holes=()
) -> Triangulation:
    """Triangulate a polygon mesh.

    ``counts`` (F,) int faceVertexCounts, ``indices`` (sum(counts),) int faceVertexIndices,
    ``points`` (N, 3) float64 (only used to find concave faces and their ears), ``holes`` face
    indices to skip. The caller checks that the arrays are consistent (see :func:`check_topology`).
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    fv_start = np.concatenate([[0], np.cumsum(counts)[:-1]]) if len(counts) else counts
    keep = counts >= 3
    if len(holes):
        hole = np.asarray(holes, dtype=np.int64)
        keep[hole[(hole >= 0) & (hole < len(counts))]] = False
    all_faces, all_fv = [], []
    for n in np.unique(counts[keep]):
        faces = np.nonzero(keep & (counts == n))[0]
        f, fv = _faces_of_size(int(n), faces, fv_start, indices, points)
        all_faces.append(f)
        all_fv.append(fv)
    if not all_faces:
        empty = np.zeros((0, 3), np.int32)
        return Triangulation(empty, np.zeros(0, np.int32), empty)
    faces = np.concatenate(all_faces)
    fv = np.concatenate(all_fv)
    order = np.argsort(faces, kind="stable")
    faces, fv = faces[order], fv[order]
    tris = indices[fv]
    ok = (tris[:, 0] != tris[:, 1]) & (tris[:, 1] != tris[:, 2]) & (tris[:, 0] != tris[:, 2])
    return Triangulation(
        tris[ok].astype(np.int32), faces[ok].astype(np.int32), fv[ok].astype(np.int32)
    )


def check_topology(counts: np.ndarray, indices: np.ndarray, n_points: int) -> str | None:
    """Why the mesh topology is invalid (``'faceVertexCounts'`` / ``'faceVertexIndices'`` and a
    reason), or None when it is usable."""
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if np.any(counts < 0):
        return "faceVertexCounts has negative counts"
    if int(counts.sum()) != len(indices):
        return (
            f"faceVertexCounts sums to {int(counts.sum())} but faceVertexIndices has "
            f"{len(indices)} entries"
        )
    if len(indices) and (indices.min() < 0 or indices.max() >= n_points):
        return f"faceVertexIndices refers to points outside 0..{n_points - 1}"
    return None
