"""Bouncing Cubes (paper Table 1, row 3): motion blur plus moving soft shadows.

Six 20 cm cubes hop across a floor in parabolic arcs (``translate`` sampled once per frame,
touching down exactly on integer frames), turning and tumbling as they go, under one
60 x 60 cm ``RectLight`` 2.2 m up. The camera is static with a pinhole lens.

Exercises: object motion flow (paper §4.2.1) together with the shadow flow of an area light
(§4.2.3: the soft shadows move with their casters); the sample domain is
``time, light_u, light_v``.

Blur at 256 x 256 (shutter -0.25..0.25 frames around frame 12): the camera is ~177 cm from the
floor centre, ``px_per_unit(177) = 256 * 3.5 / (3.6 * 177) = 1.4 px/cm``. A hop of height
``h`` over ``P`` frames leaves the floor at ``4 h / P`` cm/frame; the fastest cube (h = 40,
P = 6) touches down at frame 12, so over the shutter it falls and rises 5.6 cm each way
(y sampled per frame: 22 cm between frames 11 and 12) while turning and sliding: ~15 px
(measured 14.9); the others 2-10 px. Penumbra of an edge at height ``h`` under the light
(width ``D = 60``, height ``H = 220``): ``D h / (H - h)``: 6 cm (8 px) at a resting cube's top
edge, 13 cm (~18 px) under the bottom edge of a cube at the top of the highest hop.
"""

from __future__ import annotations

import pathlib
import sys

from pxr import UsdGeom

from examples import _common as c

EFFECTS = "mb,shadows"
FRAME = c.FRAME
F_STOP = 0.0  # pinhole: no depth of field
FOCUS_DISTANCE = 177.0  # cm, the floor centre (unused while fStop = 0)
EYE = (0.0, 75.0, 165.0)  # cm
TARGET = (0.0, 10.0, 0.0)  # cm
CUBE_SIZE = 20.0  # cm
LIGHT_POSITION = (-60.0, 220.0, 60.0)  # cm
LIGHT_SIZE = (60.0, 60.0)  # cm, width x height

# (name, (x, z) at frame 12 in cm, (vx, vz) cm/frame, hop height cm, hop period frames,
#  frame offset of the hop (touch-down when (t + offset) % period == 0), spin deg/frame,
#  tumble: True turns it 90 degrees about its x axis per hop, colour, use a bound material)
CUBES = (
    ("CubeRed", (-60.0, -20.0), (2.0, 1.0), 40.0, 6, 0, 12.0, True, (0.80, 0.15, 0.12), True),
    ("CubeOrange", (-25.0, 30.0), (1.5, -1.0), 25.0, 8, 3, -8.0, False, (0.90, 0.50, 0.10), True),
    ("CubeYellow", (10.0, -40.0), (-1.0, 1.5), 30.0, 10, 5, 6.0, True, (0.85, 0.80, 0.15), False),
    ("CubeGreen", (45.0, 10.0), (-2.0, -0.5), 20.0, 7, 2, -10.0, False, (0.20, 0.65, 0.25), True),
    ("CubeBlue", (70.0, -55.0), (-1.5, 1.0), 35.0, 9, 6, 9.0, True, (0.15, 0.30, 0.85), True),
    ("CubeViolet", (-5.0, 55.0), (1.0, -1.5), 15.0, 5, 1, 15.0, False, (0.55, 0.25, 0.70), False),
)


def hop_height(t: float, height: float, period: int, offset: int) -> float:
    """Height (cm) of the cube's bottom above the floor: a parabola per hop, 0 at touch-down."""
    u = ((t + offset) % period) / period
    return 4.0 * height * u * (1.0 - u)


def _cube(stage, spec):
    name, (x0, z0), (vx, vz), height, period, offset, spin, tumble, color, use_material = spec
    cube = c.cube(stage, f"/World/Cubes/{name}", CUBE_SIZE)
    pose = c.Pose.animated(cube.GetPrim())
    for t in c.FRAMES:
        dt = t - c.FRAME
        y = CUBE_SIZE / 2.0 + hop_height(t, height, period, offset)
        pitch = 90.0 * (t + offset) / period if tumble else 0.0
        pose.set((x0 + vx * dt, y, z0 + vz * dt), yaw=spin * dt, pitch=pitch, time=t)
    if use_material:
        c.bind(cube, c.preview_material(stage, name, color, roughness=0.5))
    else:
        c.display_color(cube, color)


def author(path) -> pathlib.Path:
    """Write the Bouncing Cubes shot to ``path`` (a ``.usda``); returns the path."""
    stage = c.new_stage(__doc__.splitlines()[0])
    cam = c.camera(stage, F_STOP, FOCUS_DISTANCE)
    c.camera_pose(cam).look(EYE, TARGET)
    # normalize off: E ~ L * w h * cos^2 / d^2 = 50 * 3600 * 0.87 / 236^2 ~ 2.8 at the floor centre
    c.rect_light(stage, "/World/Lights/Softbox", LIGHT_POSITION, (0.0, 0.0, 0.0), *LIGHT_SIZE, 50.0,
                 (1.0, 0.97, 0.92))
    floor_pts, counts, indices = c.grid_plane(400.0, 400.0, 8, 8)
    floor = c.mesh(stage, "/World/Floor", floor_pts, counts, indices)
    c.bind(floor, c.preview_material(stage, "Floor", (0.6, 0.6, 0.58), roughness=0.8))
    UsdGeom.Scope.Define(stage, "/World/Cubes")
    for spec in CUBES:
        _cube(stage, spec)
    return c.save(stage, path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m examples.bouncing_cubes OUT.usda", file=sys.stderr)
        return 2
    print(author(args[0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
