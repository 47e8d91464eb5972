"""Garden (paper Table 1, row 2): depth of field only.

A deep, static miniature garden seen through an f/2 lens focused on the midground: posts and
plants right in front of the lens (14-18 cm), a midground of plants around a checker-textured
planter box in focus (30 cm), bushes and trees further back (55-95 cm), a wall far behind
(150 cm). Nothing moves; one point-like sphere light (``treatAsPoint``) casts hard shadows and a
weak constant dome fills in. The planter's diffuse colour is a 32 x 32 checker texture
(``UsdUVTexture`` + ``UsdPrimvarReader_float2`` reading face-varying ``st``).

Exercises: the lens flow (paper §4.2.2, planar focal plane) over a wide depth range, with
blur both in front of and behind the focal plane; the sample domain is ``lens_u, lens_v``.

Circle of confusion at 256 x 256 (thin lens, all lengths in cm): ``f = 3.5``, ``N = 2``, so the
aperture diameter is ``A = f / N = 1.75``; focus ``z_f = 30``;
``CoC_px = A |z - z_f| / z * f / (z_f - f) * W / horizontalAperture
         = 1.75 * |z - 30| / z * 3.5 / 26.5 * 256 / 3.6 = 16.4 |z - 30| / z``:
wall (z = 150) 13.1 px, trees (z = 95) 11.2 px, bushes (z = 55) 7.5 px, planter (z = 30) 0,
foreground posts and sprout (z = 14-18) 11-19 px.
"""

from __future__ import annotations

import pathlib
import sys

from pxr import Gf, Sdf, UsdGeom, Vt

from examples import _common as c

EFFECTS = "dof"
FRAME = c.FRAME
F_STOP = 2.0
FOCUS_DISTANCE = 30.0  # cm, the planter box in the midground
EYE = (0.0, 8.0, 0.0)  # cm; the camera looks straight down -Z, so depth = -z
TARGET = (0.0, 8.0, -30.0)
TEXTURE = "checker.png"  # written next to the .usda
SIDECARS = (TEXTURE,)
CHECKER_SIZE = 32  # texels
CHECKER_SQUARES = 4  # squares per side


def write_checker(path: pathlib.Path) -> pathlib.Path:
    """A ``CHECKER_SIZE``² sRGB 8-bit RGB PNG checkerboard, written atomically."""
    import numpy as np
    import OpenImageIO as oiio

    texel = np.arange(CHECKER_SIZE) * CHECKER_SQUARES // CHECKER_SIZE
    odd = (texel[:, None] + texel[None, :]) % 2 == 1
    pixels = np.where(odd[..., None], np.uint8([200, 70, 40]), np.uint8([235, 220, 170])).astype(np.uint8)
    tmp = c.temp_sibling(path)
    try:
        out = oiio.ImageOutput.create(str(tmp))
        spec = oiio.ImageSpec(CHECKER_SIZE, CHECKER_SIZE, 3, "uint8")
        spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
        if out is None or not out.open(str(tmp), spec) or not out.write_image(pixels) or not out.close():
            raise OSError(f"{tmp}: OpenImageIO could not write the texture: {oiio.geterror()}")
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def _planter(stage, material):
    """The in-focus box (14 x 5 x 4 cm) with one face-varying ``st`` square per face."""
    points, counts, indices = c.box((14.0, 5.0, 4.0), (1, 1, 1))
    planter = c.mesh(stage, "/World/Midground/Planter", points, counts, indices, (0.0, 2.5, -30.0))
    corner_uv = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    st = Vt.Vec2fArray([Gf.Vec2f(*uv) for _ in counts for uv in corner_uv])
    primvar = UsdGeom.PrimvarsAPI(planter).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                        UsdGeom.Tokens.faceVarying)
    primvar.Set(st)
    c.bind(planter, material)
    return planter


def _plant(stage, path, base, stem_height, crown_radius, stem_mat, crown_mat):
    """A stem (cylinder) with a round crown (sphere) on top, standing at ``base`` (x, z)."""
    x, z = base
    c.xform(stage, path)
    c.bind(c.cylinder(stage, f"{path}/Stem", 0.25, stem_height, "Y", (x, stem_height / 2.0, z)), stem_mat)
    c.bind(c.sphere(stage, f"{path}/Crown", crown_radius, (x, stem_height + crown_radius * 0.7, z)), crown_mat)


def _tree(stage, path, base, height, radius, trunk_mat, leaves_mat):
    """A trunk (cylinder) under a cone of leaves, standing at ``base`` (x, z)."""
    x, z = base
    c.xform(stage, path)
    trunk = height * 0.35
    c.bind(c.cylinder(stage, f"{path}/Trunk", radius * 0.15, trunk, "Y", (x, trunk / 2.0, z)), trunk_mat)
    crown = height - trunk
    c.bind(c.cone(stage, f"{path}/Leaves", radius, crown, "Y", (x, trunk + crown / 2.0, z)), leaves_mat)


