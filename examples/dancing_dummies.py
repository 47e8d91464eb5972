"""Dancing Dummies (paper Table 1, row 1): motion blur only.

Five wooden-mannequin "dummies" (30 cm tall: cylinder legs and arms, a hexagonal-prism pelvis
mesh with n-gon caps, a cube torso, a sphere head) sway, hop and turn on a floor; their arms
and legs swing about shoulder and hip pivots. All of it is ``xformOp`` time samples, one per
frame, except the middle dummy, whose torso is a deforming ``Mesh`` (``points`` time samples:
squash-and-stretch plus a sideways bend) that its head rides on.

Exercises: object motion flow of rigid and deforming surfaces (paper §4.2.1), with a static
camera, a pinhole lens (``fStop = 0``) and hard shadows (a distant light with ``angle = 0`` and
a weak constant dome), so the sample domain is ``time`` alone.

Blur at 256 x 256 (shutter -0.25..0.25 frames around frame 12): the camera is ~62 cm from the
dummies, ``px_per_unit(62) = 256 * 3.5 / (3.6 * 62) = 4.0 px/cm``. The fastest parts are the
arm tips (10 cm from the shoulder, up to 60 * 2pi / 8 = 47 deg/frame, i.e. up to 4.1 cm over
the shutter) riding on the body sway (4 cm, period 12 frames: 1 cm over the shutter) and turn:
about 15-17 px at most; torsos and heads 3-8 px; the floor 0. ``python -m examples.measure``
prints the measured maximum (16.7 px).
"""

from __future__ import annotations

import math
import pathlib
import sys

from pxr import UsdGeom

from examples import _common as c

EFFECTS = "mb"
FRAME = c.FRAME
F_STOP = 0.0  # pinhole: no depth of field
FOCUS_DISTANCE = 62.0  # cm, the dummies (unused while fStop = 0)
EYE = (0.0, 20.0, 62.0)  # cm
TARGET = (0.0, 14.0, 0.0)  # cm

# (name, position on the floor (x, z) in cm, colour of the torso)
DUMMIES = (
    ("DummyA", (-19.0, -8.0), (0.80, 0.18, 0.15)),
    ("DummyB", (-9.5, 2.0), (0.15, 0.35, 0.80)),
    ("DummyC", (0.0, -4.0), (0.20, 0.65, 0.25)),  # the deforming one
    ("DummyD", (9.5, 2.0), (0.85, 0.70, 0.15)),
    ("DummyE", (19.0, -8.0), (0.55, 0.25, 0.70)),
)
DEFORMING = "DummyC"

TORSO = (5.0, 8.0, 3.0)  # cm, box size
TORSO_Y = 18.0  # cm, torso centre above the feet
SHOULDER = (3.4, 21.5)  # cm, |x| and y of the shoulder pivots
HIP = (1.5, 11.0)  # cm, |x| and y of the hip pivots
LIMB_LENGTH = 10.0  # cm
HEAD_RADIUS = 2.6  # cm


def _wave(t: float, period: float, phase: float) -> float:
    return math.sin(2.0 * math.pi * t / period + phase)


def _limb(stage, path, pivot, radius, material, sign: float, arm: bool, phase: float):
    """A limb hanging from ``pivot``: Xform (translate, rotateZ, rotateX) + Cylinder below it."""
    xf = UsdGeom.Xform.Define(stage, path)
    ops = UsdGeom.Xformable(xf)
    translate = ops.AddTranslateOp()
    roll = ops.AddRotateZOp()
    swing = ops.AddRotateXOp()
    translate.Set(c.vec3(*pivot))
    for t in c.FRAMES:
        if arm:  # raise sideways (outwards on each side) and swing forwards
            raise_deg = 75.0 + 60.0 * _wave(t, 8.0, phase + (math.pi if sign < 0 else 0.0))
            roll.Set(c.r(sign * raise_deg), t)
            swing.Set(c.r(25.0 * _wave(t, 8.0, phase + 0.5)), t)
        else:  # legs step in opposition
            roll.Set(c.r(sign * 6.0), t)
            swing.Set(c.r(sign * 18.0 * _wave(t, 8.0, phase)), t)
    limb = c.cylinder(stage, f"{path}/Geom", radius, LIMB_LENGTH, "Y", (0.0, -LIMB_LENGTH / 2.0, 0.0))
    c.bind(limb, material)


