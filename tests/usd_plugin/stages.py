"""Small USD stages authored in memory for the scene-adapter tests, and triangle measures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom

from usd_plugin.scene import Scene

ASSETS = Path(__file__).resolve().parents[2].parent / "shared" / "assets"


def new_stage(up: str = "Y", tcps: float = 24.0, start: float = 1.0, end: float = 2.0) -> Usd.Stage:
    """An in-memory stage with a /World xform."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, up)
    stage.SetTimeCodesPerSecond(tcps)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    UsdGeom.Xform.Define(stage, "/World")
    return stage


def add_camera(stage: Usd.Stage, path: str = "/World/Cam", z: float = 10.0) -> UsdGeom.Camera:
    """A perspective camera at (0, 0, z) looking down -Z, focal 50, aperture 36 x 24."""
    cam = UsdGeom.Camera.Define(stage, path)
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0)
    cam.CreateVerticalApertureAttr(24.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, z))
    return cam


def add_mesh(stage: Usd.Stage, path: str, points, counts, indices, **attrs) -> UsdGeom.Mesh:
    """A polygon mesh (``subdivisionScheme = none``) with the given topology."""
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    mesh.CreateFaceVertexCountsAttr(list(counts))
    mesh.CreateFaceVertexIndicesAttr(list(indices))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    for name, value in attrs.items():
        mesh.GetPrim().GetAttribute(name).Set(value)
    return mesh


def add_quad(stage: Usd.Stage, path: str = "/World/Quad", size: float = 1.0) -> UsdGeom.Mesh:
    """A unit quad in the XY plane, counter-clockwise seen from +Z."""
    s = size
    return add_mesh(stage, path, [(0, 0, 0), (s, 0, 0), (s, s, 0), (0, s, 0)], [4], [0, 1, 2, 3])


def scene_of(stage: Usd.Stage) -> Scene:
    return Scene(stage)


def normals(item) -> np.ndarray:
    """(M, 3) float64 geometric normals ``cross(p1 - p0, p2 - p0)`` (length = 2 x area)."""
    p = item.points[item.triangles]
    return np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def areas(item) -> np.ndarray:
    return 0.5 * np.linalg.norm(normals(item), axis=1)


def item_by_path(snap, path: str):
    found = [m for m in snap.meshes if m.prim_path == path]
    assert len(found) == 1, [m.prim_path for m in snap.meshes]
    return found[0]


def write_layer(path: Path, text: str) -> Path:
    path.write_text("#usda 1.0\n" + text)
    return path


__all__ = ["ASSETS", "Sdf", "new_stage", "add_camera", "add_mesh", "add_quad", "scene_of",
           "normals", "areas", "item_by_path", "write_layer"]
