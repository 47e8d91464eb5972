"""Render items: gprims placed in the world, PointInstancer instances expanded.

Discovered once at open (:func:`discover`), in traversal order with instance proxies, so native
instances are expanded and object ids are stable. Each item is re-evaluated per time code
(visibility, points, transforms); an item whose inputs cannot change over time is evaluated once
and its :class:`~usd_plugin.snapshot.MeshItem` reused, so a second snapshot of a static scene
costs almost nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from pxr import Usd, UsdGeom, UsdShade

from .errors import SceneError
from .lights import is_light, light_kind, unsupported_reason
from .materials import MaterialReader
from .sampling import (
    attr_sample_times,
    matrix_from_gf,
    transform_points,
    visibility_might_vary,
    visibility_sample_times,
    xform_might_vary,
    xform_sample_times,
)
from .snapshot import MeshItem
from .sources import IMPLICIT_TYPES, GprimSource, ImplicitSource, MeshSource

DROPPED_PURPOSES = ("proxy", "guide")  # Hydra's render view keeps 'default' and 'render'


def make_item(source: GprimSource, path: str, object_id: int, world_from_local: np.ndarray,
              local: np.ndarray, time: float, culprit: str) -> MeshItem:
    """A MeshItem of ``source`` placed by (4, 4) ``world_from_local``; flips mirrored winding."""
    world = transform_points(world_from_local, local)
    if not np.all(np.isfinite(world)):
        raise SceneError(f"{culprit} gives a non-finite world transform at time {time:g}")
    world.setflags(write=False)
    flip = source.left_handed != bool(np.linalg.det(world_from_local[:3, :3]) < 0.0)
    tris, cols, uvs = source.corners(flip)
    app = source.appearance
    return MeshItem(
        prim_path=path, object_id=object_id, points=world, triangles=tris,
        face_index=source.face_index, corner_colors=cols, corner_uvs=uvs,
        texture=app.texture, material_path=app.material_path, dielectric=app.dielectric,
    )


def _visible(prim: Usd.Prim, time: float) -> bool:
    return UsdGeom.Imageable(prim).ComputeVisibility(time) != UsdGeom.Tokens.invisible


class GprimItem:
    """One gprim (mesh or implicit) placed by its local-to-world transform."""

    def __init__(self, source: GprimSource, object_id: int):
        self.source, self.object_id, self.prim = source, object_id, source.prim
        self.varies = source.varies or xform_might_vary(self.prim) or visibility_might_vary(
            self.prim)
        self._cached: list[MeshItem] | None = None

    def evaluate(self, time: float, base_time: float, xf: UsdGeom.XformCache) -> list[MeshItem]:
        """[] when invisible at ``time``, else [the MeshItem]."""
        if self._cached is not None:
            return self._cached
        out: list[MeshItem] = []
        if _visible(self.prim, time):
            m = matrix_from_gf(xf.GetLocalToWorldTransform(self.prim))
            local = self.source.local_points(time, base_time)
            out = [make_item(self.source, self.source.path, self.object_id, m, local, time,
                             f"{self.source.path}.xformOpOrder (or an ancestor's)")]
        if not self.varies:
            self._cached = out
        return out

    def sample_times(self, t0: float, t1: float) -> set[float]:
        return (self.source.sample_times(t0, t1) | xform_sample_times(self.prim, t0, t1)
                | visibility_sample_times(self.prim, t0, t1))


_INSTANCER_ATTRS = ("positions", "orientations", "orientationsf", "scales", "protoIndices",
                    "velocities", "accelerations", "angularVelocities", "invisibleIds", "ids")


@dataclass
class _ProtoGprim:
    source: GprimSource
    root: Usd.Prim  # the prototype root the gprim sits under


class InstancerItems:
    """The gprims of a ``UsdGeom.PointInstancer``'s prototypes, one MeshItem per instance.

    Object ids are allocated at open for the instances present then (instance-major, then the
    prototype's gprims in traversal order). ``protoIndices`` may lose instances over time but
    not gain or change them (SceneError: the topology must stay the same).
    """

    def __init__(self, prim: Usd.Prim, protos: list[list[_ProtoGprim]], t_open: float,
                 first_id: int, warn: Callable[[str], None]):
        self.prim, self.path = prim, str(prim.GetPath())
        self.pi = UsdGeom.PointInstancer(prim)
        self.protos = protos
        idx = np.asarray(self.pi.GetProtoIndicesAttr().Get(t_open) or [], np.int64)
        bad = (idx < 0) | (idx >= len(protos))
        if bad.any():
            warn(f"{self.path}.protoIndices has {int(bad.sum())} entries outside 0..{len(protos) - 1}:"
                 " those instances are skipped")
        self._proto_at_open = np.where(bad, -1, idx)
        self.ids: list[np.ndarray] = []
        next_id = first_id
        for p in self._proto_at_open:
            n = len(protos[p]) if p >= 0 else 0
            self.ids.append(np.arange(next_id, next_id + n))
            next_id += n
        self.next_id = next_id
        self._attrs = [prim.GetAttribute(a) for a in _INSTANCER_ATTRS if prim.HasAttribute(a)]
        self.varies = (
            any(a.ValueMightBeTimeVarying() for a in self._attrs)
            or self.pi.GetVelocitiesAttr().HasAuthoredValue()
            or self.pi.GetAngularVelocitiesAttr().HasAuthoredValue()
            or xform_might_vary(prim) or visibility_might_vary(prim)
            or any(g.source.varies or xform_might_vary(g.source.prim)
                   or visibility_might_vary(g.source.prim) for p in protos for g in p)
        )
        self._cached: list[MeshItem] | None = None

    def _proto_indices(self, time: float) -> np.ndarray:
        idx = np.asarray(self.pi.GetProtoIndicesAttr().Get(time) or [], np.int64)
        k = len(self._proto_at_open)
        if len(idx) > k or not np.array_equal(np.where(
                (idx < 0) | (idx >= len(self.protos)), -1, idx), self._proto_at_open[:len(idx)]):
            raise SceneError(
                f"{self.path}.protoIndices at time {time:g} differs from the start ({len(idx)} vs "
                f"{k} instances): minwarp needs the instances to stay the same at every time"
            )
        return idx

    def _instance_matrices(self, time: float, base_time: float, n: int) -> np.ndarray:
        """(n, 4, 4) float64 column-vector prototype-root-to-instancer transforms."""
        if n == 0:
            return np.zeros((0, 4, 4))
        xforms = self.pi.ComputeInstanceTransformsAtTime(
            Usd.TimeCode(time), Usd.TimeCode(base_time),
            UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask)
        if xforms is None or len(xforms) != n:
            raise SceneError(f"{self.path}: cannot compute {n} instance transforms at time "
                             f"{time:g} (do positions / orientations / scales match protoIndices?)")
        return np.transpose(np.array(xforms, dtype=np.float64), (0, 2, 1))

    def evaluate(self, time: float, base_time: float, xf: UsdGeom.XformCache) -> list[MeshItem]:
        """The visible instances' MeshItems at ``time``."""
        if self._cached is not None:
            return self._cached
        out: list[MeshItem] = []
        if _visible(self.prim, time):
            idx = self._proto_indices(time)
            inst = self._instance_matrices(time, base_time, len(idx))
            mask = list(self.pi.ComputeMaskAtTime(time) or [])
            world = matrix_from_gf(xf.GetLocalToWorldTransform(self.prim))
            placed = [self._proto_data(p, time, base_time, xf) for p in self.protos]
            culprit = f"{self.path}.positions / orientations / scales"
            for k, p in enumerate(idx):
                if p < 0 or p >= len(self.protos) or (mask and not mask[k]):
                    continue
                m_k = world @ inst[k]
                for j, (g, rel, local) in enumerate(placed[p]):
                    if local is None:
                        continue
                    out.append(make_item(g.source, f"{g.source.path}[instance {k}]",
                                         int(self.ids[k][j]), m_k @ rel, local, time, culprit))
        if not self.varies:
            self._cached = out
        return out

    @staticmethod
    def _proto_data(proto: list[_ProtoGprim], time, base_time, xf):
        """[(gprim, (4, 4) root_from_gprim, local points or None if invisible)] of a prototype."""
        out = []
        for g in proto:
            rel = matrix_from_gf(xf.ComputeRelativeTransform(g.source.prim, g.root)[0])
            visible = _visible(g.source.prim, time)
            out.append((g, rel, g.source.local_points(time, base_time) if visible else None))
        return out

    def sample_times(self, t0: float, t1: float) -> set[float]:
        out = xform_sample_times(self.prim, t0, t1) | visibility_sample_times(self.prim, t0, t1)
        for a in self._attrs:
            out |= attr_sample_times(a, t0, t1)
        for proto in self.protos:
            for g in proto:
                out |= g.source.sample_times(t0, t1) | xform_sample_times(g.source.prim, t0, t1)
                out |= visibility_sample_times(g.source.prim, t0, t1)
        return out


@dataclass
class Contents:
    """What :func:`discover` found on a stage."""

    items: list = field(default_factory=list)  # GprimItem | InstancerItems, traversal order
    cameras: list[str] = field(default_factory=list)
    lights: list[Usd.Prim] = field(default_factory=list)


class _Discovery:
    def __init__(self, stage, reader: MaterialReader, t_open: float, tcps: float, warn):
        self.stage, self.reader, self.t_open, self.tcps, self.warn = (
            stage, reader, t_open, tcps, warn)
        self.out = Contents()
        self.next_id = 0

    def source(self, prim: Usd.Prim) -> GprimSource | None:
        """A geometry source for a supported gprim; None (with a warning) otherwise."""
        try:
            if prim.IsA(UsdGeom.Mesh):
                return MeshSource(prim, self.reader, self.t_open, self.tcps)
            if str(prim.GetTypeName()) in IMPLICIT_TYPES:
                return ImplicitSource(prim, self.reader, self.t_open)
        except ValueError as err:
            self.warn(str(err))
            return None
        self.warn(f"prim {prim.GetPath()} of type {prim.GetTypeName()} is not supported: skipped")
        return None

    def walk(self, root: Usd.Prim | None, visit: Callable) -> None:
        """Traverse (with instance proxies) pruning materials and proxy / guide purposes."""
        pred = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
        rng = Usd.PrimRange.Stage(self.stage, pred) if root is None else Usd.PrimRange(root, pred)
        it = iter(rng)
        for prim in it:
            if prim.IsA(UsdShade.NodeGraph) or prim.IsA(UsdShade.Shader):
                it.PruneChildren()
                continue
            im = UsdGeom.Imageable(prim)
            if im and im.ComputePurpose() in DROPPED_PURPOSES:
                it.PruneChildren()
                continue
            if visit(prim):
                it.PruneChildren()

    def visit_stage(self, prim: Usd.Prim) -> bool:
        """Handle one prim of the stage traversal; True prunes its children."""
        if prim.IsA(UsdGeom.PointInstancer):
            self.add_instancer(prim)
            return True
        if prim.IsA(UsdGeom.Camera):
            self.out.cameras.append(str(prim.GetPath()))
        elif prim.IsA(UsdGeom.Gprim):
            if is_light(prim):
                self.warn(f"{prim.GetPath()}: emission of mesh lights is not supported: "
                          "rendered as plain geometry")
            src = self.source(prim)
            if src is not None:
                self.out.items.append(GprimItem(src, self.next_id))
                self.next_id += 1
        elif is_light(prim):
            why = unsupported_reason(prim)
            if why:
                self.warn(why)
            if light_kind(prim) is not None:
                self.out.lights.append(prim)
        return False

    def add_instancer(self, prim: Usd.Prim) -> None:
        protos = []
        for target in UsdGeom.PointInstancer(prim).GetPrototypesRel().GetForwardedTargets():
            root = self.stage.GetPrimAtPath(target)
            gprims: list[_ProtoGprim] = []
            if not root:
                self.warn(f"{prim.GetPath()}.prototypes targets missing prim {target}")
            else:
                self.walk(root, lambda p, r=root, g=gprims: self._visit_proto(prim, r, p, g))
            protos.append(gprims)
        items = InstancerItems(prim, protos, self.t_open, self.next_id, self.warn)
        self.next_id = items.next_id
        self.out.items.append(items)

    def _visit_proto(self, instancer, root, prim, gprims) -> bool:
        if prim.IsA(UsdGeom.PointInstancer):
            self.warn(f"nested PointInstancer {prim.GetPath()} under {instancer.GetPath()} "
                      "is not supported: skipped")
            return True
        if prim.IsA(UsdGeom.Gprim):
            src = self.source(prim)
            if src is not None:
                gprims.append(_ProtoGprim(src, root))
        return False


def discover(stage: Usd.Stage, reader: MaterialReader, t_open: float, tcps: float,
             warn: Callable[[str], None]) -> Contents:
    """Find the render items, cameras and lights of ``stage``; object ids in traversal order."""
    d = _Discovery(stage, reader, t_open, tcps, warn)
    d.walk(None, d.visit_stage)
    return d.out
