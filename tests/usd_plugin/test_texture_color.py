"""Textures are read in their colour space and converted to scene-linear Rec.709 through OCIO
(usd_plugin.textures): file names, file metadata, sourceColorSpace, colorSpace metadata."""

from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from tests.usd_plugin.stages import add_camera, add_quad, item_by_path, new_stage, scene_of

#: ACEScg (AP1, D60) -> linear Rec.709 (D65, Bradford), as published with the ACES reference
#: (e.g. colour-science's RGB_COLOURSPACE_ACESCG to sRGB); independent of OCIO
AP1_TO_REC709 = np.array([[1.70505, -0.62179, -0.08326],
                          [-0.13026, 1.14080, -0.01055],
                          [-0.02400, -0.12897, 1.15297]])
ACESCG = np.array([0.5, 0.2, 0.1], np.float32)
PIXELS8 = np.array([[[0, 64, 128], [255, 32, 16]], [[200, 100, 50], [10, 20, 30]]], np.uint8)


def _srgb_eotf(x):
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def write_image(path, pixels: np.ndarray, fmt: str, color_space: str | None = None):
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    if color_space:
        spec.attribute("oiio:ColorSpace", color_space)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    assert out.write_image(pixels)
    out.close()
    return path


def textured_quad(stage, name: str, tex_path, source_color_space=None, asset_space=None, x=0.0):
    """/World/<name>: a unit quad at x, its diffuse colour from ``tex_path``."""
    mesh = add_quad(stage, f"/World/{name}")
    UsdGeom.XformCommonAPI(mesh).SetTranslate(Gf.Vec3d(x, 0.0, 0.0))
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    st.Set(Vt.Vec2fArray([Gf.Vec2f(0, 0), Gf.Vec2f(1, 0), Gf.Vec2f(1, 1), Gf.Vec2f(0, 1)]))
    material = UsdShade.Material.Define(stage, f"/World/Looks/{name}")
    surface = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    tex = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/Tex")
    tex.CreateIdAttr("UsdUVTexture")
    file_input = tex.CreateInput("file", Sdf.ValueTypeNames.Asset)
    file_input.Set(str(tex_path))
    if asset_space:
        file_input.GetAttr().SetColorSpace(asset_space)
    if source_color_space:
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(source_color_space)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
    reader = UsdShade.Shader.Define(stage, f"/World/Looks/{name}/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.ConnectableAPI(), "rgb")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    return mesh


def _image(tmp_path, name, pixels, fmt, file_space=None, source=None, asset_space=None, setup=None):
    """The decoded texture image of a quad textured with a file written as given, and the warnings."""
    path = write_image(tmp_path / name, pixels, fmt, file_space)
    stage = new_stage()
    add_camera(stage)
    textured_quad(stage, "M", path, source, asset_space)
    if setup:
        setup(stage)
    scene = scene_of(stage)
    item = item_by_path(scene.snapshot(1.0), "/World/M")
    assert item.texture is not None
    return item.texture.image, scene.warnings


def _flat(rgb):
    return np.broadcast_to(np.asarray(rgb, np.float32), (2, 2, 3)).copy()


def test_acescg_file_rule_converts_to_rec709(tmp_path):
    got, warnings = _image(tmp_path, "albedo.ACEScg.exr", _flat(ACESCG), "half")
    np.testing.assert_allclose(got[0, 0], AP1_TO_REC709 @ ACESCG, atol=2e-3)  # half-float input
    assert not warnings
    # the same file under a name without a colour space is read as it is (scene-linear Rec.709)
    plain, _ = _image(tmp_path, "albedo.exr", _flat(ACESCG), "half")
    np.testing.assert_allclose(plain[0, 0], ACESCG, atol=1e-3)


def test_exr_colour_interop_metadata_converts(tmp_path):
    got, _ = _image(tmp_path, "tagged.exr", _flat(ACESCG), "float", file_space="lin_ap1_scene")
    np.testing.assert_allclose(got[0, 0], AP1_TO_REC709 @ ACESCG, atol=2e-4)


def test_raw_is_never_converted_whatever_the_name_or_metadata(tmp_path):
    got, _ = _image(tmp_path, "normal.ACEScg.exr", _flat(ACESCG), "float", file_space="lin_ap1_scene",
                    source="raw", asset_space="lin_ap1_scene")
    np.testing.assert_array_equal(got[0, 0], ACESCG)
    png, _ = _image(tmp_path, "rough.png", PIXELS8, "uint8", source="raw")
    np.testing.assert_allclose(png, PIXELS8 / 255.0, atol=1e-6)


def test_color_space_metadata_of_the_file_attribute_wins_over_the_file(tmp_path):
    got, _ = _image(tmp_path, "t.exr", _flat(ACESCG), "float", file_space="lin_rec709_scene",
                    asset_space="lin_ap1_scene")
    np.testing.assert_allclose(got[0, 0], AP1_TO_REC709 @ ACESCG, atol=2e-4)
    # and over an sRGB token: the PNG is declared linear Rec.709
    png, _ = _image(tmp_path, "t.png", PIXELS8, "uint8", source="sRGB", asset_space="lin_rec709_scene")
    np.testing.assert_allclose(png, PIXELS8 / 255.0, atol=1e-6)


def test_color_space_inherited_through_color_space_api(tmp_path):
    def setup(stage):
        Usd.ColorSpaceAPI.Apply(stage.GetPrimAtPath("/World")).CreateColorSpaceNameAttr("lin_ap1_scene")

    got, _ = _image(tmp_path, "inherit.exr", _flat(ACESCG), "float", setup=setup)
    np.testing.assert_allclose(got[0, 0], AP1_TO_REC709 @ ACESCG, atol=2e-4)


@pytest.mark.parametrize("name, fmt, scale", [("drawing.png", "uint8", 255.0), ("t16.png", "uint16", 65535.0),
                                              ("t8.tif", "uint8", 255.0)])
def test_integer_files_in_auto_mode_are_srgb(tmp_path, name, fmt, scale):
    # 'drawing' holds the name 'Raw' of a colour space inside a word: not a file rule;
    # PNG says sRGB in its metadata at any depth; an 8-bit TIFF says nothing and is sRGB by depth
    pixels = PIXELS8.astype(np.uint16) * 257 if fmt == "uint16" else PIXELS8
    got, warnings = _image(tmp_path, name, pixels, fmt)
    np.testing.assert_allclose(got, _srgb_eotf(pixels / scale), atol=5e-5)
    assert not warnings


def test_unknown_colour_space_warns_naming_the_file_and_the_space(tmp_path):
    got, warnings = _image(tmp_path, "odd.exr", _flat(ACESCG), "float", asset_space="not_a_space")
    np.testing.assert_allclose(got[0, 0], ACESCG, atol=1e-6)  # the next rule: scene-linear
    lines = [w for w in warnings if "not_a_space" in w]
    assert len(lines) == 1 and "odd.exr" in lines[0] and "\n" not in lines[0]


def test_reference_and_render_show_each_texture_in_rec709(tmp_path):
    """End to end: ``minwarp reference`` and ``minwarp render`` of three quads filling the frame,
    an ACEScg EXR, an sRGB PNG and a raw PNG, albedo: each pixel is the texture's Rec.709 value."""
    from flowschema.images import read_rgba
    from tools import cli

    stage = Usd.Stage.CreateNew(str(tmp_path / "colour.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.Xform.Define(stage, "/World")
    cam = UsdGeom.Camera.Define(stage, "/World/Cam")
    cam.CreateFocalLengthAttr(50.0)
    cam.CreateHorizontalApertureAttr(36.0 * 3.0 / 7.0)  # 3 units wide at distance 7
    cam.CreateVerticalApertureAttr(36.0 * 1.0 / 7.0)
    cam.AddTranslateOp().Set(Gf.Vec3d(1.5, 0.5, 7.0))
    srgb8 = np.full((2, 2, 3), (200, 100, 50), np.uint8)
    textured_quad(stage, "Aces", write_image(tmp_path / "a.ACEScg.exr", _flat(ACESCG), "float"), x=0.0)
    textured_quad(stage, "Srgb", write_image(tmp_path / "b.png", srgb8, "uint8"), "sRGB", x=1.0)
    textured_quad(stage, "Raw", write_image(tmp_path / "c.png", srgb8, "uint8"), "raw", x=2.0)
    stage.GetRootLayer().Save()
    expected = [AP1_TO_REC709 @ ACESCG, _srgb_eotf(np.array([200, 100, 50]) / 255.0), np.array([200, 100, 50]) / 255.0]
    common = [str(tmp_path / "colour.usda"), "--res", "24x8", "--shading", "albedo", "--effects", "none"]
    assert cli.main(["reference", *common, "--spp", "4", "-o", str(tmp_path / "ref.exr")]) == 0
    assert cli.main(["render", *common, "--backend", "cpu", "-o", str(tmp_path / "render.exr")]) == 0
    for name in ("ref.exr", "render.exr"):
        img = read_rgba(tmp_path / name)
        for k, rgb in enumerate(expected):
            np.testing.assert_allclose(img[4, 8 * k + 4, :3], rgb, atol=2e-4, err_msg=f"{name} quad {k}")


def test_mean_colour_of_a_large_texture_is_exact(tmp_path):
    # the per-face colour of a textured item is the texture's mean: summed in float64, as float32
    # sums of 1 M texels drift by percents
    path = write_image(tmp_path / "big.exr", np.full((1024, 1024, 3), 0.6, np.float32), "half")
    stage = new_stage()
    add_camera(stage)
    textured_quad(stage, "M", path)
    item = item_by_path(scene_of(stage).snapshot(1.0), "/World/M")
    np.testing.assert_allclose(item.corner_colors, np.float16(0.6), atol=1e-5)
