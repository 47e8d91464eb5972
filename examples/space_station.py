"""Space Station (paper Table 1, row 5): motion blur plus depth of field.

A model space station (a generated torus ``Mesh`` ring 16 cm across, spokes and an axle of
cylinders, a sphere hub, box solar panels) spins about its tilted axis while the camera orbits
it (camera ``xformOp`` time samples), seen through an f/2.8 lens focused on the station. A
planet far behind and a few rocks in between give the background its defocus; one distant
light (``angle = 0``: hard shadows), no fill.

Exercises: object and camera motion flow together with the lens flow (paper §4.2.1-4.2.2);
the sample domain is ``time, lens_u, lens_v``.

Blur at 256 x 256 (shutter -0.25..0.25 frames around frame 12):

- motion: the ring (radius 8 cm) spins 20 deg/frame, so its rim moves 8 * 0.349 / 2 = 1.4 cm
  over the shutter, at 26-33 cm ``px_per_unit = 256 * 3.5 / (3.6 z) = 7.5-9.6 px/cm``: 10-13 px,
  ~14 px with the camera orbit (2 deg/frame, 1 deg over the shutter), which alone shifts the
  far planet by ``249 px/rad * 0.0175 * (1 - 29 / z)`` = ~4 px. Measured maximum: 14.4 px.
- CoC, ``f = 3.5``, ``N = 2.8``, ``A = 1.25``, focus ``z_f = 29.12`` (the station centre):
  ``CoC_px = 1.25 |z - z_f| / z * 3.5 / 25.62 * 256 / 3.6 = 12.1 |z - z_f| / z``: planet
  (z ~ 270-490) 11-11.4 px, rocks (z ~ 44-81) 4-8 px, ring front/back (z ~ 26-33) 1-1.5 px.
"""

from __future__ import annotations

import math
import pathlib
import sys

from pxr import UsdGeom

from examples import _common as c

EFFECTS = "mb,dof"
FRAME = c.FRAME
F_STOP = 2.8
ORBIT_RADIUS = 28.0  # cm, horizontal distance of the camera from the station axis
ORBIT_HEIGHT = 8.0  # cm, camera height above the station centre
ORBIT_SPEED = 2.0  # deg/frame
FOCUS_DISTANCE = math.hypot(ORBIT_RADIUS, ORBIT_HEIGHT)  # cm, the station centre: 29.12
STATION_TILT = 50.0  # deg about X: the ring axis leans 50 deg towards the camera
SPIN_SPEED = 20.0  # deg/frame about the ring axis
RING = (8.0, 1.0, 48, 12)  # major radius cm, minor radius cm, segments, sides


def eye_at(t: float):
    """Camera position (cm) at frame ``t``: on a circle around the station axis."""
    phi = math.radians(ORBIT_SPEED * (t - FRAME))
    return (ORBIT_RADIUS * math.sin(phi), ORBIT_HEIGHT, ORBIT_RADIUS * math.cos(phi))


def _station(stage):
    metal = c.preview_material(stage, "Hull", (0.72, 0.72, 0.70), roughness=0.35)
    dark = c.preview_material(stage, "Hub", (0.30, 0.32, 0.35), roughness=0.5)
    root = UsdGeom.Xform.Define(stage, "/World/Station")
    ops = UsdGeom.Xformable(root)
    ops.AddTranslateOp().Set(c.vec3(0.0, 0.0, 0.0))
    ops.AddRotateXOp(opSuffix="tilt").Set(STATION_TILT)
    spin = ops.AddRotateYOp(opSuffix="spin")  # p_world = T Rx(tilt) Ry(spin) p
    for t in c.FRAMES:
        spin.Set(c.r(SPIN_SPEED * (t - 1)), t)

    major, minor, segments, sides = RING
    points, counts, indices = c.torus(major, minor, segments, sides)
    c.bind(c.mesh(stage, "/World/Station/Ring", points, counts, indices), metal)
    c.bind(c.sphere(stage, "/World/Station/Hub", 2.2), dark)
    c.bind(c.cylinder(stage, "/World/Station/Axle", 0.8, 12.0, "Y"), metal)
    spoke_length = major - minor - 2.0
    middle = 2.0 + spoke_length / 2.0
    for name, axis, offset in (("SpokeXp", "X", (middle, 0.0, 0.0)), ("SpokeXn", "X", (-middle, 0.0, 0.0)),
                               ("SpokeZp", "Z", (0.0, 0.0, middle)), ("SpokeZn", "Z", (0.0, 0.0, -middle))):
        c.bind(c.cylinder(stage, f"/World/Station/{name}", 0.35, spoke_length, axis, offset), metal)
    for name, y in (("PanelTop", 6.2), ("PanelBottom", -6.2)):
        panel = c.cube(stage, f"/World/Station/{name}", 1.0, (0.0, y, 0.0), scale=(11.0, 0.15, 3.2))
        c.display_color(panel, (0.10, 0.18, 0.45))
    c.display_color(c.sphere(stage, "/World/Station/DockingPort", 1.1, (0.0, 6.9, 0.0)), (0.85, 0.55, 0.15))


def _background(stage):
    UsdGeom.Scope.Define(stage, "/World/Background")
    planet = c.sphere(stage, "/World/Background/Planet", 110.0, (-150.0, -120.0, -330.0))
    c.bind(planet, c.preview_material(stage, "Planet", (0.25, 0.40, 0.75), roughness=0.9))
    rock = c.preview_material(stage, "Rock", (0.45, 0.40, 0.36), roughness=0.9)
    for i, (x, y, z, radius) in enumerate(((14.0, 9.0, -25.0, 1.6), (-16.0, 6.0, -40.0, 2.2),
                                           (9.0, -12.0, -50.0, 1.8), (-6.0, 16.0, -20.0, 1.2))):
        c.bind(c.sphere(stage, f"/World/Background/Rock{i}", radius, (x, y, z)), rock)


def author(path) -> pathlib.Path:
    """Write the Space Station shot to ``path`` (a ``.usda``); returns the path."""
    stage = c.new_stage(__doc__.splitlines()[0])
    cam = c.camera(stage, F_STOP, FOCUS_DISTANCE)
    pose = c.camera_pose(cam)
    for t in c.FRAMES:
        pose.look(eye_at(t), (0.0, 0.0, 0.0), time=t)
    c.distant_light(stage, "/World/Lights/Sun", (60.0, 40.0, 30.0), 3.0, (1.0, 0.98, 0.94))
    _station(stage)
    _background(stage)
    return c.save(stage, path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m examples.space_station OUT.usda", file=sys.stderr)
        return 2
    print(author(args[0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
