"""Prism (paper Table 1 "Prism", Fig. 13): a spectral caustic through dispersive glass.

A 60-degree prism of flint glass (UsdPreviewSurface ``opacity`` 0, ``ior`` 1.62, Abbe number
``minwarp:abbeNumber`` 36.37: Schott F2) 30 cm on a side and 60 cm long (axis along Z, apex up,
its flat base 25 cm above the floor) hangs in the light of a small 4 x 4 cm ``RectLight`` 80 cm
down and to the left of it, facing it. An opaque black card under the prism's base is the
slit. The light enters the left face at ~54 degrees, runs near parallel to the base inside
(minimum deviation, ~48 degrees for n_d; 8 degrees short of total internal reflection, so the
transmitted flux varies by 4 % over 400-700 nm), leaves through the right face ~24 degrees
below the horizon and lands ~90 cm to the right on a white diffuse floor that the light itself
only grazes, spread into a rainbow by the glass's dispersion (Cauchy: n 1.65 at 400 nm, 1.61 at
700 nm: the caustic's centroid moves 4.5 px at 64 x 64) and blurred by the light's size. The
camera looks down at the caustic from the front, the prism at the left edge of the frame.
Static, pinhole.

Exercises: photon tracing through a dielectric, caustic flow over the light sample and the
wavelength (§4.2.3), CIE spectral aggregation; the sample domain is ``light_u, light_v,
wavelength``. Not in ``make demo``'s default list (photon tracing adds seconds).
"""

from __future__ import annotations

import math
import pathlib
import sys

from pxr import Sdf, UsdShade

from examples import _common as c

EFFECTS = "shadows,caustics"
FRAME = c.FRAME
F_STOP = 0.0
FOCUS_DISTANCE = 150.0  # cm (unused while fStop = 0)
EYE = (80.0, 120.0, 120.0)  # cm
TARGET = (80.0, 20.0, 0.0)  # cm
PRISM_SIDE = 30.0  # cm, edge of the equilateral cross-section
PRISM_LENGTH = 60.0  # cm, along Z
PRISM_BASE = 25.0  # cm, height of the flat base above the floor (the apex points up)
CARD = (30.0, 1.0, 60.0)  # cm, the opaque slit card under the base (x, y, z)
GLASS = dict(ior=1.6200, abbe=36.37)  # Schott F2: n_d, V_d
LIGHT_DISTANCE = 80.0  # cm from the prism's left face centre
LIGHT_ANGLE = 204.0  # degrees of the light's direction from the left face centre (from +X, towards +Y)
LIGHT_SIZE = 4.0  # cm
LIGHT_INTENSITY = 2500.0


def prism_mesh():
    """(points, counts, indices) of the prism: equilateral cross-section in XY, apex up, along Z."""
    s, h = PRISM_SIDE, PRISM_SIDE * math.sqrt(3.0) / 2.0
    tri = [(-s / 2.0, PRISM_BASE), (s / 2.0, PRISM_BASE), (0.0, PRISM_BASE + h)]
    z0, z1 = -PRISM_LENGTH / 2.0, PRISM_LENGTH / 2.0
    points = [(x, y, z1) for x, y in tri] + [(x, y, z0) for x, y in tri]
    counts = [3, 3, 4, 4, 4]
    # front cap (+Z) counter-clockwise seen from +Z, back cap reversed, then the three sides
    indices = [0, 1, 2, 5, 4, 3, 0, 3, 4, 1, 1, 4, 5, 2, 2, 5, 3, 0]
    return points, counts, indices


def light_position():
    """((x, y, z), face centre) cm: the light LIGHT_DISTANCE from the left face centre at LIGHT_ANGLE."""
    s, h = PRISM_SIDE, PRISM_SIDE * math.sqrt(3.0) / 2.0
    fx, fy = -s / 4.0, PRISM_BASE + h / 2.0
    a = math.radians(LIGHT_ANGLE)
    return (fx + LIGHT_DISTANCE * math.cos(a), fy + LIGHT_DISTANCE * math.sin(a), 0.0), (fx, fy, 0.0)


def glass_material(stage, name: str, ior: float, abbe: float) -> UsdShade.Material:
    """``/World/Looks/<name>``: a clear dielectric (opacity 0, ``ior``) with ``minwarp:abbeNumber``."""
    material = c.preview_material(stage, name, (0.9, 0.92, 0.95), roughness=0.0)
    shader = UsdShade.Shader(stage.GetPrimAtPath(f"/World/Looks/{name}/PreviewSurface"))
    shader.GetInput("opacity").Set(0.0)
    shader.CreateInput("ior", Sdf.ValueTypeNames.Float).Set(c.r(ior))
    prim = material.GetPrim()
    prim.ApplyAPI("MinwarpDielectricAPI_1")
    prim.CreateAttribute("minwarp:abbeNumber", Sdf.ValueTypeNames.Float).Set(c.r(abbe))
    return material


def author(path) -> pathlib.Path:
    """Write the Prism shot to ``path`` (a ``.usda``); returns the path."""
    stage = c.new_stage(__doc__.splitlines()[0])
    cam = c.camera(stage, F_STOP, FOCUS_DISTANCE)
    c.camera_pose(cam).look(EYE, TARGET)
    position, target = light_position()
    c.rect_light(stage, "/World/Lights/Key", position, target, LIGHT_SIZE, LIGHT_SIZE, LIGHT_INTENSITY)
    floor_pts, counts, indices = c.grid_plane(400.0, 400.0, 8, 8)
    floor = c.mesh(stage, "/World/Floor", floor_pts, counts, indices)
    c.bind(floor, c.preview_material(stage, "Floor", (0.8, 0.8, 0.8), roughness=0.9))
    prism = c.mesh(stage, "/World/Prism", *prism_mesh())
    c.bind(prism, glass_material(stage, "Glass", **GLASS))
    card = c.mesh(stage, "/World/Card", *c.box(CARD), translate=(0.0, PRISM_BASE - CARD[1] / 2.0 - 0.05, 0.0))
    c.bind(card, c.preview_material(stage, "Card", (0.03, 0.03, 0.03), roughness=0.9))
    return c.save(stage, path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m examples.prism OUT.usda", file=sys.stderr)
        return 2
    print(author(args[0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
