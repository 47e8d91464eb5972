"""The example shots (``examples/``) are what their docstrings claim: deterministic, valid USD,
one documented camera, the motion / lens / area light of their effects and blur of the
documented size at 256 x 256."""

from __future__ import annotations

import math
import pathlib
import sys

import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade, UsdValidation

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # --import-mode=importlib does not put the repository on sys.path
    sys.path.insert(0, str(ROOT))

from examples import SHOTS, build, measure  # noqa: E402
from examples import _common as common  # noqa: E402

NAMES = sorted(SHOTS)
SHUTTER_TIMES = (common.FRAME - 0.25, common.FRAME + 0.25)

# light prim types each shot is documented to have
LIGHTS = {
    "dancing_dummies": ["DistantLight", "DomeLight"],
    "garden": ["DomeLight", "SphereLight"],
    "bouncing_cubes": ["RectLight"],
    "vehicle": ["DiskLight"],
    "space_station": ["DistantLight"],
    "prism": ["RectLight"],
}
MOTION_PX = (8.0, 25.0)  # documented largest on-screen motion over the shutter, pixels at 256
COC_FAR_PX = (10.0, 20.0)  # documented CoC at the far background, pixels at 256


@pytest.fixture(scope="module")
def shots(tmp_path_factory) -> dict[str, pathlib.Path]:
    """Every shot authored once with ``examples.build`` (the fixture the other tests read)."""
    outdir = tmp_path_factory.mktemp("shots")
    build.build(outdir)
    return {name: outdir / name / f"{name}.usda" for name in NAMES}


@pytest.fixture(scope="module")
def stages(shots) -> dict[str, Usd.Stage]:
    return {name: Usd.Stage.Open(str(path)) for name, path in shots.items()}


def effects(name: str) -> set[str]:
    return set(SHOTS[name].EFFECTS.split(","))


def test_shot_names_match_table_1_and_effects_are_known():
    assert NAMES == sorted(["dancing_dummies", "garden", "bouncing_cubes", "vehicle", "space_station", "prism"])
    expected = {"dancing_dummies": "mb", "garden": "dof", "bouncing_cubes": "mb,shadows",
                "vehicle": "shadows", "space_station": "mb,dof", "prism": "shadows,caustics"}
    assert {name: SHOTS[name].EFFECTS for name in NAMES} == expected
    assert all(SHOTS[name].FRAME == 12 for name in NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_authoring_twice_gives_identical_bytes(name, shots, tmp_path):
    module = SHOTS[name]
    again = module.author(tmp_path / name / f"{name}.usda")
    assert again.read_bytes() == shots[name].read_bytes()
    for sidecar in getattr(module, "SIDECARS", ()):
        assert again.with_name(sidecar).read_bytes() == shots[name].with_name(sidecar).read_bytes()


def test_build_prints_one_line_per_file_and_leaves_no_temporaries(tmp_path, capsys):
    assert build.main([str(tmp_path)]) == 0
    printed = [pathlib.Path(line) for line in capsys.readouterr().out.splitlines()]
    on_disk = sorted(p for p in tmp_path.rglob("*") if p.is_file())
    assert sorted(printed) == on_disk
    assert [p for p in on_disk if p.suffix == ".usda"] == sorted(tmp_path / n / f"{n}.usda" for n in NAMES)
    assert not [p for p in on_disk if p.name.startswith(".")]


def test_command_lines_without_an_output_are_usage_errors(capsys):
    assert build.main([]) == 2
    for name in NAMES:
        assert SHOTS[name].main([]) == 2
    assert "usage" in capsys.readouterr().err


@pytest.mark.parametrize("name", NAMES)
def test_stage_opens_without_errors_and_has_the_shared_metadata(name, stages):
    stage = stages[name]
    assert stage.GetCompositionErrors() == []
    registry = UsdValidation.ValidationRegistry()
    errors = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators()).Validate(stage)
    assert [e.GetMessage() for e in errors] == []
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 24.0)
    assert stage.GetTimeCodesPerSecond() == 24.0
    assert stage.GetRootLayer().customLayerData == {"minwarp:frame": 12}
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")


