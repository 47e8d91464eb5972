"""Shared authoring helpers for the example shots: stage settings, camera, lights, materials, prims.

Conventions of every shot (see ``examples/README.md``):

- Y-up, ``metersPerUnit = 0.01`` (one scene unit is a centimetre).
- Frames 1-24 at 24 fps; the shot is rendered at :data:`FRAME` (also stored as the root layer's
  ``customLayerData["minwarp:frame"]``).
- One ``UsdGeom.Camera`` at ``/World/Camera``: focalLength 35 and apertures 36 x 36 (USD stores
  them in tenths of a scene unit, so 3.5 cm and 3.6 cm), clippingRange (1, 10000).
- Poses are ``translate`` then ``rotateY`` (yaw) then ``rotateX`` (pitch): ``p_world = T Ry Rx p``.
- Everything is authored explicitly (no schema fallbacks) and deterministically (no randomness),
  so authoring twice gives byte-identical files.
"""

from __future__ import annotations

import math
import os
import pathlib

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, Vt

FRAME = 12  # the frame each shot is rendered at
START_FRAME = 1
END_FRAME = 24
FPS = 24.0
FRAMES = tuple(range(START_FRAME, END_FRAME + 1))

FOCAL_LENGTH = 35.0  # tenths of a scene unit (3.5 cm)
APERTURE = 36.0  # tenths of a scene unit, horizontal and vertical (square film back)
CLIPPING_RANGE = (1.0, 10000.0)  # scene units
SHUTTER = (-0.25, 0.25)  # frames relative to the rendered frame
REFERENCE_WIDTH = 256  # pixels; the blur sizes quoted in comments are at this resolution

DECIMALS = 5  # authored floats are rounded to this many decimals (readable, stable text)


def r(value: float) -> float:
    """``value`` rounded to :data:`DECIMALS` decimals (``-0.0`` becomes ``0.0``)."""
    return round(float(value), DECIMALS) + 0.0


def vec3(x: float, y: float, z: float) -> Gf.Vec3d:
    return Gf.Vec3d(r(x), r(y), r(z))


# --------------------------------------------------------------------------- stage and file


def new_stage(doc: str) -> Usd.Stage:
    """An in-memory stage with the shared stage metadata and an empty ``/World`` default prim."""
    stage = Usd.Stage.CreateInMemory("shot.usda")
    layer = stage.GetRootLayer()
    layer.documentation = doc
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetStartTimeCode(START_FRAME)
    stage.SetEndTimeCode(END_FRAME)
    stage.SetTimeCodesPerSecond(FPS)
    stage.SetFramesPerSecond(FPS)
    layer.customLayerData = {"minwarp:frame": FRAME}
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    UsdGeom.Scope.Define(stage, "/World/Lights")
    UsdGeom.Scope.Define(stage, "/World/Looks")
    return stage


def temp_sibling(path: pathlib.Path) -> pathlib.Path:
    """A temporary name next to ``path`` that keeps its extension (the format is chosen by it)."""
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def save(stage: Usd.Stage, path: os.PathLike | str) -> pathlib.Path:
    """Write the stage's root layer to ``path`` atomically (temporary name, then rename)."""
    path = pathlib.Path(path)
    if path.suffix != ".usda":
        raise ValueError(f"{path}: the example shots are written as .usda")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_sibling(path)
    try:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise OSError(f"{tmp}: USD could not write the layer")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


# --------------------------------------------------------------------------- poses


def aim_angles(eye, target) -> tuple[float, float]:
    """(yaw, pitch) in degrees that turn local -Z at ``eye`` towards ``target``.

    With ``p_world = T(eye) Ry(yaw) Rx(pitch) p``, local -Z maps to
    ``(-sin yaw cos pitch, sin pitch, -cos yaw cos pitch)``.
    """
    dx, dy, dz = (target[i] - eye[i] for i in range(3))
    horizontal = math.hypot(dx, dz)
    yaw = math.degrees(math.atan2(-dx, -dz)) if horizontal > 0.0 else 0.0
    pitch = math.degrees(math.atan2(dy, horizontal))
    return yaw, pitch