def _torso_points(t: float, phase: float):
    """Deformed torso box points at frame ``t``: volume-preserving squash plus a bend along x.

    Returns (points, y of the top face, x shift of the top face), local to the torso, cm.
    """
    points, _, _ = c.box(TORSO, (2, 4, 2))
    s = 1.0 + 0.22 * _wave(t, 8.0, phase)
    bend = 1.6 * _wave(t, 8.0, phase + 1.0)
    out = []
    for x, y, z in points:
        u = (y + TORSO[1] / 2.0) / TORSO[1]  # 0 at the bottom, 1 at the top
        out.append((x / math.sqrt(s) + bend * u * u, y * s + TORSO[1] / 2.0 * (s - 1.0), z / math.sqrt(s)))
    top = TORSO[1] / 2.0 * (2.0 * s - 1.0)  # the bottom stays at -TORSO_y / 2, the top moves
    return out, top, bend


def _dummy(stage, index: int, name: str, spot, torso_color, wood, ground_y: float = 0.0):
    path = f"/World/Dummies/{name}"
    phase = 1.3 * index
    root = c.Pose(UsdGeom.Xform.Define(stage, path).GetPrim())
    for t in c.FRAMES:
        x = spot[0] + 4.0 * _wave(t, 12.0, phase)
        y = ground_y + 1.5 * abs(_wave(t, 12.0, phase))
        z = spot[1] + 2.0 * _wave(t, 12.0, phase + math.pi / 2.0)
        root.set((x, y, z), yaw=30.0 * _wave(t, 12.0, phase), time=t)
    torso_mat = c.preview_material(stage, f"{name}Torso", torso_color, roughness=0.5)

    pelvis_pts, counts, indices = c.prism(6, 2.6, 3.0)
    c.bind(c.mesh(stage, f"{path}/Pelvis", pelvis_pts, counts, indices, (0.0, 12.5, 0.0)), wood)
    base_y = TORSO_Y - TORSO[1] / 2.0
    if name == DEFORMING:
        pts, counts, indices = c.box(TORSO, (2, 4, 2))
        torso = c.mesh(stage, f"{path}/Torso", pts, counts, indices, (0.0, base_y + TORSO[1] / 2.0, 0.0))
        head = c.sphere(stage, f"{path}/Head", HEAD_RADIUS)
        head_pose = c.Pose.animated(head.GetPrim())  # the head rides on the torso top
        for t in c.FRAMES:
            pts, top, bend = _torso_points(t, phase)
            c.set_points(torso, pts, t)
            head_pose.set((bend, TORSO_Y + top + HEAD_RADIUS - 0.2, 0.0), time=t)
    else:
        torso = c.cube(stage, f"{path}/Torso", 1.0, (0.0, TORSO_Y, 0.0), scale=TORSO)
        head = c.sphere(stage, f"{path}/Head", HEAD_RADIUS, (0.0, TORSO_Y + TORSO[1] / 2.0 + HEAD_RADIUS - 0.2, 0.0))
    c.bind(torso, torso_mat)
    c.display_color(head, (0.85, 0.72, 0.55))
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        _limb(stage, f"{path}/{side}Arm", (sign * SHOULDER[0], SHOULDER[1], 0.0), 0.8, wood, sign, True, phase)
        _limb(stage, f"{path}/{side}Leg", (sign * HIP[0], HIP[1], 0.0), 1.0, wood, sign, False, phase)


def author(path) -> pathlib.Path:
    """Write the Dancing Dummies shot to ``path`` (a ``.usda``); returns the path."""
    stage = c.new_stage(__doc__.splitlines()[0])
    cam = c.camera(stage, F_STOP, FOCUS_DISTANCE)
    c.camera_pose(cam).look(EYE, TARGET)

    c.distant_light(stage, "/World/Lights/Sun", (-40.0, 80.0, 60.0), 2.5, (1.0, 0.96, 0.9))
    c.dome_light(stage, "/World/Lights/Sky", 0.25, (0.6, 0.7, 1.0))

    floor_pts, counts, indices = c.grid_plane(240.0, 240.0, 8, 8)
    floor = c.mesh(stage, "/World/Floor", floor_pts, counts, indices)
    c.bind(floor, c.preview_material(stage, "Floor", (0.45, 0.45, 0.42), roughness=0.8))

    wood = c.preview_material(stage, "Wood", (0.75, 0.55, 0.35), roughness=0.6)
    UsdGeom.Scope.Define(stage, "/World/Dummies")
    for index, (name, spot, color) in enumerate(DUMMIES):
        _dummy(stage, index, name, spot, color, wood)
    return c.save(stage, path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m examples.dancing_dummies OUT.usda", file=sys.stderr)
        return 2
    print(author(args[0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
