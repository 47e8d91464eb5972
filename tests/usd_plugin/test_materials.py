"""Albedo: displayColor interpolations, UsdPreviewSurface constants and textures, fallbacks."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from tests.usd_plugin.stages import add_camera, add_mesh, add_quad, item_by_path, new_stage, scene_of


def srgb_to_linear(x):
    """The sRGB EOTF (IEC 61966-2-1) on encoded values in [0, 1]."""
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)

TWO_QUADS = dict(points=[(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)],
                 counts=[4, 4], indices=[0, 1, 2, 3, 1, 4, 5, 2])


def _stage():
    stage = new_stage()
    add_camera(stage)
    return stage


def _two_quads(stage, path="/World/M"):
    return add_mesh(stage, path, **TWO_QUADS)


def _item(stage, path="/World/M"):
    scene = scene_of(stage)
    return item_by_path(scene.snapshot(1.0), path), scene


def _display(mesh, values, interpolation, indices=None):
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, interpolation)
    pv.Set(Vt.Vec3fArray([Gf.Vec3f(*v) for v in values]))
    if indices is not None:
        pv.SetIndices(Vt.IntArray(indices))


def test_no_material_and_no_display_color_is_neutral_grey():
    stage = _stage()
    _two_quads(stage)
    item, _ = _item(stage)
    assert item.corner_colors.shape == (4, 3, 3) and item.corner_colors.dtype == np.float32
    assert np.allclose(item.corner_colors, 0.18)
    assert item.material_path is None and item.texture is None


def test_display_color_constant_uniform_vertex_face_varying_and_indexed():
    red, green, blue = (1, 0, 0), (0, 1, 0), (0, 0, 1)
    stage = _stage()
    _display(_two_quads(stage, "/World/C"), [red], UsdGeom.Tokens.constant)
    _display(_two_quads(stage, "/World/U"), [red, green], UsdGeom.Tokens.uniform)
    _display(_two_quads(stage, "/World/V"), [(i / 5, 0, 0) for i in range(6)],
             UsdGeom.Tokens.vertex)
    _display(_two_quads(stage, "/World/F"), [(i / 7, 0, 0) for i in range(8)],
             UsdGeom.Tokens.faceVarying)
    _display(_two_quads(stage, "/World/I"), [red, blue], UsdGeom.Tokens.uniform, indices=[1, 0])
    snap = scene_of(stage).snapshot(1.0)
    c = item_by_path(snap, "/World/C")
    assert np.allclose(c.corner_colors, red)
    u = item_by_path(snap, "/World/U")
    assert np.allclose(u.corner_colors[u.face_index == 0], red)
    assert np.allclose(u.corner_colors[u.face_index == 1], green)
    v = item_by_path(snap, "/World/V")
    assert np.allclose(v.corner_colors[..., 0], v.triangles / 5)
    f = item_by_path(snap, "/World/F")
    # quads fan as (0, 1, 2), (0, 2, 3) in face-varying slots 0..3 and 4..7
    assert np.allclose(f.corner_colors[..., 0] * 7, [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    i = item_by_path(snap, "/World/I")
    assert np.allclose(i.corner_colors[i.face_index == 0], blue)


def _material(stage, path="/World/Mat"):
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, path + "/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material, shader


def _bind(prim, material):
    UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)


def test_preview_surface_constant_diffuse_wins_over_display_color():
    stage = _stage()
    mesh = _two_quads(stage)
    _display(mesh, [(1, 0, 0)], UsdGeom.Tokens.constant)
    material, shader = _material(stage)
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.2, 0.4, 0.6))
    _bind(mesh.GetPrim(), material)
    item, _ = _item(stage)
    assert np.allclose(item.corner_colors, (0.2, 0.4, 0.6))
    assert item.material_path == "/World/Mat"


def _write_image(path, pixels: np.ndarray, fmt: str):
    h, w, c = pixels.shape
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), oiio.ImageSpec(w, h, c, fmt))
    assert out.write_image(pixels)
    out.close()


def _textured(stage, tex_path, color_space=None, st_interp=UsdGeom.Tokens.faceVarying):
    mesh = add_quad(stage, "/World/M")
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("uv", Sdf.ValueTypeNames.TexCoord2fArray, st_interp)
    st.Set(Vt.Vec2fArray([Gf.Vec2f(0, 0), Gf.Vec2f(1, 0), Gf.Vec2f(1, 1), Gf.Vec2f(0, 1)]))
    material, surface = _material(stage)
    tex = UsdShade.Shader.Define(stage, "/World/Mat/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(tex_path))
    if color_space:
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(color_space)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("scale", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(2, 2, 2, 1))
    tex.CreateInput("bias", Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(0.1, 0, 0, 0))
    reader = UsdShade.Shader.Define(stage, "/World/Mat/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("uv")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(
        reader.ConnectableAPI(), "result")
    diffuse = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    diffuse.Set(Gf.Vec3f(0.3, 0.6, 0.9))  # the fallback under the connection
    _bind(mesh.GetPrim(), material)
    return mesh


PIXELS8 = np.array([[[0, 64, 128], [255, 32, 16]], [[200, 100, 50], [10, 20, 30]]], np.uint8)


@pytest.mark.parametrize("color_space, srgb", [("sRGB", True), ("raw", False), ("auto", True), (None, True)])
def test_8_bit_texture_is_decoded_by_source_color_space(tmp_path, color_space, srgb):
    png = tmp_path / "t.png"
    _write_image(png, PIXELS8, "uint8")
    stage = _stage()
    _textured(stage, png, color_space)
    item, scene = _item(stage)
    assert item.texture is not None
    expected = PIXELS8.astype(np.float32) / 255.0
    if srgb:
        expected = srgb_to_linear(expected)
    assert item.texture.image.shape == (2, 2, 3) and item.texture.image.dtype == np.float32
    assert np.allclose(item.texture.image, expected, atol=5e-5)  # OCIO's sRGB curve: within 3e-5
    assert item.texture.image[0, 0, 1] == pytest.approx(expected[0, 0, 1], abs=5e-5)  # row 0 = file top
    assert (item.texture.wrap_s, item.texture.wrap_t) == ("clamp", "repeat")
    assert np.allclose(item.texture.scale, 2) and np.allclose(item.texture.bias, (0.1, 0, 0))
    assert np.allclose(item.corner_uvs, [[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]])
    assert not [w for w in scene.warnings if "texture" in w]


def test_float_texture_in_auto_mode_is_raw(tmp_path):
    exr = tmp_path / "t.exr"
    pixels = np.array([[[0.5, 2.0, 0.25]]], np.float32)
    _write_image(exr, pixels, "float")
    stage = _stage()
    _textured(stage, exr)
    item, _ = _item(stage)
    assert np.allclose(item.texture.image, pixels)


def test_missing_texture_warns_naming_the_file_and_falls_back(tmp_path):
    stage = _stage()
    _textured(stage, tmp_path / "nowhere.png")
    item, scene = _item(stage)
    assert item.texture is None and item.corner_uvs is None
    assert np.allclose(item.corner_colors, (0.3, 0.6, 0.9))  # the diffuseColor value
    assert [w for w in scene.warnings if "nowhere.png" in w and "missing" in w]


def test_materialx_only_material_warns_and_uses_display_color():
    stage = _stage()
    mesh = _two_quads(stage)
    _display(mesh, [(0.1, 0.2, 0.3)], UsdGeom.Tokens.constant)
    material = UsdShade.Material.Define(stage, "/World/Mtlx")
    std = UsdShade.Shader.Define(stage, "/World/Mtlx/Std")
    std.CreateIdAttr("ND_standard_surface_surfaceshader")
    material.CreateSurfaceOutput("mtlx").ConnectToSource(std.ConnectableAPI(), "out")
    _bind(mesh.GetPrim(), material)
    item, scene = _item(stage)
    assert np.allclose(item.corner_colors, (0.1, 0.2, 0.3))
    assert item.material_path == "/World/Mtlx"
    assert [w for w in scene.warnings if "/World/Mtlx" in w and "MaterialX" in w]


def test_primvar_reader_feeds_diffuse_from_the_named_primvar():
    stage = _stage()
    mesh = _two_quads(stage)
    pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("tint", Sdf.ValueTypeNames.Color3fArray,
                                                 UsdGeom.Tokens.uniform)
    pv.Set(Vt.Vec3fArray([Gf.Vec3f(1, 0, 0), Gf.Vec3f(0, 0, 1)]))
    material, surface = _material(stage)
    reader = UsdShade.Shader.Define(stage, "/World/Mat/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float3")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("tint")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
        reader.ConnectableAPI(), "result")
    _bind(mesh.GetPrim(), material)
    item, _ = _item(stage)
    assert np.allclose(item.corner_colors[item.face_index == 1], (0, 0, 1))


def test_geom_subset_bindings_colour_their_faces():
    stage = _stage()
    mesh = _two_quads(stage)
    red, _ = _material(stage, "/World/Red")
    UsdShade.Shader(stage.GetPrimAtPath("/World/Red/Surface")).CreateInput(
        "diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1, 0, 0))
    subset = UsdShade.MaterialBindingAPI(mesh).CreateMaterialBindSubset("second", Vt.IntArray([1]))
    _bind(subset.GetPrim(), red)
    item, _ = _item(stage)
    assert np.allclose(item.corner_colors[item.face_index == 0], 0.18)
    assert np.allclose(item.corner_colors[item.face_index == 1], (1, 0, 0))


def test_texture_inside_a_usdz_package_is_read_through_the_resolver(tmp_path):
    from pxr import UsdUtils

    from usd_plugin.scene import Scene

    _write_image(tmp_path / "tex.png", PIXELS8, "uint8")
    stage = Usd.Stage.CreateNew(str(tmp_path / "shot.usda"))
    UsdGeom.Xform.Define(stage, "/World")
    add_camera(stage)
    _textured(stage, "./tex.png", "raw")
    stage.GetRootLayer().Save()
    package = tmp_path / "shot.usdz"
    assert UsdUtils.CreateNewUsdzPackage(str(tmp_path / "shot.usda"), str(package))
    (tmp_path / "tex.png").unlink()  # only the packaged copy remains
    item = Scene.open(package).snapshot(1.0).meshes[0]
    assert item.texture is not None and item.texture.path.endswith("[tex.png]")
    assert np.allclose(item.texture.image, PIXELS8 / 255.0, atol=1e-6)