class Pose:
    """The translate / rotateY / rotateX ops of one prim; set them at default time or per frame."""

    def __init__(self, prim: Usd.Prim, scale=None):
        xf = UsdGeom.Xformable(prim)
        self.translate = xf.AddTranslateOp()
        self.yaw = xf.AddRotateYOp()
        self.pitch = xf.AddRotateXOp()
        if scale is not None:
            xf.AddScaleOp().Set(Gf.Vec3f(*(r(s) for s in scale)))

    @classmethod
    def animated(cls, prim: Usd.Prim) -> "Pose":
        """The pose ops a helper already authored on ``prim``, static values cleared for time samples."""
        pose = cls.__new__(cls)
        ops = {op.GetOpName(): op for op in UsdGeom.Xformable(prim).GetOrderedXformOps()}
        pose.translate = ops["xformOp:translate"]
        pose.yaw = ops["xformOp:rotateY"]
        pose.pitch = ops["xformOp:rotateX"]
        for op in (pose.translate, pose.yaw, pose.pitch):
            op.GetAttr().Clear()
        return pose

    def set(self, translate, yaw: float = 0.0, pitch: float = 0.0, time=Usd.TimeCode.Default()):
        self.translate.Set(vec3(*translate), time)
        self.yaw.Set(r(yaw), time)
        self.pitch.Set(r(pitch), time)

    def look(self, eye, target, time=Usd.TimeCode.Default()):
        self.set(eye, *aim_angles(eye, target), time=time)


def xform(stage: Usd.Stage, path: str, translate=(0.0, 0.0, 0.0), yaw=0.0, pitch=0.0, scale=None) -> Pose:
    """Define an ``Xform`` at ``path`` with a static pose; returns its :class:`Pose`."""
    pose = Pose(UsdGeom.Xform.Define(stage, path).GetPrim(), scale=scale)
    pose.set(translate, yaw, pitch)
    return pose


# --------------------------------------------------------------------------- camera


def camera(stage: Usd.Stage, f_stop: float, focus_distance: float) -> UsdGeom.Camera:
    """The shot camera at ``/World/Camera``; the caller sets its pose (:func:`camera_pose`)."""
    cam = UsdGeom.Camera.Define(stage, "/World/Camera")
    cam.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    cam.CreateFocalLengthAttr(FOCAL_LENGTH)
    cam.CreateHorizontalApertureAttr(APERTURE)
    cam.CreateVerticalApertureAttr(APERTURE)
    cam.CreateHorizontalApertureOffsetAttr(0.0)
    cam.CreateVerticalApertureOffsetAttr(0.0)
    cam.CreateClippingRangeAttr(Gf.Vec2f(*CLIPPING_RANGE))
    cam.CreateFStopAttr(r(f_stop))
    cam.CreateFocusDistanceAttr(r(focus_distance))
    cam.CreateShutterOpenAttr(SHUTTER[0])
    cam.CreateShutterCloseAttr(SHUTTER[1])
    cam.CreateExposureAttr(0.0)
    return cam


def camera_pose(cam: UsdGeom.Camera) -> Pose:
    return Pose(cam.GetPrim())


def coc_px(f_stop: float, focus_distance: float, z: float) -> float:
    """Thin-lens circle of confusion diameter (pixels at :data:`REFERENCE_WIDTH`) of depth ``z``.

    ``CoC_px = A |z - z_f| / z * f / (z_f - f) * W / horizontalAperture`` with the focal length
    ``f`` and the aperture diameter ``A = f / N`` in scene units (USD lengths / 10).
    """
    f = FOCAL_LENGTH / 10.0
    aperture = f / f_stop if f_stop > 0.0 else 0.0
    return aperture * abs(z - focus_distance) / z * f / (focus_distance - f) * REFERENCE_WIDTH / (APERTURE / 10.0)


