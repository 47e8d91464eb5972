"""Reading ``UsdUVTexture`` image files with OpenImageIO, converted to scene-linear Rec.709.

Snapshot colours are scene-linear Rec.709 (``lin_rec709_scene``, :mod:`usd_plugin.snapshot`).
A texture's source colour space is found in this order (:func:`source_space`):

1. ``inputs:sourceColorSpace = raw``: data (normal, roughness, masks): never converted;
2. the ``colorSpace`` metadata of the ``inputs:file`` attribute (the USD Color User's Guide:
   the space of the asset itself);
3. ``inputs:sourceColorSpace = sRGB``: ``srgb_rec709_scene``;
4. a colour space inherited through ``UsdColorSpaceAPI`` from an ancestor prim;
5. ``auto`` (the fallback): the file's own ``oiio:ColorSpace`` metadata (an EXR's
   ``colorInteropID``; OpenImageIO reports ``srgb_rec709_scene`` for every PNG and JPEG), then
   the OCIO config's file rules on the file name (``wall.ACEScg.exr`` → ACEScg; a space name
   found only inside a word, ``straw.exr`` → ``Raw``, is ignored), then sRGB for an 8-bit file
   and scene-linear Rec.709 for everything else.

Conversion is OpenImageIO's ``colorconvert`` through its bundled OCIO (2.5 in OIIO 3.2) with
the config ``$OCIO``, or ``ocio://default`` (the built-in CG config) where it is unset. Names
may be the config's colour spaces, aliases, roles or USD / colour-interop ids
(``lin_ap1_scene``). A name the config does not know is a one-line warning naming the file and
the space, and the next rule decides. Files inside a usdz package (``pkg.usdz[tex.png]``) are
read through the stage's asset resolver. Images are cached per (resolved path, colour spaces)
so several materials share one array. Precision: OCIO's CPU processor on float32 (its sRGB
curve is within 3e-5 of the IEC 61966-2-1 formula).
"""

from __future__ import annotations

import functools
import os
import re
import tempfile
from dataclasses import dataclass

import numpy as np

# Wrap tokens of UsdUVTexture mapped to Texture.wrap_s / wrap_t ('useMetadata' -> 'repeat').
WRAP_MODES = {"repeat": "repeat", "clamp": "clamp", "mirror": "mirror", "black": "black"}
#: the colour space of every snapshot colour (USD / colour-interop id)
SCENE_LINEAR = "lin_rec709_scene"
SRGB = "srgb_rec709_scene"
RAW = "raw"


def ocio_config_name() -> str:
    """The OCIO config textures are converted with: ``$OCIO``, else ``ocio://default``."""
    return os.environ.get("OCIO") or "ocio://default"


@functools.cache
def _config(name: str):
    import OpenImageIO as oiio

    return oiio.ColorConfig(name)


def config_space(name: str) -> str | None:
    """The config's colour-space name for a name, alias, role or interop id; :data:`RAW` for a
    data space; None when the config does not know it."""
    if not name:
        return None
    if name.lower() in (RAW, "data"):
        return RAW
    config = _config(ocio_config_name())
    resolved = config.resolve(name)
    if resolved not in config.getColorSpaceNames():
        return None
    return RAW if config.isData(resolved) else resolved


def _file_rule(path: str) -> str | None:
    """The space the config's file rules give the file name, or None (only the default rule, or
    a space name matched inside a word: ``straw.exr`` is not ``Raw``)."""
    config = _config(ocio_config_name())
    name = os.path.basename(path.rstrip("]").split("[")[-1])
    if config.filepathOnlyMatchesDefaultRule(name):
        return None
    space = config.getColorSpaceFromFilepath(name)
    if space not in config.getColorSpaceNames():
        return None
    names = [space, *config.getAliases(space)]
    inside = [n for n in names if n.lower() in name.lower()]
    bounded = [n for n in inside if re.search(rf"(?<![A-Za-z0-9]){re.escape(n)}(?![A-Za-z0-9])", name, re.I)]
    if inside and not bounded:
        return None
    return RAW if config.isData(space) else space


@dataclass(frozen=True)
class SourceSpace:
    """Where a texture's colour comes from: ``space`` a config colour space or :data:`RAW`,
    ``why`` the rule that chose it (module doc), ``warnings`` one line per unknown name."""

    space: str
    why: str
    warnings: tuple[str, ...] = ()


