"""The embree scene of one snapshot: closest hits, all hits along a ray, shadow queries.

embree (through embreex) works in float32; every hit it reports is re-intersected here in
float64 against the item's float64 triangle (Möller–Trumbore), so distances, positions and
barycentrics are float64-accurate and independent of where a re-cast ray started. Ray time is
fixed in embree: a moving scene is one :class:`RayScene` per time (DESIGN.md, embree facts).

Camera-relative: embree sees the vertices and ray origins minus :attr:`RayScene.origin` (the
snapshot camera's position), subtracted in float64 before the cast to float32, and ray offsets
grow with the distance from that origin (:meth:`RayScene.offset_at`). A set 1e7 units from the
world origin then traces with the precision it has at the origin (float32 spacing relative to
the camera distance, ~6e-8 of it), not with the ~1 unit spacing of float32 at 1e7.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from embreex import mesh_construction, rtcore_scene

from usd_plugin.snapshot import MeshItem, SceneSnapshot

#: rays per embree call; bounds the temporary memory of a batch (~200 B per ray)
RAY_BATCH = 1 << 20
#: re-casts allowed per layer to step over repeated hits of one surface
MAX_REPEATS = 8


@dataclass
class Hits:
    """Closest hits of n rays; misses have ``item = -1`` and ``t = inf``.

    t: (n,) float64 ray parameter in scene units along unit directions;
    item: (n,) int32 index into ``snapshot.meshes``; prim: (n,) int32 triangle index in the item;
    bary: (n, 2) float64 (u, v) with p = (1 - u - v) p0 + u p1 + v p2.
    """

    t: np.ndarray
    item: np.ndarray
    prim: np.ndarray
    bary: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.item >= 0


class RayScene:
    """An embree scene built from a :class:`SceneSnapshot` (one embree geometry per item)."""

    def __init__(self, snapshot: SceneSnapshot):
        self.snapshot = snapshot
        self._scene = rtcore_scene.EmbreeScene()
        self._items: list[MeshItem] = []
        self._geom_to_item: list[int] = []
        #: (3,) float64 world point subtracted from everything embree sees: the camera position
        self.origin = np.array(snapshot.camera.world_from_camera[:3, 3], np.float64)
        if not np.all(np.isfinite(self.origin)):
            self.origin = np.zeros(3)
        for index, item in enumerate(snapshot.meshes):
            if item.triangle_count == 0:
                continue
            vertices = np.ascontiguousarray(item.points - self.origin, dtype=np.float32)
            indices = np.ascontiguousarray(item.triangles, dtype=np.int32)
            mesh_construction.TriangleMesh(self._scene, vertices, indices)
            self._geom_to_item.append(index)
        self._geom_to_item_arr = np.asarray(self._geom_to_item + [-1], np.int32)
        # all triangles' float64 corners in one table, so a hit's triangle is one gather
        counts = [m.triangle_count for m in snapshot.meshes]
        self._tri_offset = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64) if counts else np.zeros(0, np.int64)
        self._tri = (
            np.concatenate([m.points[m.triangles] for m in snapshot.meshes if m.triangle_count])
            if sum(counts) else np.zeros((0, 3, 3))
        )
        lo, hi = snapshot.bounds()
        #: scene extent in scene units; sets the absolute part of ray offsets
        self.extent = float(np.max(hi - lo)) if np.all(np.isfinite(hi - lo)) else 1.0

    # -- queries -----------------------------------------------------------------------------

    def intersect(self, origins: np.ndarray, directions: np.ndarray, tmax=None, tmin=None) -> Hits:
        """Closest hits of rays (n, 3) float64 origins and unit directions; ``tmax`` (n,) optional.

        With ``tmin`` (n,) the ray is the segment ``[tmin, tmax]`` (a camera's clipping range,
        :meth:`planner.camera.ThinLensCamera.clip_distances`): it starts at ``tmin`` and a hit
        whose float64 distance lies outside the segment is a miss; ``t`` is still measured from
        ``origins``.
        """
        if tmin is not None:
            tmin = np.broadcast_to(np.asarray(tmin, np.float64), origins.shape[:1])
            far = np.full(origins.shape[0], np.inf) if tmax is None else np.broadcast_to(np.asarray(tmax, np.float64), tmin.shape)
            start = np.where(np.isfinite(tmin), tmin, 0.0)  # an empty segment (tmin = inf) casts nothing useful
            h = self.intersect(origins + directions * start[:, None], directions, np.maximum(far - start, 0.0))
            t = h.t + start
            keep = h.hit & (t <= far) & (far > tmin)
            return Hits(np.where(keep, t, np.inf), np.where(keep, h.item, -1), np.where(keep, h.prim, -1),
                        np.where(keep[:, None], h.bary, 0.0))
        n = origins.shape[0]
        t = np.full(n, np.inf)
        item = np.full(n, -1, np.int32)
        prim = np.full(n, -1, np.int32)
        bary = np.zeros((n, 2))
        for s in range(0, n, RAY_BATCH):
            e = min(n, s + RAY_BATCH)
            kwargs = {}
            if tmax is not None:
                kwargs["dists"] = np.ascontiguousarray(np.minimum(tmax[s:e], 3.0e38), np.float32)
            res = self._scene.run(
                self._local(origins[s:e]),
                np.ascontiguousarray(directions[s:e], np.float32),
                output=1,
                **kwargs,
            )
            geom = res["geomID"]
            ok = geom >= 0
            item[s:e] = np.where(ok, self._geom_to_item_arr[geom], -1)
            prim[s:e] = np.where(ok, res["primID"], -1)
        hit = np.nonzero(item >= 0)[0]
        if hit.size:
            th, uv = self.refine(origins[hit], directions[hit], item[hit], prim[hit])
            t[hit] = th
            bary[hit] = uv
        return Hits(t, item, prim, bary)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """(n,) bool: whether anything lies on each ray before ``tmax`` (scene units)."""
        n = origins.shape[0]
        out = np.zeros(n, bool)
        for s in range(0, n, RAY_BATCH):
            e = min(n, s + RAY_BATCH)
            res = self._scene.run(
                self._local(origins[s:e]),
                np.ascontiguousarray(directions[s:e], np.float32),
                dists=np.ascontiguousarray(np.minimum(tmax[s:e], 3.0e38), np.float32),
                query="OCCLUDED",
            )
            out[s:e] = np.asarray(res) >= 0
        return out

    def _local(self, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) float64 → embree's camera-relative float32 frame."""
        return np.ascontiguousarray(np.asarray(points, np.float64) - self.origin, np.float32)

    def ray_offset(self, t: np.ndarray) -> np.ndarray:
        """Step (scene units) past a hit at distance ``t`` from :attr:`origin` (or from a ray
        origin near it) that clears float32 self-hits."""
        return 1.0e-5 * self.extent + 2.0e-6 * np.abs(t)

    def offset_at(self, points: np.ndarray) -> np.ndarray:
        """(n,) :meth:`ray_offset` for rays leaving world ``points`` (n, 3): it grows with their
        distance from :attr:`origin`, where embree's float32 coordinates are coarser."""
        return self.ray_offset(np.linalg.norm(np.asarray(points, np.float64) - self.origin, axis=-1))

    def all_hits(self, origins, directions, max_layers: int, t_range=None) -> list[Hits]:
        """Every surface along each ray, front to back, up to ``max_layers`` (paper §3.1, LDI).

        Rays are re-cast from just past each hit (a step growing with the distance from the
        origin, :meth:`ray_offset`); a repeat of the previous layer's triangle, or a hit no
        farther than one step beyond it (a ray through a shared edge), is skipped and the ray
        re-cast. ``t_range = (t_near, t_far)``, (n,) each, clips every ray to that segment (the
        camera's clippingRange). Returns one :class:`Hits` per non-empty layer, ``t`` measured
        from the original origins.
        """
        n = origins.shape[0]
        t_near, t_far = (np.zeros(n), None) if t_range is None else (
            np.broadcast_to(np.asarray(t, np.float64), (n,)) for t in t_range)
        travelled = np.array(t_near, np.float64)
        last_key = np.full(n, -1, np.int64)
        last_t = np.full(n, -np.inf)
        active = np.arange(n)
        layers: list[Hits] = []
        for _ in range(max_layers):
            layer = _empty_hits(n)
            pending = active
            for _retry in range(MAX_REPEATS):
                if pending.size == 0:
                    break
                o = origins[pending] + directions[pending] * travelled[pending, None]
                if t_far is None:
                    h = self.intersect(o, directions[pending])
                else:
                    h = self.intersect(o, directions[pending], t_far[pending] - travelled[pending], 0.0)
                t_abs = travelled[pending] + h.t
                key = h.item.astype(np.int64) * (1 << 32) + h.prim
                near = t_abs - last_t[pending] <= self.ray_offset(t_abs)
                repeat = h.hit & ((key == last_key[pending]) | near)
                accept = h.hit & ~repeat
                idx = pending[accept]
                layer.t[idx] = t_abs[accept]
                layer.item[idx] = h.item[accept]
                layer.prim[idx] = h.prim[accept]
                layer.bary[idx] = h.bary[accept]
                last_key[idx] = key[accept]
                last_t[idx] = t_abs[accept]
                moved = pending[h.hit]
                travelled[moved] = t_abs[h.hit] + self.ray_offset(t_abs[h.hit])
                pending = pending[repeat]
            active = np.nonzero(layer.hit)[0]
            if active.size == 0:
                break
            layers.append(layer)
        return layers

    # -- float64 geometry ----------------------------------------------------------------------

    def triangle_points(self, item: np.ndarray, prim: np.ndarray) -> np.ndarray:
        """(n, 3, 3) float64 corners of the given triangles."""
        return self._tri[self._tri_offset[item] + prim]

    def refine(self, origins, directions, item, prim):
        """Float64 Möller–Trumbore on the hit triangles: (t (n,), bary (n, 2))."""
        tri = self.triangle_points(item, prim)
        e1 = tri[:, 1] - tri[:, 0]
        e2 = tri[:, 2] - tri[:, 0]
        pvec = np.cross(directions, e2)
        det = np.einsum("ij,ij->i", e1, pvec)
        det = np.where(np.abs(det) < 1e-300, 1e-300, det)
        tvec = origins - tri[:, 0]
        u = np.einsum("ij,ij->i", tvec, pvec) / det
        qvec = np.cross(tvec, e1)
        v = np.einsum("ij,ij->i", directions, qvec) / det
        t = np.einsum("ij,ij->i", e2, qvec) / det
        return t, np.stack([u, v], axis=-1)

    def surface(self, hits: Hits, origins, directions):
        """World position (n, 3), unit geometric normal (n, 3) of hit triangles (float64).

        The normal is the triangle's outward one (counter-clockwise front); positions are
        evaluated from barycentrics, not from ``o + t d``, so they lie on the triangle.
        """
        tri = self.triangle_points(hits.item, hits.prim)
        u, v = hits.bary[:, 0:1], hits.bary[:, 1:2]
        position = (1.0 - u - v) * tri[:, 0] + u * tri[:, 1] + v * tri[:, 2]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)
        return position, n


def _empty_hits(n: int) -> Hits:
    return Hits(np.full(n, np.inf), np.full(n, -1, np.int32), np.full(n, -1, np.int32), np.zeros((n, 2)))