def px_per_unit(z: float) -> float:
    """Pixels (at :data:`REFERENCE_WIDTH`) per scene unit of lateral motion at depth ``z``."""
    return REFERENCE_WIDTH * (FOCAL_LENGTH / 10.0) / ((APERTURE / 10.0) * z)


# --------------------------------------------------------------------------- lights


def _light_common(light, intensity: float, color, exposure: float = 0.0, normalize: bool = False):
    light.CreateIntensityAttr(r(intensity))
    light.CreateExposureAttr(r(exposure))
    light.CreateColorAttr(Gf.Vec3f(*(r(c) for c in color)))
    light.CreateNormalizeAttr(normalize)
    light.CreateEnableColorTemperatureAttr(False)
    light.CreateDiffuseAttr(1.0)
    light.CreateSpecularAttr(1.0)
    return light


def distant_light(stage, path, direction_from, intensity, color=(1.0, 1.0, 1.0)) -> UsdLux.DistantLight:
    """A sun shining from ``direction_from`` towards the origin; ``angle = 0``: hard shadows.

    ``intensity`` is the irradiance on a surface facing the light (normalize off).
    """
    light = _light_common(UsdLux.DistantLight.Define(stage, path), intensity, color)
    light.CreateAngleAttr(0.0)
    Pose(light.GetPrim()).look(direction_from, (0.0, 0.0, 0.0))
    return light


def point_light(stage, path, position, radius, intensity, color=(1.0, 1.0, 1.0)) -> UsdLux.SphereLight:
    """A ``SphereLight`` with ``treatAsPoint``: hard shadows; ``radius`` only scales its power."""
    light = _light_common(UsdLux.SphereLight.Define(stage, path), intensity, color)
    light.CreateRadiusAttr(r(radius))
    light.CreateTreatAsPointAttr(True)
    Pose(light.GetPrim()).set(position)
    return light


def dome_light(stage, path, intensity, color) -> UsdLux.DomeLight:
    """A constant-colour environment (no texture): a weak fill."""
    light = _light_common(UsdLux.DomeLight.Define(stage, path), intensity, color)
    light.CreateTextureFormatAttr(UsdLux.Tokens.automatic)
    Pose(light.GetPrim()).set((0.0, 0.0, 0.0))
    return light


def rect_light(stage, path, position, target, width, height, intensity, color=(1.0, 1.0, 1.0)):
    """A one-sided ``RectLight`` (emits along its local -Z) at ``position`` facing ``target``."""
    light = _light_common(UsdLux.RectLight.Define(stage, path), intensity, color)
    light.CreateWidthAttr(r(width))
    light.CreateHeightAttr(r(height))
    Pose(light.GetPrim()).look(position, target)
    return light


def disk_light(stage, path, position, target, radius, intensity, color=(1.0, 1.0, 1.0)):
    """A one-sided ``DiskLight`` (emits along its local -Z) at ``position`` facing ``target``."""
    light = _light_common(UsdLux.DiskLight.Define(stage, path), intensity, color)
    light.CreateRadiusAttr(r(radius))
    Pose(light.GetPrim()).look(position, target)
    return light


# --------------------------------------------------------------------------- materials


def preview_material(stage, name: str, color, roughness: float = 0.6) -> UsdShade.Material:
    """``/World/Looks/<name>``: a ``UsdPreviewSurface`` with a constant diffuse colour."""
    material = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
    shader = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/PreviewSurface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*(r(c) for c in color)))
    _surface_constants(shader, roughness)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def _surface_constants(shader: UsdShade.Shader, roughness: float):
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(r(roughness))
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    shader.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(0)
    shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)