@pytest.mark.parametrize("name", NAMES)
def test_exactly_one_camera_with_the_documented_attributes(name, stages):
    stage, module = stages[name], SHOTS[name]
    cameras = [p.GetPath() for p in stage.Traverse() if p.IsA(UsdGeom.Camera)]
    assert cameras == [Sdf.Path("/World/Camera")]
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    assert cam.GetProjectionAttr().Get() == UsdGeom.Tokens.perspective
    assert cam.GetFocalLengthAttr().Get() == 35.0
    assert (cam.GetHorizontalApertureAttr().Get(), cam.GetVerticalApertureAttr().Get()) == (36.0, 36.0)
    assert tuple(cam.GetClippingRangeAttr().Get()) == (1.0, 10000.0)
    assert (cam.GetShutterOpenAttr().Get(), cam.GetShutterCloseAttr().Get()) == (-0.25, 0.25)
    assert cam.GetFStopAttr().Get() == pytest.approx(module.F_STOP)
    assert cam.GetFocusDistanceAttr().Get() == pytest.approx(module.FOCUS_DISTANCE, abs=1e-4)
    assert (cam.GetFStopAttr().Get() > 0.0) == ("dof" in effects(name))
    for attr in ("focalLength", "horizontalAperture", "verticalAperture", "clippingRange", "fStop",
                 "focusDistance", "shutter:open", "shutter:close"):
        assert cam.GetPrim().GetAttribute(attr).HasAuthoredValue(), attr


@pytest.mark.parametrize("name", NAMES)
def test_camera_aims_at_the_subject(name, stages):
    """The documented target (the focus point) projects to the image centre at the frame."""
    stage = stages[name]
    target = getattr(SHOTS[name], "TARGET", (0.0, 0.0, 0.0))
    project = measure._Projector(UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")), common.FRAME, 256)
    x, y, depth = project(Gf.Vec3d(*target))
    assert (x, y) == pytest.approx((128.0, 128.0), abs=0.01)
    if "dof" in effects(name):
        assert depth == pytest.approx(SHOTS[name].FOCUS_DISTANCE, rel=1e-5)


def _moving(stage) -> list[str]:
    """Prims whose world transform or points differ between shutter open and close of frame 12."""
    early, late = (UsdGeom.XformCache(t) for t in SHUTTER_TIMES)
    moving = []
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Xformable):
            a, b = early.GetLocalToWorldTransform(prim), late.GetLocalToWorldTransform(prim)
            if not Gf.IsClose(a, b, 1e-9):
                moving.append(str(prim.GetPath()))
                continue
        if prim.IsA(UsdGeom.PointBased):
            points = UsdGeom.PointBased(prim).GetPointsAttr()
            if points.Get(SHUTTER_TIMES[0]) != points.Get(SHUTTER_TIMES[1]):
                moving.append(str(prim.GetPath()))
    return moving


@pytest.mark.parametrize("name", NAMES)
def test_motion_exists_exactly_in_motion_blur_shots(name, stages):
    moving = _moving(stages[name])
    if "mb" in effects(name):
        assert moving
    else:
        assert moving == []


