"""Diffuse albedo of a gprim: bound UsdPreviewSurface, UsdUVTexture, or ``displayColor``.

Order of precedence (as a Hydra renderer reads the stage):

1. the material bound for the ``full`` purpose (falling back to all-purpose bindings, per
   ``UsdShade.MaterialBindingAPI.ComputeBoundMaterial``), its universal-render-context surface;
   a ``UsdPreviewSurface``'s ``inputs:diffuseColor``: a constant, a ``UsdUVTexture``
   (see :mod:`usd_plugin.textures`), or a ``UsdPrimvarReader_float3`` of a primvar;
2. otherwise (no material, a MaterialX-only or non-preview surface, a missing texture file or
   texture coordinates) ``primvars:displayColor`` at any interpolation;
3. otherwise neutral grey 0.18.

Authored colours are taken as scene-linear Rec.709; textures are converted to it from their
colour space (:mod:`usd_plugin.textures`: ``sourceColorSpace``, the file attribute's
``colorSpace``, the file's metadata and name, through OCIO). ``GeomSubset`` material bindings (family
``materialBind``) give per-face colours; a texture applies to the whole item only when every
face uses it (otherwise its mean colour is used per face, with a warning).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from pxr import Sdf, Usd, UsdShade

from .errors import SceneError
from .geometry import Triangulation
from .primvars import corner_values, find_primvar, uniform_corner_values
from .snapshot import Dielectric, Texture
from .textures import WRAP_MODES, TextureCache

GREY = (0.18, 0.18, 0.18)  # UsdPreviewSurface's diffuseColor fallback, scene-linear
PREVIEW_IOR = 1.5  # UsdPreviewSurface's inputs:ior fallback
#: attribute of a Material (MinwarpDielectricAPI_1 in schema.usda) with its glass's Abbe number
ABBE_ATTRIBUTE = "minwarp:abbeNumber"
#: Abbe numbers accepted besides 0 (no dispersion): optical glasses lie within ~17-95
ABBE_RANGE = (5.0, 200.0)
_FALLBACK = "using the diffuseColor value, else displayColor"


@dataclass(frozen=True)
class Appearance:
    """Static shading inputs of one render item (read once at open)."""

    corner_colors: np.ndarray  # (M, 3, 3) float32, scene-linear albedo
    corner_uvs: np.ndarray | None = None  # (M, 3, 2) float32
    texture: Texture | None = None
    material_path: str | None = None
    dielectric: Dielectric | None = None


@dataclass(frozen=True)
class _TextureSpec:
    shader: str
    asset: str  # as authored
    resolved: str  # '' when the resolver did not find it
    color_space: str  # inputs:sourceColorSpace
    asset_space: str  # colorSpace metadata of the file attribute ('' when none)
    inherited_space: str  # UsdColorSpaceAPI space of an ancestor ('' when none)
    st_primvar: str | None
    st_transform: tuple | None  # (scale (2,), rotation degrees, translation (2,))
    channel: str  # 'rgb', 'r', 'g', 'b', 'a'
    scale: tuple
    bias: tuple
    wrap: tuple[str, str]


def _value(inp: UsdShade.Input):
    """The value an input gets: authored, or through connections to an interface input."""
    if not inp:
        return None
    for attr in inp.GetValueProducingAttributes():
        if UsdShade.Input.IsInput(attr):
            return attr.Get()
    return inp.Get()


def _source(inp: UsdShade.Input):
    """(shader, output name) an input is connected to (through node graphs), or None."""
    if not inp:
        return None
    for attr in inp.GetValueProducingAttributes():
        if UsdShade.Output.IsOutput(attr):
            return UsdShade.Shader(attr.GetPrim()), UsdShade.Output(attr).GetBaseName()
    return None


def _color_spaces(inp: UsdShade.Input) -> tuple[str, str]:
    """(``colorSpace`` metadata of the attribute that gives ``inp`` its value, the space it
    inherits through ``UsdColorSpaceAPI``); '' where there is none."""
    if not inp:
        return "", ""
    attrs = [a for a in inp.GetValueProducingAttributes() if UsdShade.Input.IsInput(a)] or [inp.GetAttr()]
    attr = attrs[0]
    own = str(attr.GetColorSpace() or "") if attr.HasColorSpace() else ""
    return own, str(Usd.ColorSpaceAPI.ComputeColorSpaceName(attr, None) or "") if not own else ""


def _shader_id(shader: UsdShade.Shader) -> str:
    return str(shader.GetIdAttr().Get() or "")


class MaterialReader:
    """Turns material bindings into :class:`Appearance`; warnings go to ``warn`` once each."""

    def __init__(self, textures: TextureCache, warn: Callable[[str], None], time: float, strict: bool = False):
        self._textures = textures
        self._warn_fn = warn
        self._said: set[str] = set()
        self._time = time  # frames, where static shading inputs are read
        self._strict = strict  # a missing / unreadable texture file is a SceneError, not a warning

    def _warn(self, msg: str) -> None:
        if msg not in self._said:
            self._said.add(msg)
            self._warn_fn(msg)

    def _missing_asset(self, msg: str) -> None:
        """A texture file that is missing or unreadable: SceneError when strict, else a warning
        that the fallback colour is used."""
        if self._strict:
            raise SceneError(f"--strict: {msg}")
        self._warn(f"{msg}: {_FALLBACK}")

    # -- material -> spec ---------------------------------------------------------------
    def _diffuse_spec(self, material: UsdShade.Material):
        """('constant', rgb) | ('primvar', name, fallback) | ('texture', spec, constant) | None.

        ``fallback`` / ``constant`` (rgb or None) are used when the primvar / texture is unusable.
        """
        mpath = material.GetPath()
        shader, _, _ = material.ComputeSurfaceSource()
        if not shader:
            if any(o.GetBaseName().startswith("mtlx:") for o in material.GetOutputs()):
                self._warn(
                    f"material {mpath} has only a MaterialX surface (usd-core cannot load "
                    "MaterialX): using displayColor"
                )
            else:
                self._warn(f"material {mpath} has no universal surface shader: using displayColor")
            return None
        sid = _shader_id(shader)
        if sid != "UsdPreviewSurface":
            self._warn(f"material {mpath} surface {shader.GetPath()} is {sid!r}, not "
                       "UsdPreviewSurface: using displayColor")
            return None
        diffuse = shader.GetInput("diffuseColor")
        src = _source(diffuse)
        if src is None:
            value = _value(diffuse)
            return ("constant", tuple(value) if value is not None else GREY)
        node, output = src
        nid = _shader_id(node)
        if nid == "UsdUVTexture":
            constant = diffuse.Get() if diffuse.GetAttr().HasAuthoredValue() else None
            return ("texture", self._texture_spec(node, output), constant)
        if nid.startswith("UsdPrimvarReader_"):
            fallback = _value(node.GetInput("fallback"))
            return ("primvar", str(_value(node.GetInput("varname")) or ""), fallback)
        self._warn(f"material {mpath}: diffuseColor comes from {node.GetPath()} ({nid!r}), "
                   "which is not supported: using displayColor")
        return None

    def _st_source(self, tex: UsdShade.Shader):
        """(primvar name, transform) feeding a texture's ``st`` (through UsdTransform2d)."""
        transform = None
        src = _source(tex.GetInput("st"))
        if src is not None and _shader_id(src[0]) == "UsdTransform2d":
            t2d = src[0]
            transform = (
                tuple(_value(t2d.GetInput("scale")) or (1.0, 1.0)),
                float(_value(t2d.GetInput("rotation")) or 0.0),
                tuple(_value(t2d.GetInput("translation")) or (0.0, 0.0)),
            )
            src = _source(t2d.GetInput("in"))
        if src is None:
            self._warn(f"texture {tex.GetPath()} has no st connection: using primvar 'st'")
            return "st", transform
        if not _shader_id(src[0]).startswith("UsdPrimvarReader_"):
            self._warn(f"texture {tex.GetPath()}: st from {src[0].GetPath()} is not supported")
            return None, transform
        return str(_value(src[0].GetInput("varname")) or "st"), transform

    def _texture_spec(self, tex: UsdShade.Shader, output: str) -> _TextureSpec:
        asset = _value(tex.GetInput("file"))
        asset_space, inherited_space = _color_spaces(tex.GetInput("file"))
        authored = asset.path if isinstance(asset, Sdf.AssetPath) else str(asset or "")
        resolved = asset.resolvedPath if isinstance(asset, Sdf.AssetPath) else ""
        st, transform = self._st_source(tex)

        def wrap(name):
            token = str(_value(tex.GetInput(name)) or "useMetadata")
            return WRAP_MODES.get(token, "repeat")

        return _TextureSpec(
            shader=str(tex.GetPath()),
            asset=authored,
            resolved=resolved,
            color_space=str(_value(tex.GetInput("sourceColorSpace")) or "auto"),
            asset_space=asset_space,
            inherited_space=inherited_space,
            st_primvar=st,
            st_transform=transform,
            channel=output,
            scale=tuple(_value(tex.GetInput("scale")) or (1.0, 1.0, 1.0, 1.0))[:3],
            bias=tuple(_value(tex.GetInput("bias")) or (0.0, 0.0, 0.0, 0.0))[:3],
            wrap=(wrap("wrapS"), wrap("wrapT")),
        )

    def _spec_for(self, prim: Usd.Prim):
        """(material path, spec) for the material bound to ``prim`` (or a GeomSubset)."""
        material, rel = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial(
            UsdShade.Tokens.full
        )
        if not material:
            if rel and rel.GetTargets():
                self._warn(f"{prim.GetPath()}: bound material {rel.GetTargets()[0]} does not "
                           "exist: using displayColor")
            return None, None
        return str(material.GetPath()), self._diffuse_spec(material)

    # -- spec -> colours ----------------------------------------------------------------
    def _texture(self, spec: _TextureSpec, prim: Usd.Prim, corners) -> tuple | None:
        """(Texture, corner uvs) or None (with a warning) when the texture cannot be used."""
        if not spec.asset:
            self._warn(f"texture {spec.shader} has no inputs:file: {_FALLBACK}")
            return None
        if not spec.resolved:
            self._missing_asset(f"texture file {spec.asset!r} of {spec.shader} is missing")
            return None
        if "<UDIM>" in spec.asset:
            self._warn(f"texture {spec.asset!r} of {spec.shader}: UDIM is not supported")
            return None
        decoded = self._textures.image(spec.resolved, spec.color_space, spec.asset_space, spec.inherited_space)
        if isinstance(decoded, str):
            self._missing_asset(f"texture file {spec.resolved} of {spec.shader} cannot be read ({decoded})")
            return None
        for line in decoded.warnings:
            self._warn(line)
        image = decoded.image
        uvs = corners(spec.st_primvar) if spec.st_primvar else None
        if uvs is None or uvs.shape[2] < 2:
            self._warn(f"{prim.GetPath()}: no texture coordinates {spec.st_primvar!r} for "
                       f"{spec.shader}: {_FALLBACK}")
            return None
        uvs = _apply_transform(uvs[..., :2], spec.st_transform)
        if spec.channel in ("r", "g", "b"):
            image = np.repeat(image[..., "rgb".index(spec.channel)][..., None], 3, axis=2)
        tex = Texture(
            path=spec.resolved,
            image=image,
            wrap_s=spec.wrap[0],
            wrap_t=spec.wrap[1],
            scale=np.asarray(spec.scale, np.float32),
            bias=np.asarray(spec.bias, np.float32),
        )
        return tex, uvs

    def _colors(self, spec, prim, corners, m) -> tuple[np.ndarray, tuple | None]:
        """(M, 3, 3) float32 colours and an optional (Texture, uvs) for one spec."""
        if spec is not None and spec[0] == "constant":
            return _broadcast(spec[1], m), None
        if spec is not None and spec[0] == "primvar":
            got = corners(spec[1]) if spec[1] else None
            if got is not None:
                return _rgb(got), None
            if spec[2] is not None:
                return _broadcast(spec[2], m), None
        if spec is not None and spec[0] == "texture":
            got = self._texture(spec[1], prim, corners)
            if got is not None:
                tex, uvs = got
                # summed in float64: float32 sums over a 2048^2 texture drift by 5 %
                mean = tex.image.reshape(-1, 3).mean(axis=0, dtype=np.float64) * tex.scale + tex.bias
                return _broadcast(mean, m), got
            if spec[2] is not None:
                return _broadcast(spec[2], m), None
        display = corners("displayColor")
        return (_rgb(display) if display is not None else _broadcast(GREY, m)), None

    def appearance(self, prim: Usd.Prim, tri: Triangulation | None, m: int,
                   n_faces: int = 0, n_points: int = 0) -> Appearance:
        """Appearance of a gprim with ``m`` triangles; ``tri`` is None for implicit prims."""
        t = self._time

        def corners(name):
            pv = find_primvar(prim, name)
            if pv is None:
                return None
            if tri is None:
                return uniform_corner_values(pv, m, t)
            got, why = corner_values(pv, tri, n_faces, n_points, t)
            if why:
                self._warn(f"{prim.GetPath()}.primvars:{name} {why}: ignored")
            return got

        mat_path, spec = self._spec_for(prim)
        colors, textured = self._colors(spec, prim, corners, m)
        if tri is not None:
            colors, textured = self._subsets(prim, tri, corners, colors, textured, spec)
        colors.setflags(write=False)
        glass = self.dielectric(prim.GetStage().GetPrimAtPath(mat_path)) if mat_path else None
        if textured is None:
            return Appearance(colors, None, None, mat_path, glass)
        return Appearance(colors, textured[1], textured[0], mat_path, glass)

    def dielectric(self, material_prim: Usd.Prim) -> Dielectric | None:
        """The :class:`Dielectric` of a Material prim: its UsdPreviewSurface has ``inputs:opacity``
        < 1 and ``inputs:ior`` > 1 (fallback 1.5), its dispersion ``minwarp:abbeNumber`` (0 if
        not authored). None for an opaque or non-preview surface. A value out of range is a
        :class:`SceneError` naming the prim and attribute."""
        material = UsdShade.Material(material_prim)
        if not material:
            return None
        shader, _, _ = material.ComputeSurfaceSource()
        if not shader or _shader_id(shader) != "UsdPreviewSurface":
            return None
        where = shader.GetPath()
        opacity = _number(shader.GetInput("opacity"), 1.0, f"{where}.inputs:opacity")
        if not 0.0 <= opacity <= 1.0:
            raise SceneError(f"{where}.inputs:opacity = {opacity:g}: must be in [0, 1]")
        ior = _number(shader.GetInput("ior"), PREVIEW_IOR, f"{where}.inputs:ior")
        if not ior >= 1.0:
            raise SceneError(f"{where}.inputs:ior = {ior:g}: an index of refraction must be >= 1")
        attr = material_prim.GetAttribute(ABBE_ATTRIBUTE)
        abbe = 0.0
        if attr and attr.HasAuthoredValue():
            value = attr.Get(self._time)
            try:
                abbe = float(value)
            except (TypeError, ValueError):
                raise SceneError(f"{material_prim.GetPath()}.{ABBE_ATTRIBUTE} = {value!r}: must be a number") from None
            lo, hi = ABBE_RANGE
            if not (abbe == 0.0 or lo <= abbe <= hi):
                raise SceneError(f"{material_prim.GetPath()}.{ABBE_ATTRIBUTE} = {abbe:g}: must be 0 (no dispersion) "
                                 f"or in [{lo:g}, {hi:g}]")
        if opacity >= 1.0 or ior <= 1.0:
            return None
        return Dielectric(str(material_prim.GetPath()), ior, abbe)

    def _subsets(self, prim, tri, corners, colors, textured, base_spec):
        """Per-face colours from GeomSubset material bindings (family ``materialBind``)."""
        subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets()
        if not subsets:
            return colors, textured
        colors = colors.copy()
        keep_texture = textured is not None
        for subset in subsets:
            _, spec = self._spec_for(subset.GetPrim())
            if spec is None:
                continue
            faces = np.asarray(subset.GetIndicesAttr().Get(self._time) or [], np.int64)
            sel = np.isin(tri.face_index, faces)
            if not sel.any():
                continue
            sub_colors, sub_tex = self._colors(spec, prim, corners, tri.count)
            colors[sel] = sub_colors[sel]
            if spec != base_spec:
                keep_texture = False
        if textured is not None and not keep_texture:
            self._warn(f"{prim.GetPath()}: GeomSubsets bind different materials; textures are "
                       "replaced by their mean colour")
        return colors, textured if keep_texture else None