def _scene(stage):
    soil = c.preview_material(stage, "Soil", (0.32, 0.24, 0.16), roughness=0.9)
    stem = c.preview_material(stage, "Stem", (0.25, 0.45, 0.15))
    leaf = c.preview_material(stage, "Leaf", (0.18, 0.55, 0.20))
    blossom = c.preview_material(stage, "Blossom", (0.85, 0.30, 0.45))
    bark = c.preview_material(stage, "Bark", (0.35, 0.22, 0.12), roughness=0.9)
    wood = c.preview_material(stage, "PostWood", (0.62, 0.48, 0.30))

    ground_pts, counts, indices = c.grid_plane(240.0, 160.0, 12, 16)  # z from +10 to the wall at -150
    c.bind(c.mesh(stage, "/World/Ground", ground_pts, counts, indices, (0.0, 0.0, -70.0)), soil)
    wall_pts = [(-110.0, 0.0, 0.0), (110.0, 0.0, 0.0), (110.0, 110.0, 0.0), (-110.0, 110.0, 0.0)]
    wall = c.mesh(stage, "/World/Background/Wall", wall_pts, [4], [0, 1, 2, 3], (0.0, 0.0, -150.0))
    c.display_color(wall, (0.70, 0.66, 0.60))

    # foreground, 14-18 cm from the lens, towards the frame edges (CoC 11-19 px)
    UsdGeom.Scope.Define(stage, "/World/Foreground")
    c.bind(c.cylinder(stage, "/World/Foreground/PostLeft", 0.9, 16.0, "Y", (-5.5, 8.0, -15.0)), wood)
    c.bind(c.cylinder(stage, "/World/Foreground/PostRight", 0.9, 13.0, "Y", (6.5, 6.5, -17.0)), wood)
    c.bind(c.cone(stage, "/World/Foreground/Sprout", 1.6, 6.0, "Y", (5.0, 3.0, -15.5)), leaf)
    c.bind(c.sphere(stage, "/World/Foreground/Bud", 1.2, (-3.2, 13.0, -16.0)), blossom)

    # midground, in focus around 30 cm
    UsdGeom.Scope.Define(stage, "/World/Midground")
    _planter(stage, c.textured_material(stage, "Checker", f"./{TEXTURE}"))
    _plant(stage, "/World/Midground/PlantA", (-5.0, -30.0), 9.0, 2.2, stem, leaf)
    _plant(stage, "/World/Midground/PlantB", (0.5, -31.0), 11.0, 1.8, stem, blossom)
    _plant(stage, "/World/Midground/PlantC", (5.5, -29.0), 8.0, 2.0, stem, leaf)
    c.bind(c.cone(stage, "/World/Midground/Fern", 3.0, 7.0, "Y", (-10.0, 3.5, -33.0)), leaf)

    # background: bushes at 55 cm, trees at 80-95 cm
    UsdGeom.Scope.Define(stage, "/World/Background")
    for i, x in enumerate((-22.0, -8.0, 9.0, 24.0)):
        bush = c.sphere(stage, f"/World/Background/Bush{i}", 6.0, (x, 3.5, -55.0 - 2.0 * i))
        c.display_color(bush, (0.14 + 0.04 * i, 0.42, 0.16))
    for i, (x, z) in enumerate(((-40.0, -85.0), (-14.0, -95.0), (16.0, -90.0), (42.0, -80.0))):
        _tree(stage, f"/World/Background/Tree{i}", (x, z), 55.0 + 5.0 * i, 12.0, bark, leaf)


def author(path) -> pathlib.Path:
    """Write the Garden shot to ``path`` (a ``.usda``) and its texture next to it; returns the path."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_checker(path.with_name(TEXTURE))
    stage = c.new_stage(__doc__.splitlines()[0])
    cam = c.camera(stage, F_STOP, FOCUS_DISTANCE)
    c.camera_pose(cam).look(EYE, TARGET)
    # point light above and to the right: E = L * pi r^2 / d^2 ~ 3 at the planter (d ~ 130 cm)
    c.point_light(stage, "/World/Lights/Lamp", (60.0, 100.0, 10.0), 2.0, 4000.0, (1.0, 0.95, 0.85))
    c.dome_light(stage, "/World/Lights/Sky", 0.3, (0.65, 0.75, 1.0))
    _scene(stage)
    return c.save(stage, path)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m examples.garden OUT.usda", file=sys.stderr)
        return 2
    print(author(args[0]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