def test_dancing_dummies_has_a_deforming_mesh_with_fixed_topology_and_an_ngon_mesh(stages):
    stage = stages["dancing_dummies"]
    meshes = [UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    deforming = [m for m in meshes if m.GetPointsAttr().Get(SHUTTER_TIMES[0]) != m.GetPointsAttr().Get(SHUTTER_TIMES[1])]
    assert [str(m.GetPath()) for m in deforming] == ["/World/Dummies/DummyC/Torso"]
    torso = deforming[0]
    assert torso.GetPointsAttr().GetNumTimeSamples() == 24
    assert torso.GetFaceVertexIndicesAttr().GetNumTimeSamples() == 0
    assert torso.GetExtentAttr().GetNumTimeSamples() == 24
    assert any(max(m.GetFaceVertexCountsAttr().Get()) > 4 for m in meshes)


def test_space_station_camera_moves_and_the_station_spins(stages):
    moving = _moving(stages["space_station"])
    assert "/World/Camera" in moving
    assert "/World/Station/Ring" in moving
    assert "/World/Background/Planet" not in moving


@pytest.mark.parametrize("name", NAMES)
def test_blur_sizes_are_the_documented_ones(name, stages):
    report = measure.blur(stages[name])
    if "mb" in effects(name):
        assert MOTION_PX[0] <= report.motion_px <= MOTION_PX[1]
    else:
        assert report.motion_px == 0.0
    if "dof" in effects(name):
        assert COC_FAR_PX[0] <= report.coc_far_px <= COC_FAR_PX[1]
        assert report.coc_max_px <= 25.0
    else:
        assert report.coc_max_px == 0.0


def test_coc_formula_matches_the_garden_docstring():
    assert common.coc_px(2.0, 30.0, 150.0) == pytest.approx(13.1, abs=0.05)
    assert common.coc_px(2.0, 30.0, 30.0) == 0.0
    assert common.coc_px(0.0, 30.0, 150.0) == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_lights_are_the_documented_ones_and_fully_authored(name, stages):
    lights = measure.light_summary(stages[name])
    assert sorted(kind for _, kind, _ in lights) == LIGHTS[name]
    area = [path for path, _, is_area in lights if is_area]
    assert len(area) == (1 if "shadows" in effects(name) else 0)
    for path, _, _ in lights:
        prim = stages[name].GetPrimAtPath(path)
        for attr in ("inputs:intensity", "inputs:exposure", "inputs:color", "inputs:normalize"):
            assert prim.GetAttribute(attr).HasAuthoredValue(), f"{path}.{attr}"
        assert UsdLux.LightAPI(prim).GetIntensityAttr().Get() > 0.0


def _closed_mesh_volume(points, counts, indices):
    """Signed volume of a closed polygon mesh, or None if some edge is not shared by exactly two
    oppositely wound faces (an open or inconsistently wound surface)."""
    edges: dict[tuple[int, int], int] = {}
    volume, offset = 0.0, 0
    for n in counts:
        face = indices[offset:offset + n]
        offset += n
        for k in range(n):
            edge = (face[k], face[(k + 1) % n])
            edges[edge] = edges.get(edge, 0) + 1
        p0 = points[face[0]]
        for k in range(1, n - 1):
            volume += Gf.Dot(Gf.Vec3d(p0), Gf.Cross(Gf.Vec3d(points[face[k]]), Gf.Vec3d(points[face[k + 1]]))) / 6.0
    closed = all(count == 1 and edges.get((b, a)) == 1 for (a, b), count in edges.items())
    return volume if closed else None


@pytest.mark.parametrize("name", NAMES)
def test_meshes_face_outwards(name, stages):
    """Closed meshes have positive volume (right-handed, outward faces); open ones face the camera."""
    stage = stages[name]
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    eye = camera.GetCamera(common.FRAME).transform.ExtractTranslation()
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
        assert mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.rightHanded
        points = mesh.GetPointsAttr().Get(common.FRAME)
        counts, indices = mesh.GetFaceVertexCountsAttr().Get(), mesh.GetFaceVertexIndicesAttr().Get()
        volume = _closed_mesh_volume(points, counts, indices)
        if volume is not None:
            assert volume > 0.0, prim.GetPath()
            continue
        world = UsdGeom.XformCache(common.FRAME).GetLocalToWorldTransform(prim)
        offset = 0
        for n in counts:
            a, b, c = (world.Transform(Gf.Vec3d(points[indices[offset + k]])) for k in (0, 1, 2))
            offset += n
            assert Gf.Dot(Gf.Cross(b - a, c - a), eye - a) > 0.0, prim.GetPath()


@pytest.mark.parametrize("name", NAMES)
def test_gprims_author_their_values_and_have_a_colour(name, stages):
    stage = stages[name]
    required = {UsdGeom.Cube: ["size"], UsdGeom.Sphere: ["radius"], UsdGeom.Cylinder: ["radius", "height", "axis"],
                UsdGeom.Cone: ["radius", "height", "axis"],
                UsdGeom.Mesh: ["points", "faceVertexCounts", "faceVertexIndices", "subdivisionScheme"]}
    gprims = measure.gprims(stage)
    assert gprims
    for prim in gprims:
        for schema, attrs in required.items():
            if prim.IsA(schema):
                for attr in attrs + ["extent", "doubleSided"]:
                    assert prim.GetAttribute(attr).HasAuthoredValue(), f"{prim.GetPath()}.{attr}"
        for t in (Usd.TimeCode.Default(), common.FRAME):
            computed = UsdGeom.Boundable.ComputeExtentFromPlugins(UsdGeom.Boundable(prim), t)
            authored = UsdGeom.Boundable(prim).GetExtentAttr().Get(t)
            if computed is not None and authored is not None:
                for lo_hi in range(2):
                    assert Gf.IsClose(Gf.Vec3d(computed[lo_hi]), Gf.Vec3d(authored[lo_hi]), 1e-3), prim.GetPath()
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        has_display_color = UsdGeom.Gprim(prim).GetDisplayColorAttr().HasAuthoredValue()
        assert bool(material) != has_display_color, prim.GetPath()
    bound = sum(bool(UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial()[0]) for p in gprims)
    assert bound > len(gprims) / 2  # most objects use a material, a few displayColor


def test_garden_texture_exists_and_resolves_from_the_stage(shots, stages):
    import OpenImageIO as oiio

    stage = stages["garden"]
    textures = [UsdShade.Shader(p) for p in stage.Traverse()
                if p.IsA(UsdShade.Shader) and UsdShade.Shader(p).GetIdAttr().Get() == "UsdUVTexture"]
    assert len(textures) == 1
    asset = textures[0].GetInput("file").Get()
    assert asset.resolvedPath
    resolved = pathlib.Path(asset.resolvedPath)
    assert resolved == shots["garden"].with_name(SHOTS["garden"].TEXTURE)
    spec = oiio.ImageInput.open(str(resolved)).spec()
    assert (spec.width, spec.height, spec.nchannels) == (32, 32, 3)
    source = textures[0].GetInput("st").GetConnectedSources()[0][0].source
    reader = UsdShade.Shader(source.GetPrim())
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
    assert reader.GetInput("varname").Get() == "st"

    material_path = textures[0].GetPrim().GetParent().GetPath()
    users = [p for p in measure.gprims(stage)
             if UsdShade.MaterialBindingAPI(p).ComputeBoundMaterial()[0].GetPath() == material_path]
    assert len(users) == 1 and users[0].IsA(UsdGeom.Mesh)
    st = UsdGeom.PrimvarsAPI(users[0]).GetPrimvar("st")
    assert st.GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert len(st.Get()) == sum(UsdGeom.Mesh(users[0]).GetFaceVertexCountsAttr().Get())


def test_aim_angles_turn_minus_z_towards_the_target():
    eye, target = (3.0, 4.0, 5.0), (-2.0, 1.0, -7.0)
    yaw, pitch = common.aim_angles(eye, target)
    rotation = Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), pitch)) * \
        Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(0, 1, 0), yaw))  # row vectors: Rx first
    forward = rotation.TransformDir(Gf.Vec3d(0, 0, -1))
    expected = (Gf.Vec3d(*target) - Gf.Vec3d(*eye)).GetNormalized()
    assert Gf.IsClose(forward, expected, 1e-9)
    assert math.isclose(common.px_per_unit(80.0), 256 * 3.5 / (3.6 * 80.0))


def test_prism_is_a_dispersive_dielectric_that_auto_turns_caustics_on(shots):
    from planner.effects import resolve_effects
    from tools.shot import Shot

    shot = Shot.open(shots["prism"])
    glass = [m for m in shot.snapshot(shot.frame).meshes if m.dielectric is not None]
    assert [m.prim_path for m in glass] == ["/World/Prism"]
    assert glass[0].dielectric.ior == pytest.approx(SHOTS["prism"].GLASS["ior"], abs=1e-6)
    assert glass[0].dielectric.abbe == pytest.approx(SHOTS["prism"].GLASS["abbe"], abs=1e-5)
    assert resolve_effects(shot, shot.camera, shot.frame, "auto").names == ("shadows", "caustics")


def test_demo_runs_the_table_1_shots_without_the_prism():
    from examples import DEMO_NAMES

    assert set(DEMO_NAMES) == set(NAMES) - {"prism"}
