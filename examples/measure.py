"""Blur sizes of a shot, measured on the USD stage: on-screen motion and circles of confusion.

These are the numbers that set how many samples a renderer needs (paper §5.1: the bounds of
the distribution flow). They are estimates from sample points of each gprim (mesh points; the
corners, face centres and rims of implicit prims), projected through the shot camera, with no
visibility test: a hidden point still counts if it lies in the frame.

- motion: the longest screen-space path (pixels at ``width``) of a point over the shutter
  (``shutter:open .. shutter:close`` around the frame), camera motion included.
- CoC: thin-lens circle of confusion diameter, ``A |z - z_f| / z * f / (z_f - f) * W / aperture``
  with ``A = f / N``, all lengths in scene units (USD camera lengths / 10).

``python -m examples.measure [SHOT.usda ...]`` prints a table (authoring the five example shots
into a temporary folder when no file is given).
"""

from __future__ import annotations

import math
import pathlib
import sys
import tempfile
from dataclasses import dataclass

from pxr import Gf, Usd, UsdGeom, UsdLux

SEGMENTS = 24  # assumed tessellation of implicit prims (around the axis) for triangle estimates
SHUTTER_STEPS = 9  # time samples along the shutter for the motion path


@dataclass(frozen=True)
class BlurReport:
    """Blur sizes of one shot at one frame, pixels at ``width`` x ``width``."""

    motion_px: float  # longest screen path of a point over the shutter
    motion_prim: str  # the gprim it belongs to
    coc_max_px: float  # largest circle of confusion among points in the frame
    coc_far_px: float  # circle of confusion of the farthest point in the frame
    far_depth: float  # scene units, camera depth of that point


def _unit_dirs():
    dirs = []
    for i in (-1, 0, 1):
        for j in (-1, 0, 1):
            for k in (-1, 0, 1):
                if (i, j, k) != (0, 0, 0):
                    n = math.sqrt(i * i + j * j + k * k)
                    dirs.append((i / n, j / n, k / n))
    return dirs


def _axial_points(radius_bottom, radius_top, height, axis):
    pts = []
    for h, rad in ((-height / 2.0, radius_bottom), (height / 2.0, radius_top)):
        pts.append((0.0, h, 0.0))
        for k in range(12):
            a = 2.0 * math.pi * k / 12
            pts.append((rad * math.cos(a), h, rad * math.sin(a)))
    swap = {"X": lambda p: (p[1], p[2], p[0]), "Y": lambda p: p, "Z": lambda p: (p[2], p[0], p[1])}[axis]
    return [swap(p) for p in pts]


