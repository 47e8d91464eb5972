"""Tessellation of the UsdGeom implicit surfaces: Cube, Sphere, Cylinder(_1), Cone, Capsule(_1), Plane.

All shapes are built in the prim's local frame (scene units) with counter-clockwise triangles
seen from outside (outward geometric normals). The triangle count and order depend only on the
module constants below, never on the size attributes, so an animated radius keeps the topology
constant (see :mod:`usd_plugin.snapshot`).

Tessellation density (module constants):

- sphere: ``SPHERE_SEGMENTS`` = 48 around the axis x ``SPHERE_RINGS`` = 24 from pole to pole
  (2 x 48 pole triangles + 22 x 48 quads = 2208 triangles);
- cylinder and cone: ``ROUND_SEGMENTS`` = 48 around the axis, plus capped ends;
- capsule: ``ROUND_SEGMENTS`` around, ``CAPSULE_RINGS`` = 12 rings per hemisphere;
- cube: 12 triangles, plane: 2 triangles.

Each builder returns ``(points (N, 3) float64, triangles (M, 3) int32, face_index (M,) int32)``;
a "face" is one quad (or pole / cap triangle) of the tessellation, so the two triangles of a
quad share a face index.
"""

from __future__ import annotations

import numpy as np

SPHERE_SEGMENTS = 48
SPHERE_RINGS = 24
ROUND_SEGMENTS = 48
CAPSULE_RINGS = 12


def _orient(points: np.ndarray, axis: str) -> np.ndarray:
    """Map shapes built around +Z to ``axis`` by a cyclic (orientation-preserving) permutation."""
    a, b, c = points[:, 0], points[:, 1], points[:, 2]
    if axis == "X":
        return np.stack([c, a, b], axis=1)
    if axis == "Y":
        return np.stack([b, c, a], axis=1)
    return points


def _quads(ring0: np.ndarray, ring1: np.ndarray) -> np.ndarray:
    """Triangles (2 S, 3) joining two closed rings of S vertex ids; ring1 is further along +Z."""
    a, b = ring0, np.roll(ring0, -1)
    c, d = np.roll(ring1, -1), ring1
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3)


def _fan_cap(centre: int, ring: np.ndarray, top: bool) -> np.ndarray:
    """Triangles (S, 3) closing a ring around ``centre``; normal +Z if ``top`` else -Z."""
    nxt = np.roll(ring, -1)
    c = np.full_like(ring, centre)
    return np.stack([c, ring, nxt] if top else [c, nxt, ring], axis=1)


