"""Final images: scene-linear RGBA EXR with the colour space tagged, and sRGB PNG previews.

RGBA is premultiplied: RGB is the pixel's average radiance over all its samples (misses count
as black), A the fraction of samples that hit a surface (coverage), which is what a compositor
needs to merge the render over a plate. The EXR carries ``oiio:ColorSpace = lin_rec709_scene``
(the colour-interop attribute); the PNG is sRGB-encoded, clamped to [0, 1].
``write_exr`` writes one file atomically (:mod:`flowschema.atomic`); the ``encode_*`` functions
write straight to the path they are given, for callers that commit several files at once
(:func:`gpu.outputs.write_outputs`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from flowschema.atomic import write_atomically
from usd_plugin.errors import MinwarpError

LINEAR_COLORSPACE = "lin_rec709_scene"


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """sRGB OETF of linear values, clamped to [0, 1] first; float64 out."""
    x = np.clip(np.asarray(linear, np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB EOTF: encoded [0, 1] → linear, float64."""
    x = np.asarray(encoded, np.float64)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def write_exr(path, rgba: np.ndarray, metadata: dict[str, str] | None = None) -> Path:
    """Write (H, W, 4) float RGBA as a float32 ZIP EXR tagged scene-linear Rec.709, atomically."""
    return write_atomically(path, lambda tmp: encode_exr(tmp, rgba, metadata))


def encode_exr(path, rgba: np.ndarray, metadata: dict | None = None) -> None:
    """:func:`write_exr`'s file, written in place at ``path`` (no temporary, no rename).

    ``metadata`` values are written as strings, except a (4, 4) array (an OpenEXR ``M44f``, e.g.
    ``worldToCamera``; row-vector convention, as Imath) and a list of strings (``stringvector``,
    e.g. ``multiView``): :func:`set_attribute`."""
    rgba = np.ascontiguousarray(rgba, np.float32)
    h, w, c = rgba.shape
    spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
    spec.channelnames = ("R", "G", "B", "A")[:c]
    if c == 4:
        spec.alpha_channel = 3
    spec.attribute("compression", "zip")
    spec.attribute("oiio:ColorSpace", LINEAR_COLORSPACE)
    for k, v in (metadata or {}).items():
        set_attribute(spec, k, v)
    write_images(Path(path), [spec], [rgba])


def set_attribute(spec, name: str, value) -> None:
    """One header attribute on an OpenImageIO spec: a (4, 4) array as a matrix (EXR ``M44f``), a
    list / tuple of strings as ``string[n]`` (EXR ``stringvector``), anything else as a string."""
    if isinstance(value, np.ndarray) and value.shape == (4, 4):
        spec.attribute(name, oiio.TypeDesc("matrix"), tuple(float(x) for x in value.ravel()))
    elif isinstance(value, (list, tuple)) and value and all(isinstance(x, str) for x in value):
        spec.attribute(name, oiio.TypeDesc(f"string[{len(value)}]"), tuple(value))
    else:
        spec.attribute(name, str(value))


def encode_png(path, rgba: np.ndarray, attributes: dict[str, str] | None = None) -> None:
    """sRGB 8-bit PNG preview of linear premultiplied RGBA (composited over black), with extra string
    ``attributes``, written in place at ``path``."""
    rgba = np.asarray(rgba, np.float64)
    out = np.round(srgb_encode(rgba[..., :3]) * 255.0).astype(np.uint8)
    h, w = out.shape[:2]
    spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
    spec.attribute("oiio:ColorSpace", "srgb_rec709_scene")
    for k, v in (attributes or {}).items():
        spec.attribute(k, v)
    write_images(Path(path), [spec], [out])


def write_images(path: Path, specs: list, pixels: list[np.ndarray]) -> None:
    """Write subimages ``specs[i]`` / ``pixels[i]`` to ``path`` with OpenImageIO, in place.

    Every OpenImageIO result is checked, ``close()`` included: on a full disk the last buffered
    bytes only fail there. MinwarpError (one line) on any failure.
    """
    out = oiio.ImageOutput.create(str(path))
    if out is None:
        raise MinwarpError(f"{path}: cannot write image ({oiio.geterror()})")
    ok = True
    try:
        for k, (spec, px) in enumerate(zip(specs, pixels)):
            if k == 0:
                ok = out.open(str(path), specs) if len(specs) > 1 else out.open(str(path), spec)
            else:
                ok = out.open(str(path), spec, "AppendSubimage")
            ok = ok and out.write_image(px)
            if not ok:
                break
    finally:
        closed = out.close()
    if not (ok and closed):
        raise MinwarpError(f"{path}: OpenImageIO failed ({out.geterror() or oiio.geterror() or 'no reason given'})")


def read_rgba(path) -> np.ndarray:
    """(H, W, 4) float32 from any image OpenImageIO reads (alpha 1 when absent)."""
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise MinwarpError(f"{path}: cannot read image ({oiio.geterror()})")
    try:
        px = inp.read_image(oiio.FLOAT)
    finally:
        inp.close()
    if px.ndim == 2:
        px = px[..., None]
    if px.shape[2] >= 4:
        return px[..., :4].astype(np.float32)
    rgb = np.repeat(px, 3, axis=2) if px.shape[2] == 1 else px[..., :3]
    return np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=2).astype(np.float32)


def preview_path(path) -> Path:
    """The PNG preview written beside an EXR: ``name.exr`` → ``name.png``."""
    return Path(path).with_suffix(".png")
