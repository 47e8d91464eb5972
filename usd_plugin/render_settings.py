"""The stage's render settings (UsdRender): the resolution and camera a shot renders with.

As usdrecord and husk do, a stage's ``RenderSettings`` prim gives the image size and the camera
unless the command line sets them (``--res``, ``--camera``). The prim is the one named by
``--render-settings PATH``, else by the stage's ``renderSettingsPrimPath`` metadata
(``UsdRender.Settings.GetStageRenderSettings``), else the stage's only RenderSettings prim;
several without a choice is an error listing them. The first RenderProduct of its ``products``
overrides what it authors itself (``resolution``, ``camera``, ``pixelAspectRatio``), as the
UsdRender schema specifies for products.

Only square pixels are supported (``pixelAspectRatio`` 1; the camera model maps pixels to the
film back isotropically): another value is a one-line error naming the attribute.
"""

from __future__ import annotations

from dataclasses import dataclass

from usd_plugin.errors import MinwarpError


@dataclass(frozen=True)
class RenderSettingsInfo:
    """What a RenderSettings prim (``path``) asks for: ``resolution`` (W, H) in pixels,
    ``camera`` prim path (None when it names none)."""

    path: str
    resolution: tuple[int, int]
    camera: str | None


def read_render_settings(stage, path: str | None = None) -> RenderSettingsInfo | None:
    """The render settings of ``stage`` (module doc), or None when it has none and ``path`` is None."""
    from pxr import Usd, UsdRender

    where = stage.GetRootLayer().identifier
    if path:
        prim = stage.GetPrimAtPath(path)
        if not prim or not prim.IsA(UsdRender.Settings):
            raise MinwarpError(f"{where}: --render-settings {path}: no RenderSettings prim there")
    else:
        settings = UsdRender.Settings.GetStageRenderSettings(stage)
        prim = settings.GetPrim() if settings else None
        if not prim:
            found = [p for p in Usd.PrimRange.Stage(stage) if p.IsA(UsdRender.Settings)]
            if not found:
                return None
            if len(found) > 1:
                names = ", ".join(str(p.GetPath()) for p in found[:5])
                raise MinwarpError(f"{where}: {len(found)} RenderSettings prims ({names}): choose one with "
                                   "--render-settings PATH (or author renderSettingsPrimPath)")
            prim = found[0]
    settings = UsdRender.Settings(prim)
    sources = [UsdRender.SettingsBase(prim)]
    products = settings.GetProductsRel().GetForwardedTargets()
    if products:
        product = stage.GetPrimAtPath(products[0])
        if product and product.IsA(UsdRender.Product):
            sources.insert(0, UsdRender.SettingsBase(product))

    def first(get):
        for base in sources:
            attr = get(base)
            if attr and attr.HasAuthoredValue():
                return attr, attr.Get()
        attr = get(sources[-1])
        return attr, attr.Get() if attr else None

    res_attr, res = first(lambda b: b.GetResolutionAttr())
    aspect_attr, aspect = first(lambda b: b.GetPixelAspectRatioAttr())
    if res is None or int(res[0]) < 1 or int(res[1]) < 1 or int(res[0]) * int(res[1]) > 1 << 26:
        raise MinwarpError(f"{where}: {res_attr.GetPath()}: resolution {res} is not W, H >= 1 with W*H <= 67M")
    if aspect is not None and abs(float(aspect) - 1.0) > 1e-6:
        raise MinwarpError(f"{where}: {aspect_attr.GetPath()} = {float(aspect):g}: only square pixels "
                           "(pixelAspectRatio 1) are supported")
    camera = None
    for base in sources:
        targets = base.GetCameraRel().GetForwardedTargets()
        if targets:
            camera = str(targets[0])
            break
    return RenderSettingsInfo(str(prim.GetPath()), (int(res[0]), int(res[1])), camera)
