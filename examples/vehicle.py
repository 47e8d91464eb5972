"""Vehicle (paper Table 1, row 4): soft shadows only.

A static, life-size toy-block car (4 m long: a box body, a cabin extruded from a hexagonal
side profile as a ``Mesh`` with n-gon caps, cylinder wheels, sphere headlights, box bumpers)
on a ground plane under one large ``DiskLight`` (1.6 m across, 4.5 m up). No motion, pinhole
lens, no other light: every bit of shading difference in the shadow is the area light.

Exercises: the shadow flow of an area light (paper §4.2.3) with wide penumbrae and sharp
contact shadows next to each other; the sample domain is ``light_u, light_v``.

Penumbra width at 256 x 256 (light diameter ``D = 160``, edge height ``h`` above the ground,
distances along the light direction ``d_l`` light-to-edge and ``d_g`` edge-to-ground:
``D d_g / d_l = D h / (450 - h)``), camera ~675 cm away,
``px_per_unit(675) = 256 * 3.5 / (3.6 * 675) = 0.37 px/cm``: roof edge (h = 140) ~72 cm,
~27 px; body sill (h = 25) ~9 cm, ~3.5 px; tyre contact 0.
"""

from __future__ import annotations

import pathlib
import sys

from pxr import UsdGeom

from examples import _common as c

EFFECTS = "shadows"
FRAME = c.FRAME
F_STOP = 0.0  # pinhole: no depth of field
FOCUS_DISTANCE = 675.0  # cm, the car (unused while fStop = 0)
EYE = (430.0, 200.0, 500.0)  # cm
TARGET = (0.0, 60.0, 0.0)  # cm
LIGHT_POSITION = (-150.0, 450.0, -120.0)  # cm
LIGHT_RADIUS = 80.0  # cm

# cabin side profile in the XY plane, cm, counter-clockwise seen from +Z
CABIN_PROFILE = ((-150.0, 85.0), (95.0, 85.0), (40.0, 140.0), (-20.0, 145.0), (-95.0, 143.0), (-140.0, 120.0))
CABIN_WIDTH = 150.0  # cm, along Z
WHEEL_RADIUS = 33.0  # cm
WHEEL_WIDTH = 24.0  # cm


def extrude(profile, depth: float):
    """(points, counts, indices) of a polygon in the XY plane extruded along Z, centred on z = 0.

    ``profile`` is counter-clockwise seen from +Z; the caps are n-gons, the sides quads.
    """
    n = len(profile)
    front = [(x, y, depth / 2.0) for x, y in profile]
    back = [(x, y, -depth / 2.0) for x, y in profile]
    counts = [n, n] + [4] * n
    indices = list(range(n)) + list(range(2 * n - 1, n - 1, -1))
    for k in range(n):
        k1 = (k + 1) % n
        indices += [n + k, n + k1, k1, k]
    return front + back, counts, indices


def author(path) -> pathlib.Path:
    """Write the Vehicle shot to ``path`` (a ``.usda``); returns the path."""
    stage = c.new_stage(__doc__.splitlines()[0])
    cam = c.camera(stage, F_STOP, FOCUS_DISTANCE)
    c.camera_pose(cam).look(EYE, TARGET)
    # normalize off: E ~ L * pi R^2 * cos^2 / d^2 = 42 * 20106 * 0.85 / 489^2 ~ 3 below the car
    c.disk_light(stage, "/World/Lights/Overhead", LIGHT_POSITION, (0.0, 0.0, 0.0), LIGHT_RADIUS, 42.0,
                 (1.0, 0.98, 0.95))

    ground_pts, counts, indices = c.grid_plane(2000.0, 2000.0, 10, 10)
    c.bind(c.mesh(stage, "/World/Ground", ground_pts, counts, indices),
           c.preview_material(stage, "Asphalt", (0.35, 0.35, 0.36), roughness=0.9))

    paint = c.preview_material(stage, "Paint", (0.75, 0.12, 0.10), roughness=0.4)
    glass = c.preview_material(stage, "Glass", (0.20, 0.25, 0.30), roughness=0.2)
    rubber = c.preview_material(stage, "Rubber", (0.06, 0.06, 0.06), roughness=0.9)
    chrome = c.preview_material(stage, "Trim", (0.70, 0.70, 0.72), roughness=0.3)

    c.xform(stage, "/World/Vehicle")
    c.bind(c.cube(stage, "/World/Vehicle/Body", 1.0, (0.0, 55.0, 0.0), scale=(400.0, 60.0, 170.0)), paint)
    cabin_pts, counts, indices = extrude(CABIN_PROFILE, CABIN_WIDTH)
    c.bind(c.mesh(stage, "/World/Vehicle/Cabin", cabin_pts, counts, indices), glass)
    for name, x in (("Front", 205.0), ("Rear", -205.0)):
        bumper = c.cube(stage, f"/World/Vehicle/Bumper{name}", 1.0, (x, 35.0, 0.0), scale=(14.0, 16.0, 176.0))
        c.bind(bumper, chrome)
    for side, z in (("Left", 55.0), ("Right", -55.0)):
        lamp = c.sphere(stage, f"/World/Vehicle/Headlight{side}", 10.0, (196.0, 66.0, z))
        c.display_color(lamp, (1.0, 0.95, 0.75))
    for name, (x, z) in {"WheelFL": (130.0, 78.0), "WheelFR": (130.0, -78.0),
                         "WheelRL": (-130.0, 78.0), "WheelRR": (-130.0, -78.0)}.items():
        wheel = c.cylinder(stage, f"/World/Vehicle/{name}", WHEEL_RADIUS, WHEEL_WIDTH, "Z", (x, WHEEL_RADIUS, z))
        c.bind(wheel, rubber)
    UsdGeom.Scope.Define(stage, "/World/Props")
    cone = c.cone(stage, "/World/Props/TrafficCone", 18.0, 70.0, "Y", (160.0, 35.0, 240.0))
    c.display_color(cone, (0.95, 0.45, 0.05))
    return c.save(stage, path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m examples.vehicle OUT.usda", file=sys.stderr)
        return 2
    print(author(args[0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