def source_space(path: str, token: str, asset_space: str, file_space: str, eight_bit: bool,
                 inherited_space: str = "") -> SourceSpace:
    """The source colour space of texture ``path`` (module doc's order).

    ``token``: ``inputs:sourceColorSpace`` (``raw`` | ``sRGB`` | ``auto``); ``asset_space``: the
    file attribute's ``colorSpace`` ('' when none); ``file_space``: the file's ``oiio:ColorSpace``
    ('' when none); ``eight_bit``: whether the file stores 8-bit integers; ``inherited_space``:
    the ``UsdColorSpaceAPI`` space of an ancestor ('' when none).
    """
    warnings: list[str] = []

    def known(name: str, what: str) -> str | None:
        got = config_space(name)
        if got is None:
            warnings.append(f"texture file {path}: colour space {name!r} ({what}) is not in the OCIO config "
                            f"{ocio_config_name()}: ignored")
        return got

    if token == "raw":
        return SourceSpace(RAW, "sourceColorSpace raw")
    if asset_space and (got := known(asset_space, "colorSpace metadata")):
        return SourceSpace(got, "colorSpace metadata", tuple(warnings))
    if token == "sRGB":
        return SourceSpace(config_space(SRGB) or RAW, "sourceColorSpace sRGB", tuple(warnings))
    if token not in ("auto", "") and (got := known(token, "sourceColorSpace")):
        return SourceSpace(got, "sourceColorSpace", tuple(warnings))
    if inherited_space and (got := known(inherited_space, "UsdColorSpaceAPI")):
        return SourceSpace(got, "UsdColorSpaceAPI", tuple(warnings))
    if file_space and (got := known(file_space, "file metadata oiio:ColorSpace")):
        return SourceSpace(got, "file metadata", tuple(warnings))
    if got := _file_rule(path):
        return SourceSpace(got, "file rule", tuple(warnings))
    if eight_bit:
        return SourceSpace(config_space(SRGB) or RAW, "8-bit file", tuple(warnings))
    return SourceSpace(config_space(SCENE_LINEAR) or RAW, "default", tuple(warnings))


def to_rgb(pixels: np.ndarray) -> np.ndarray:
    """(h, w, c) -> (h, w, 3): grey (1 or 2 channels) is replicated, alpha and extras dropped."""
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.shape[2] < 3:
        return np.repeat(pixels[..., :1], 3, axis=2)
    return pixels[..., :3]


def convert(rgb: np.ndarray, space: str) -> np.ndarray | str:
    """(h, w, 3) float32 from ``space`` to scene-linear Rec.709 through OCIO (a copy), or an
    error message; :data:`RAW` and the target itself are returned unchanged."""
    import OpenImageIO as oiio

    rgb = np.ascontiguousarray(rgb, dtype=np.float32)
    target = config_space(SCENE_LINEAR)
    if space == RAW or target is None or _config(ocio_config_name()).equivalent(space, target):
        return rgb
    out = oiio.ImageBufAlgo.colorconvert(oiio.ImageBuf(rgb), space, target, False, "", "", ocio_config_name())
    if out.has_error:
        return out.geterror().replace("\n", " ")
    return np.ascontiguousarray(out.get_pixels(oiio.FLOAT).reshape(rgb.shape), dtype=np.float32)


@dataclass(frozen=True)
class _File:
    pixels: np.ndarray  # (h, w, c) float32 in file units (integers scaled to [0, 1])
    eight_bit: bool
    color_space: str  # oiio:ColorSpace, '' when the file says nothing


def _read_file(path: str) -> _File | str:
    """The file's pixels and what it says about them, or an error message."""
    import OpenImageIO as oiio

    inp = oiio.ImageInput.open(path)
    if inp is None:
        return oiio.geterror() or "cannot open"
    try:
        spec = inp.spec()
        pixels = inp.read_image(0, 0, 0, spec.nchannels, "float")
        if pixels is None:
            return inp.geterror() or "cannot read pixels"
        eight_bit = spec.format.basetype in (oiio.UINT8, oiio.INT8)
        space = str(spec.getattribute("oiio:ColorSpace") or "")
        return _File(np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, -1), eight_bit, space)
    finally:
        inp.close()


def _read_packaged(resolved: str) -> _File | str:
    """Read a package-relative asset (``a.usdz[b.png]``) via Ar into a temporary file."""
    from pxr import Ar

    asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
    if asset is None:
        return "cannot open packaged asset"
    suffix = os.path.splitext(resolved.rstrip("]"))[1]
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "texture" + suffix)
        with open(path, "wb") as f:
            f.write(bytes(asset.GetBuffer()))
        return _read_file(path)


@dataclass(frozen=True)
class DecodedTexture:
    """(h, w, 3) float32 scene-linear Rec.709 ``image`` (row 0 = top of the file, read-only), the
    :class:`SourceSpace` it was converted from, and warnings to pass on (one line each)."""

    image: np.ndarray
    source: SourceSpace
    warnings: tuple[str, ...] = ()


class TextureCache:
    """Decoded texture images keyed by (resolved path, the colour-space inputs)."""

    def __init__(self):
        self._images: dict[tuple[str, str, str, str], DecodedTexture | str] = {}

    def image(self, resolved: str, color_space: str, asset_space: str = "",
              inherited_space: str = "") -> DecodedTexture | str:
        """The decoded texture, or an error message (a missing, unreadable or unconvertible file).

        ``color_space``: ``inputs:sourceColorSpace``; ``asset_space``: the file attribute's
        ``colorSpace`` metadata, ``inherited_space`` an ancestor's ``UsdColorSpaceAPI`` space
        ('' when none).
        """
        key = (resolved, color_space, asset_space, inherited_space)
        if key not in self._images:
            self._images[key] = self._decode(*key)
        return self._images[key]

    @staticmethod
    def _decode(resolved: str, color_space: str, asset_space: str, inherited_space: str) -> DecodedTexture | str:
        got = _read_packaged(resolved) if "[" in resolved and resolved.endswith("]") else _read_file(resolved)
        if isinstance(got, str):
            return got
        source = source_space(resolved, color_space, asset_space, got.color_space, got.eight_bit, inherited_space)
        img = convert(to_rgb(got.pixels), source.space)
        if isinstance(img, str):
            return f"OCIO cannot convert it from {source.space!r}: {img}"
        img.setflags(write=False)
        return DecodedTexture(img, source, source.warnings)
