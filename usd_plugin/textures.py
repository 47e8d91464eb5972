"""Reading ``UsdUVTexture`` image files with OpenImageIO, decoded to scene-linear RGB.

``inputs:sourceColorSpace``: ``sRGB`` applies the sRGB EOTF (IEC 61966-2-1), ``raw`` keeps the
values, ``auto`` is sRGB for 8-bit files and raw for everything else. Files inside a usdz
package (``pkg.usdz[tex.png]``) are read through the stage's asset resolver.
Images are cached per (resolved path, colour space) so several materials share one array.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

# Wrap tokens of UsdUVTexture mapped to Texture.wrap_s / wrap_t ('useMetadata' -> 'repeat').
WRAP_MODES = {"repeat": "repeat", "clamp": "clamp", "mirror": "mirror", "black": "black"}


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    """sRGB EOTF on encoded values in [0, 1] (float32 in, float32 out)."""
    x = np.asarray(x, dtype=np.float32)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def to_rgb(pixels: np.ndarray) -> np.ndarray:
    """(h, w, c) -> (h, w, 3): grey (1 or 2 channels) is replicated, alpha and extras dropped."""
    if pixels.ndim == 2:
        pixels = pixels[..., None]
    if pixels.shape[2] < 3:
        return np.repeat(pixels[..., :1], 3, axis=2)
    return pixels[..., :3]


def decode(pixels: np.ndarray, eight_bit: bool, color_space: str) -> np.ndarray:
    """Scene-linear (h, w, 3) float32 from file values (h, w, c) already scaled to [0, 1]."""
    rgb = to_rgb(np.asarray(pixels, dtype=np.float32))
    if color_space == "sRGB" or (color_space not in ("raw", "sRGB") and eight_bit):
        return srgb_to_linear(rgb)
    return np.ascontiguousarray(rgb, dtype=np.float32)


def _read_file(path: str) -> tuple[np.ndarray, bool] | str:
    """(pixels (h, w, c) float32 in file units, whether 8-bit) or an error message."""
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
        return np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, -1), eight_bit
    finally:
        inp.close()


def _read_packaged(resolved: str) -> tuple[np.ndarray, bool] | str:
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


class TextureCache:
    """Decoded texture images keyed by (resolved path, colour space)."""

    def __init__(self):
        self._images: dict[tuple[str, str], np.ndarray | str] = {}

    def image(self, resolved: str, color_space: str) -> np.ndarray | str:
        """(h, w, 3) float32 scene-linear image, row 0 = top of the file, or an error message."""
        key = (resolved, color_space)
        if key not in self._images:
            if "[" in resolved and resolved.endswith("]"):
                got = _read_packaged(resolved)
            else:
                got = _read_file(resolved)
            if isinstance(got, str):
                self._images[key] = got
            else:
                img = decode(got[0], got[1], color_space)
                img.setflags(write=False)
                self._images[key] = img
        return self._images[key]