def textured_material(stage, name: str, texture_file: str) -> UsdShade.Material:
    """``/World/Looks/<name>``: diffuse colour from ``texture_file`` (sRGB) looked up at ``st``."""
    root = f"/World/Looks/{name}"
    material = UsdShade.Material.Define(stage, root)
    reader = UsdShade.Shader.Define(stage, f"{root}/StReader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    reader.CreateInput("fallback", Sdf.ValueTypeNames.Float2).Set(Gf.Vec2f(0.0, 0.0))
    st = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)
    texture = UsdShade.Shader.Define(stage, f"{root}/DiffuseTexture")
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(texture_file))
    texture.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
    texture.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("repeat")
    texture.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("repeat")
    texture.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(1.0, 1.0, 1.0, 1.0))
    texture.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.0, 0.0, 0.0, 0.0))
    texture.CreateInput("fallback", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.5, 0.5, 0.5, 1.0))
    texture.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st)
    rgb = texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surface = UsdShade.Shader.Define(stage, f"{root}/PreviewSurface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    _surface_constants(surface, 0.7)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    return material


def bind(gprim, material: UsdShade.Material):
    UsdShade.MaterialBindingAPI.Apply(gprim.GetPrim()).Bind(material)
    return gprim


def display_color(gprim, color):
    """A constant ``primvars:displayColor`` (the object has no bound material)."""
    gprim.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(
        Vt.Vec3fArray([Gf.Vec3f(*(r(c) for c in color))])
    )
    return gprim


# --------------------------------------------------------------------------- implicit prims


def _gprim(gprim, extent_half):
    gprim.CreateDoubleSidedAttr(False)
    hx, hy, hz = extent_half
    gprim.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-hx, -hy, -hz), Gf.Vec3f(hx, hy, hz)]))
    return gprim


def cube(stage, path, size, translate=(0.0, 0.0, 0.0), yaw=0.0, pitch=0.0, scale=None):
    """A ``Cube`` of edge ``size`` centred at its pose."""
    prim = UsdGeom.Cube.Define(stage, path)
    prim.CreateSizeAttr(r(size))
    Pose(prim.GetPrim(), scale=scale).set(translate, yaw, pitch)
    h = r(size / 2.0)
    return _gprim(prim, (h, h, h))


def sphere(stage, path, radius, translate=(0.0, 0.0, 0.0), scale=None):
    prim = UsdGeom.Sphere.Define(stage, path)
    prim.CreateRadiusAttr(r(radius))
    Pose(prim.GetPrim(), scale=scale).set(translate)
    return _gprim(prim, (r(radius),) * 3)


def _axial(prim, radius, height, axis):
    prim.CreateRadiusAttr(r(radius))
    prim.CreateHeightAttr(r(height))
    prim.CreateAxisAttr(axis)
    half = {"X": (height / 2.0, radius, radius), "Y": (radius, height / 2.0, radius),
            "Z": (radius, radius, height / 2.0)}[axis]
    return _gprim(prim, tuple(r(h) for h in half))


def cylinder(stage, path, radius, height, axis="Y", translate=(0.0, 0.0, 0.0), yaw=0.0, pitch=0.0):
    """A capped ``Cylinder`` centred at its pose, its length along ``axis``."""
    prim = UsdGeom.Cylinder.Define(stage, path)
    Pose(prim.GetPrim()).set(translate, yaw, pitch)
    return _axial(prim, radius, height, axis)


def cone(stage, path, radius, height, axis="Y", translate=(0.0, 0.0, 0.0)):
    """A ``Cone`` centred at its pose, apex towards +``axis``."""
    prim = UsdGeom.Cone.Define(stage, path)
    Pose(prim.GetPrim()).set(translate)
    return _axial(prim, radius, height, axis)


# --------------------------------------------------------------------------- meshes


def mesh(stage, path, points, counts, indices, translate=(0.0, 0.0, 0.0), yaw=0.0, pitch=0.0):
    """A polygonal ``Mesh`` (no subdivision, right-handed: counter-clockwise faces face out)."""
    prim = UsdGeom.Mesh.Define(stage, path)
    prim.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    prim.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    prim.CreateDoubleSidedAttr(False)
    prim.CreateFaceVertexCountsAttr(Vt.IntArray(list(counts)))
    prim.CreateFaceVertexIndicesAttr(Vt.IntArray(list(indices)))
    set_points(prim, points)
    Pose(prim.GetPrim()).set(translate, yaw, pitch)
    return prim