def local_points(prim: Usd.Prim, time) -> list[tuple[float, float, float]]:
    """Sample points of a gprim in its local space (scene units) at ``time``; [] for non-gprims."""
    if prim.IsA(UsdGeom.Mesh):
        return [tuple(p) for p in UsdGeom.Mesh(prim).GetPointsAttr().Get(time)]
    if prim.IsA(UsdGeom.Cube):
        h = UsdGeom.Cube(prim).GetSizeAttr().Get(time) / 2.0
        return [(h * i, h * j, h * k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                if abs(i) + abs(j) + abs(k) in (1, 3)]
    if prim.IsA(UsdGeom.Sphere):
        rad = UsdGeom.Sphere(prim).GetRadiusAttr().Get(time)
        return [(rad * x, rad * y, rad * z) for x, y, z in _unit_dirs()]
    if prim.IsA(UsdGeom.Cylinder):
        g = UsdGeom.Cylinder(prim)
        rad = g.GetRadiusAttr().Get(time)
        return _axial_points(rad, rad, g.GetHeightAttr().Get(time), g.GetAxisAttr().Get(time))
    if prim.IsA(UsdGeom.Cone):
        g = UsdGeom.Cone(prim)
        return _axial_points(g.GetRadiusAttr().Get(time), 0.0, g.GetHeightAttr().Get(time), g.GetAxisAttr().Get(time))
    return []


def triangle_estimate(prim: Usd.Prim) -> int:
    """Triangles of a gprim: exact for meshes, at :data:`SEGMENTS` segments for implicit prims."""
    n = SEGMENTS
    if prim.IsA(UsdGeom.Mesh):
        return sum(k - 2 for k in UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get())
    if prim.IsA(UsdGeom.Cube):
        return 12
    if prim.IsA(UsdGeom.Sphere):
        return 2 * n * (n // 2 - 1)
    if prim.IsA(UsdGeom.Cylinder):
        return 2 * n + 2 * (n - 2)
    if prim.IsA(UsdGeom.Cone):
        return n + (n - 2)
    return 0


class _Projector:
    """World point -> (x px, y px, depth) through the stage camera at one time code."""

    def __init__(self, camera: UsdGeom.Camera, time, width: int):
        frustum = camera.GetCamera(time).frustum
        self.view = frustum.ComputeViewMatrix()
        self.proj = frustum.ComputeProjectionMatrix()
        self.width = width

    def __call__(self, p: Gf.Vec3d):
        pc = self.view.Transform(p)
        ndc = self.proj.Transform(pc)
        return ((ndc[0] + 1.0) * 0.5 * self.width, (1.0 - ndc[1]) * 0.5 * self.width, -pc[2])

    def in_frame(self, q, margin: float = 0.0) -> bool:
        lo, hi = -margin * self.width, (1.0 + margin) * self.width
        return q[2] > 0.0 and lo <= q[0] <= hi and lo <= q[1] <= hi


def gprims(stage: Usd.Stage) -> list[Usd.Prim]:
    return [p for p in stage.Traverse() if p.IsA(UsdGeom.Gprim)]


def world_points(prim: Usd.Prim, time) -> list[Gf.Vec3d]:
    xf = UsdGeom.XformCache(time).GetLocalToWorldTransform(prim)
    return [xf.Transform(Gf.Vec3d(*p)) for p in local_points(prim, time)]


def blur(stage: Usd.Stage, frame: float | None = None, width: int = 256) -> BlurReport:
    """Motion and CoC sizes of ``stage`` at ``frame`` (default: ``customLayerData["minwarp:frame"]``)."""
    if frame is None:
        frame = float(stage.GetRootLayer().customLayerData["minwarp:frame"])
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    t_open = frame + camera.GetShutterOpenAttr().Get()
    t_close = frame + camera.GetShutterCloseAttr().Get()
    times = [t_open + (t_close - t_open) * k / (SHUTTER_STEPS - 1) for k in range(SHUTTER_STEPS)]
    projectors = [_Projector(camera, t, width) for t in times]
    centre = _Projector(camera, frame, width)

    motion, motion_prim = 0.0, ""
    for prim in gprims(stage):
        paths = [[proj(p) for p in world_points(prim, t)] for t, proj in zip(times, projectors)]
        at_frame = [centre(p) for p in world_points(prim, frame)]
        for i, q in enumerate(at_frame):
            if not centre.in_frame(q):
                continue
            length = sum(math.hypot(b[i][0] - a[i][0], b[i][1] - a[i][1]) for a, b in zip(paths, paths[1:]))
            if length > motion:
                motion, motion_prim = length, str(prim.GetPath())

    cam = camera.GetCamera(frame)
    f = cam.focalLength / 10.0
    n_stop = cam.fStop
    z_f = cam.focusDistance
    aperture = f / n_stop if n_stop > 0.0 else 0.0
    scale = aperture * f / (z_f - f) * width / (cam.horizontalAperture / 10.0) if aperture > 0.0 else 0.0
    coc_max, far_depth = 0.0, 0.0
    for prim in gprims(stage):
        for p in world_points(prim, frame):
            q = centre(p)
            if not centre.in_frame(q, margin=0.25):
                continue
            coc_max = max(coc_max, scale * abs(q[2] - z_f) / q[2])
            far_depth = max(far_depth, q[2])
    coc_far = scale * abs(far_depth - z_f) / far_depth if far_depth > 0.0 else 0.0
    return BlurReport(motion, motion_prim, coc_max, coc_far, far_depth)


def light_summary(stage: Usd.Stage) -> list[tuple[str, str, bool]]:
    """(path, type name, has area) of every UsdLux light; 'area' as soft shadows would sample it."""
    out = []
    for prim in stage.Traverse():
        if not prim.HasAPI(UsdLux.LightAPI):
            continue
        kind = prim.GetTypeName()
        if prim.IsA(UsdLux.RectLight):
            g = UsdLux.RectLight(prim)
            area = g.GetWidthAttr().Get() > 0.0 and g.GetHeightAttr().Get() > 0.0
        elif prim.IsA(UsdLux.DiskLight):
            area = UsdLux.DiskLight(prim).GetRadiusAttr().Get() > 0.0
        elif prim.IsA(UsdLux.SphereLight):
            g = UsdLux.SphereLight(prim)
            area = g.GetRadiusAttr().Get() > 0.0 and not g.GetTreatAsPointAttr().Get()
        elif prim.IsA(UsdLux.DistantLight):
            area = UsdLux.DistantLight(prim).GetAngleAttr().Get() > 0.0
        else:
            area = False
        out.append((str(prim.GetPath()), kind, area))
    return out


def summary(path) -> str:
    stage = Usd.Stage.Open(str(path))
    report = blur(stage)
    prims = gprims(stage)
    tris = sum(triangle_estimate(p) for p in prims)
    lights = ", ".join(f"{k}{' (area)' if a else ''}" for _, k, a in light_summary(stage))
    return (f"{pathlib.Path(path).stem:16s} gprims {len(prims):3d}  triangles ~{tris:6d}  "
            f"motion {report.motion_px:5.1f} px ({report.motion_prim or '-'})  "
            f"CoC max {report.coc_max_px:5.1f} px, far {report.coc_far_px:5.1f} px @ {report.far_depth:.0f}  "
            f"lights: {lights}")


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args:
        for path in args:
            print(summary(path))
        return 0
    from examples import SHOTS

    with tempfile.TemporaryDirectory() as tmp:
        for name, module in SHOTS.items():
            print(summary(module.author(pathlib.Path(tmp) / f"{name}.usda")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