def _surface_of_revolution(profile: np.ndarray, segments: int) -> tuple:
    """Revolve a (K, 2) profile of (radius, z), bottom to top, about +Z.

    End points with radius 0 become single pole vertices; other ends are capped with a centre
    vertex. Returns (points, triangles, face_index).
    """
    phi = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    cos, sin = np.cos(phi), np.sin(phi)
    pts, rings = [], []
    for r, z in profile:
        start = sum(len(p) for p in pts)
        if r == 0.0 and (len(rings) == 0 or len(rings) == len(profile) - 1):
            pts.append(np.array([[0.0, 0.0, z]]))
            rings.append(np.full(segments, start))
        else:
            pts.append(np.stack([r * cos, r * sin, np.full(segments, z)], 1))
            rings.append(start + np.arange(segments))
    tris, faces, face = [], [], 0
    points = np.concatenate(pts)

    def add(t, per_face):
        nonlocal face
        tris.append(t)
        faces.append(face + np.arange(len(t)) // per_face)
        face += len(t) // per_face

    for k, (ring, pole) in enumerate(((rings[0], profile[0]), (rings[-1], profile[-1]))):
        if pole[0] != 0.0:  # a flat cap at this end
            centre = len(points)
            points = np.vstack([points, [[0.0, 0.0, pole[1]]]])
            add(_fan_cap(centre, ring, top=(k == 1)), 1)
    for r0, r1 in zip(rings[:-1], rings[1:]):
        t = _quads(r0, r1)
        if r0[0] == r0[1] or r1[0] == r1[1]:  # pole row: drop the degenerate half of each quad
            keep = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
            add(t[keep], 1)
        else:
            add(t, 2)
    return points, np.concatenate(tris).astype(np.int32), np.concatenate(faces).astype(np.int32)


def sphere(radius: float) -> tuple:
    """UV sphere of ``radius`` about the origin, poles on local Z."""
    theta = np.linspace(np.pi, 0.0, SPHERE_RINGS + 1)
    profile = np.stack([radius * np.sin(theta), radius * np.cos(theta)], 1)
    profile[0, 0] = profile[-1, 0] = 0.0
    return _surface_of_revolution(profile, SPHERE_SEGMENTS)


def cylinder(radius_bottom: float, radius_top: float, height: float, axis: str = "Z") -> tuple:
    """Capped cylinder (or frustum) of ``height`` centred on the origin along ``axis``."""
    h = 0.5 * height
    profile = np.array([[radius_bottom, -h], [radius_top, h]], dtype=np.float64)
    p, t, f = _surface_of_revolution(profile, ROUND_SEGMENTS)
    return _orient(p, axis), t, f


def cone(radius: float, height: float, axis: str = "Z") -> tuple:
    """Cone with its base (``radius``) at -height/2 and apex at +height/2 along ``axis``."""
    h = 0.5 * height
    profile = np.array([[radius, -h], [0.0, h]], dtype=np.float64)
    p, t, f = _surface_of_revolution(profile, ROUND_SEGMENTS)
    return _orient(p, axis), t, f


def capsule(radius_bottom: float, radius_top: float, height: float, axis: str = "Z") -> tuple:
    """Capsule: a spine of ``height`` between hemispheres of the two radii, along ``axis``.

    With different radii (``Capsule_1``) the caps are hemispheres centred on the spine ends and
    the body is the frustum joining their equators.
    """
    h = 0.5 * height
    a = np.linspace(-0.5 * np.pi, 0.0, CAPSULE_RINGS + 1)
    bottom = np.stack([radius_bottom * np.cos(a), -h + radius_bottom * np.sin(a)], 1)
    b = np.linspace(0.0, 0.5 * np.pi, CAPSULE_RINGS + 1)
    top = np.stack([radius_top * np.cos(b), h + radius_top * np.sin(b)], 1)
    profile = np.vstack([bottom, top])
    profile[0, 0] = profile[-1, 0] = 0.0
    p, t, f = _surface_of_revolution(profile, ROUND_SEGMENTS)
    return _orient(p, axis), t, f


def cube(size: float) -> tuple:
    """Axis-aligned cube of edge ``size`` centred on the origin (8 points, 12 triangles)."""
    s = 0.5 * size
    corners = np.array([[x, y, z] for x in (-s, s) for y in (-s, s) for z in (-s, s)])
    quads = np.array(
        [
            [0, 1, 3, 2],  # -X
            [4, 6, 7, 5],  # +X
            [0, 4, 5, 1],  # -Y
            [2, 3, 7, 6],  # +Y
            [0, 2, 6, 4],  # -Z
            [1, 5, 7, 3],  # +Z
        ]
    )
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
    return corners, tris.astype(np.int32), np.repeat(np.arange(6), 2).astype(np.int32)


def plane(width: float, length: float, axis: str = "Z") -> tuple:
    """Rectangle through the origin facing +``axis`` (UsdGeom.Plane).

    ``width`` runs along X for axis Z or Y and along Z for axis X; ``length`` along Y for axis Z
    or X and along Z for axis Y.
    """
    w, l = 0.5 * width, 0.5 * length
    if axis == "Z":
        a, b = w, l  # canonical a -> X, b -> Y
    else:
        a, b = l, w  # X: a -> Y, b -> Z ; Y: a -> Z, b -> X
    quad = np.array([[-a, -b, 0.0], [a, -b, 0.0], [a, b, 0.0], [-a, b, 0.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    return _orient(quad, axis), tris, np.zeros(2, np.int32)


def closed_volume(points: np.ndarray, triangles: np.ndarray) -> float:
    """Signed volume (scene units^3) enclosed by a closed triangle mesh; > 0 for outward winding."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)