def _number(inp: UsdShade.Input, fallback: float, where: str) -> float:
    """A float input's value (``fallback`` if unauthored); SceneError naming ``where`` if not finite."""
    value = _value(inp) if inp else None
    if value is None:
        return float(fallback)
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{where} = {value!r}: must be a number") from None
    if not np.isfinite(out):
        raise SceneError(f"{where} = {out}: must be finite")
    return out


def _apply_transform(uv: np.ndarray, transform) -> np.ndarray:
    """UsdTransform2d: ``R(rotation) (uv * scale) + translation``; uv (M, 3, 2) float32."""
    if transform is None:
        return np.ascontiguousarray(uv, dtype=np.float32)
    scale, rot, trans = transform
    a = np.deg2rad(rot)
    c, s = np.cos(a), np.sin(a)
    p = uv * np.asarray(scale, np.float32)
    out = np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], -1)
    return (out + np.asarray(trans, np.float32)).astype(np.float32)


def _broadcast(rgb, m: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(rgb, np.float32)[:3], (m, 3, 3)).copy()


def _rgb(values: np.ndarray) -> np.ndarray:
    """(M, 3, k) -> (M, 3, 3) float32 (grey replicated, extra channels dropped)."""
    if values.shape[2] >= 3:
        return np.ascontiguousarray(values[..., :3], dtype=np.float32)
    return np.repeat(values[..., :1], 3, axis=2).astype(np.float32)
