"""Local-space geometry of one gprim, with its topology and appearance cached at open.

A *source* knows the gprim's triangles (fixed for the life of a Scene), its appearance, and how
to produce its local-space points (N, 3) float64 at any time. Placing it in the world (xforms,
instancing, visibility) is the job of :mod:`usd_plugin.items`.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, UsdGeom

from . import implicit
from .errors import SceneError
from .geometry import Triangulation, check_topology, flip_winding, triangulate
from .materials import Appearance, MaterialReader
from .sampling import attr_sample_times, points_at

IMPLICIT_TYPES = ("Cube", "Sphere", "Cylinder", "Cylinder_1", "Cone", "Capsule", "Capsule_1", "Plane")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


class GprimSource:
    """Common part: triangulation, appearance and the winding-flipped copies of both."""

    prim: Usd.Prim
    path: str
    tri: Triangulation
    appearance: Appearance
    left_handed: bool = False

    def _finish(self, tri: Triangulation, appearance: Appearance) -> None:
        self.tri = tri
        self.appearance = appearance
        self._flipped: dict[bool, tuple] = {}

    def corners(self, flip: bool) -> tuple:
        """(triangles, corner_colors, corner_uvs) with the winding reversed when ``flip``."""
        if flip not in self._flipped:
            tris = self.tri.triangles
            cols = self.appearance.corner_colors
            uvs = self.appearance.corner_uvs
            if flip:
                tris, cols = flip_winding(tris), flip_winding(cols)
                uvs = None if uvs is None else flip_winding(uvs)
            self._flipped[flip] = (
                _readonly(tris), _readonly(cols), None if uvs is None else _readonly(uvs)
            )
        return self._flipped[flip]

    @property
    def face_index(self) -> np.ndarray:
        return self.tri.face_index


class MeshSource(GprimSource):
    """A ``UsdGeom.Mesh``: its control cage triangulated once (subdivision is not refined)."""

    def __init__(self, prim: Usd.Prim, reader: MaterialReader, t_open: float, tcps: float):
        self.prim, self.path, self._tcps = prim, str(prim.GetPath()), tcps
        mesh = self.mesh = UsdGeom.Mesh(prim)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(t_open) or [], np.int64)
        indices = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(t_open) or [], np.int64)
        points = points_at(mesh, t_open, t_open, tcps)
        if points is None or len(points) == 0:
            raise ValueError(f"mesh {self.path} has no points: skipped")
        why = check_topology(counts, indices, len(points))
        if why:
            raise ValueError(f"mesh {self.path}.{why}: skipped")
        holes = np.asarray(mesh.GetHoleIndicesAttr().Get(t_open) or [], np.int64)
        finite = np.where(np.isfinite(points), points, 0.0)
        tri = triangulate(counts, indices, finite, holes)
        self.n_points = len(points)
        self._counts, self._indices = counts, indices
        self.left_handed = mesh.GetOrientationAttr().Get(t_open) == UsdGeom.Tokens.leftHanded
        self._topology_attrs = (mesh.GetFaceVertexCountsAttr(), mesh.GetFaceVertexIndicesAttr())
        self._varying_topology = any(a.ValueMightBeTimeVarying() for a in self._topology_attrs)
        self._motion_attrs = (mesh.GetPointsAttr(), mesh.GetVelocitiesAttr(),
                              mesh.GetAccelerationsAttr())
        self.varies = self._varying_topology or mesh.GetVelocitiesAttr().HasAuthoredValue() or any(
            a.ValueMightBeTimeVarying() for a in self._motion_attrs)
        moving = mesh.GetVelocitiesAttr().HasAuthoredValue() or any(
            a.ValueMightBeTimeVarying() for a in self._motion_attrs)
        self._static = None if moving else _readonly(points)
        self._static_finite = bool(np.all(np.isfinite(points)))
        self._finish(tri, reader.appearance(prim, tri, tri.count, len(counts), len(points)))

    def sample_times(self, t0: float, t1: float) -> set[float]:
        """Authored sample times in [t0, t1] that can change the points."""
        out: set[float] = set()
        for a in self._motion_attrs + self._topology_attrs:
            out |= attr_sample_times(a, t0, t1)
        return out

    def check_topology(self, time: float) -> None:
        """SceneError when faceVertexCounts / faceVertexIndices at ``time`` differ from open."""
        if not self._varying_topology:
            return
        counts = np.asarray(self._topology_attrs[0].Get(time) or [], np.int64)
        indices = np.asarray(self._topology_attrs[1].Get(time) or [], np.int64)
        if not (np.array_equal(counts, self._counts) and np.array_equal(indices, self._indices)):
            raise SceneError(
                f"{self.path}.faceVertexCounts / faceVertexIndices change at time {time:g}: "
                "minwarp needs the topology (triangulation) to stay the same at every time"
            )

    def local_points(self, time: float, base_time: float) -> np.ndarray:
        """(N, 3) float64 local-space points at ``time``; SceneError if non-finite or resized."""
        self.check_topology(time)
        if self._static is not None:
            if self._static_finite:
                return self._static
            pts = self._static
        else:
            pts = points_at(self.mesh, time, base_time, self._tcps)
            if pts is None or len(pts) != self.n_points:
                n = 0 if pts is None else len(pts)
                raise SceneError(
                    f"{self.path}.points has {n} points at time {time:g} but {self.n_points} at "
                    "the start: minwarp needs the topology to stay the same at every time"
                )
        bad = int(np.count_nonzero(~np.isfinite(pts)))
        if bad:
            raise SceneError(f"{self.path}.points has {bad} non-finite values at time {time:g}")
        return pts


def _implicit_params(prim: Usd.Prim, time: float) -> tuple[str, dict]:
    """(type name, {attribute: value}) of an implicit gprim at ``time``."""
    t = str(prim.GetTypeName())
    if t == "Cube":
        return t, {"size": UsdGeom.Cube(prim).GetSizeAttr().Get(time)}
    if t == "Sphere":
        return t, {"radius": UsdGeom.Sphere(prim).GetRadiusAttr().Get(time)}
    if t == "Plane":
        p = UsdGeom.Plane(prim)
        return t, {"width": p.GetWidthAttr().Get(time), "length": p.GetLengthAttr().Get(time),
                   "axis": p.GetAxisAttr().Get(time)}
    schema = {"Cylinder": UsdGeom.Cylinder, "Cone": UsdGeom.Cone, "Capsule": UsdGeom.Capsule,
              "Cylinder_1": getattr(UsdGeom, "Cylinder_1", None),
              "Capsule_1": getattr(UsdGeom, "Capsule_1", None)}[t](prim)
    params = {"height": schema.GetHeightAttr().Get(time), "axis": schema.GetAxisAttr().Get(time)}
    if t.endswith("_1"):
        params["radiusBottom"] = schema.GetRadiusBottomAttr().Get(time)
        params["radiusTop"] = schema.GetRadiusTopAttr().Get(time)
    else:
        params["radius"] = schema.GetRadiusAttr().Get(time)
    return t, params


def _tessellate(t: str, p: dict) -> tuple:
    """(points, triangles, face_index) of an implicit shape with parameters ``p``."""
    if t == "Cube":
        return implicit.cube(p["size"])
    if t == "Sphere":
        return implicit.sphere(p["radius"])
    if t == "Plane":
        return implicit.plane(p["width"], p["length"], p["axis"])
    rb, rt = (p["radiusBottom"], p["radiusTop"]) if "radiusTop" in p else (p["radius"],) * 2
    if t.startswith("Cylinder"):
        return implicit.cylinder(rb, rt, p["height"], p["axis"])
    if t == "Cone":
        return implicit.cone(rb, p["height"], p["axis"])
    return implicit.capsule(rb, rt, p["height"], p["axis"])


class ImplicitSource(GprimSource):
    """An implicit surface (Cube, Sphere, Cylinder, Cone, Capsule, Plane), tessellated."""

    def __init__(self, prim: Usd.Prim, reader: MaterialReader, t_open: float):
        self.prim, self.path = prim, str(prim.GetPath())
        self.type_name, params = _implicit_params(prim, t_open)
        self._attrs = [prim.GetAttribute(name) for name in params]
        self.varies = any(a.ValueMightBeTimeVarying() for a in self._attrs)
        self._cache: dict[tuple, np.ndarray] = {}
        pts, tris, faces = _tessellate(self.type_name, params)
        tri = Triangulation(tris, faces, tris)
        self._finish(tri, reader.appearance(prim, None, tri.count))

    def sample_times(self, t0: float, t1: float) -> set[float]:
        out: set[float] = set()
        for a in self._attrs:
            out |= attr_sample_times(a, t0, t1)
        return out

    def check_topology(self, time: float) -> None:
        """Implicit prims keep their tessellation topology (fixed segment counts)."""

    def local_points(self, time: float, base_time: float) -> np.ndarray:
        """(N, 3) float64 local points of the tessellation at ``time``."""
        t, params = _implicit_params(self.prim, time)
        for name, value in params.items():
            if name != "axis" and not np.isfinite(value):
                raise SceneError(f"{self.path}.{name} is not finite at time {time:g}")
        key = tuple(params.values())
        if key not in self._cache:
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = _readonly(_tessellate(t, params)[0])
        return self._cache[key]