def set_points(prim: UsdGeom.Mesh, points, time=Usd.TimeCode.Default()):
    """Author ``points`` and the matching ``extent`` at ``time``."""
    pts = Vt.Vec3fArray([Gf.Vec3f(r(x), r(y), r(z)) for x, y, z in points])
    prim.CreatePointsAttr().Set(pts, time)
    prim.CreateExtentAttr().Set(UsdGeom.PointBased.ComputeExtent(pts), time)


def grid_plane(width: float, depth: float, nx: int, nz: int, y: float = 0.0):
    """(points, counts, indices) of an upward-facing ``nx`` x ``nz`` quad grid in the XZ plane.

    Centred at the origin. Split into a grid, not one quad, so that rasterizers clip small
    triangles near the camera and the blur estimates see points all over it.
    """
    points = [(width * (i / nx - 0.5), y, depth * (0.5 - k / nz)) for k in range(nz + 1) for i in range(nx + 1)]
    counts, indices = [], []
    for k in range(nz):
        for i in range(nx):
            a = k * (nx + 1) + i
            counts.append(4)
            indices += [a, a + 1, a + nx + 2, a + nx + 1]
    return points, counts, indices


def box(size, divisions=(1, 1, 1)):
    """(points, counts, indices) of an axis-aligned box centred at the origin, faces split into quads.

    ``size`` is (x, y, z); ``divisions`` the number of quads along each axis. Points on shared
    edges are shared, so the surface is watertight.
    """
    n = divisions
    index: dict[tuple[int, int, int], int] = {}
    points: list[tuple[float, float, float]] = []

    def vid(i, j, k):
        key = (i, j, k)
        if key not in index:
            index[key] = len(points)
            points.append(tuple(size[a] * ((i, j, k)[a] / n[a] - 0.5) for a in range(3)))
        return index[key]

    counts, indices = [], []
    for axis in range(3):
        u, v = (axis + 1) % 3, (axis + 2) % 3
        for side in (0, n[axis]):
            for a in range(n[u]):
                for b in range(n[v]):
                    corners = [(a, b), (a + 1, b), (a + 1, b + 1), (a, b + 1)]
                    if side == 0:
                        corners.reverse()
                    face = []
                    for cu, cv in corners:
                        ijk = [0, 0, 0]
                        ijk[axis], ijk[u], ijk[v] = side, cu, cv
                        face.append(vid(*ijk))
                    counts.append(4)
                    indices.extend(face)
    return points, counts, indices


def prism(sides: int, radius: float, height: float):
    """(points, counts, indices) of a regular ``sides``-gon prism along Y: two n-gon caps + quads."""
    bottom = [(radius * math.cos(2 * math.pi * k / sides), -height / 2.0,
               -radius * math.sin(2 * math.pi * k / sides)) for k in range(sides)]
    top = [(x, height / 2.0, z) for x, _, z in bottom]
    points = bottom + top
    counts = [sides, sides] + [4] * sides
    indices = list(range(sides - 1, -1, -1)) + list(range(sides, 2 * sides))
    for k in range(sides):
        k1 = (k + 1) % sides
        indices += [k, k1, sides + k1, sides + k]
    return points, counts, indices


def torus(major: float, minor: float, segments: int, sides: int):
    """(points, counts, indices) of a quad torus around Y (ring in the XZ plane)."""
    points = []
    for i in range(segments):
        phi = 2 * math.pi * i / segments
        for j in range(sides):
            theta = 2 * math.pi * j / sides
            rho = major + minor * math.cos(theta)
            points.append((rho * math.cos(phi), minor * math.sin(theta), -rho * math.sin(phi)))
    counts, indices = [], []
    for i in range(segments):
        i1 = (i + 1) % segments
        for j in range(sides):
            j1 = (j + 1) % sides
            counts.append(4)
            indices += [i * sides + j, i1 * sides + j, i1 * sides + j1, i * sides + j1]
    return points, counts, indices
