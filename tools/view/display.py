"""What the viewer's pixels mean: the PNG previews' sRGB encoding, or an OCIO display / view.

By default the viewport shows what the PNG previews hold (:func:`flowschema.images.srgb_encode`
of the exposed, scene-linear Rec.709 image, clipped to [0, 1]), so a screenshot equals the
render's PNG. ``minwarp view --ocio-display D --ocio-view V`` shows it through an OCIO display
transform instead (OpenImageIO's ``ociodisplay`` with its bundled OCIO): the config is ``$OCIO``
or, where that is unset, ``ocio://default`` (the built-in CG config, the one textures are read
with, :func:`usd_plugin.textures.ocio_config_name`), the source space its "Linear Rec.709
(sRGB)" (``lin_srgb``), which is what minwarp's images hold. With one of the two names given the
other is the config's default (display "sRGB - Display", view "ACES 2.0 - SDR 100 nits (Rec.709)"
in the built-in config). Names are checked against the config when the viewer opens. Precision:
OCIO's CPU processor on float32; the result is rounded to 8 bits for the window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usd_plugin.errors import MinwarpError

#: the OCIO colour space of minwarp's images (scene-linear Rec.709), and the role naming it
LINEAR_REC709 = "Linear Rec.709 (sRGB)"
LINEAR_REC709_ROLE = "lin_srgb"


@dataclass(frozen=True)
class OcioDisplay:
    """An OCIO display / view pair of ``config`` (a path or ``ocio://`` URI)."""

    display: str
    view: str
    config: str
    source: str = LINEAR_REC709

    @property
    def label(self) -> str:
        return f"OCIO {self.display} / {self.view}"

    def encode(self, linear: np.ndarray) -> np.ndarray:
        """(H, W, 3) float linear Rec.709 -> (H, W, 3) uint8 through the display transform."""
        import OpenImageIO as oiio

        img = np.ascontiguousarray(linear, np.float32)
        h, w = img.shape[:2]
        buf = oiio.ImageBuf(oiio.ImageSpec(w, h, 3, oiio.FLOAT))
        buf.set_pixels(oiio.ROI(), img)
        out = oiio.ImageBufAlgo.ociodisplay(buf, self.display, self.view, fromspace=self.source,
                                            colorconfig=self.config)
        if out.has_error:
            raise MinwarpError(f"OCIO display {self.display!r} / view {self.view!r}: {out.geterror()}")
        rgb = np.asarray(out.get_pixels(oiio.FLOAT), np.float64).reshape(h, w, -1)[..., :3]
        return np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)


def ocio_display(display: str | None, view: str | None) -> OcioDisplay | None:
    """The display transform of ``--ocio-display`` / ``--ocio-view`` (None when neither is given:
    the previews' sRGB encoding); a name the config does not have is one line naming the choices."""
    if display is None and view is None:
        return None
    import OpenImageIO as oiio

    from usd_plugin.textures import ocio_config_name

    config_name = ocio_config_name()
    config = oiio.ColorConfig(config_name)
    error = config.geterror()
    if error:
        raise MinwarpError(f"OCIO config {config_name}: {error}")
    displays = list(config.getDisplayNames())
    display = display if display is not None else config.getDefaultDisplayName()
    if display not in displays:
        raise MinwarpError(f"--ocio-display {display!r}: the OCIO config {config_name} has {', '.join(displays)}")
    views = list(config.getViewNames(display))
    view = view if view is not None else config.getDefaultViewName(display)
    if view not in views:
        raise MinwarpError(f"--ocio-view {view!r}: display {display!r} of {config_name} has {', '.join(views)}")
    source = config.resolve(LINEAR_REC709_ROLE)
    if source not in config.getColorSpaceNames():
        source = LINEAR_REC709
    if source not in config.getColorSpaceNames():
        raise MinwarpError(f"OCIO config {config_name} has no {LINEAR_REC709!r} colour space for minwarp's images")
    return OcioDisplay(display, view, config_name, source)
