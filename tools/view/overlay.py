"""Text drawn into the viewer's image: the status strip under the viewport and the key help
(Pillow, the font it bundles; :data:`KEYS` is also what ``minwarp view --help`` lists)."""

from __future__ import annotations

#: (keys, what they do), shown by 'h' and in ``--help``
KEYS = (
    ("1-7", "mode: beauty, left, right, anaglyph (stereo), LDI layer, depth, flow"),
    ("left / right", "scrub: light-field view, upsampled frame, LDI layer or flow sample"),
    ("click", "focus on the surface under the pointer (re-plans, no re-shading)"),
    ("[ / ]", "f-stop down / up one stop (re-plans)"),
    ("- / =", "exposure down / up half a stop"),
    ("a", "A/B: the reference (--reference) against the replay"),
    ("o", "OCIO display (--ocio-display / --ocio-view) or the previews' sRGB encoding"),
    ("s", "save the viewport as a PNG beside the output"),
    ("h", "this help"),
    ("q / esc", "quit"),
)
STRIP_HEIGHT = 34


def keys_help() -> str:
    return "keys: " + "; ".join(f"{k}: {v}" for k, v in KEYS)


def strip(width: int, lines: list[str]):
    """(STRIP_HEIGHT, width, 3) uint8: up to two lines of light text on dark grey."""
    import numpy as np
    from PIL import Image, ImageDraw, ImageFont

    img = Image.new("RGB", (width, STRIP_HEIGHT), (32, 32, 32))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    for k, line in enumerate(lines[:2]):
        draw.text((4, 3 + 15 * k), line, fill=(230, 230, 230), font=font)
    return np.asarray(img, np.uint8)


def help_panel(image):
    """``image`` (H, W, 3) uint8 darkened, with :data:`KEYS` written over it."""
    import numpy as np
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray((image.astype(np.float32) * 0.25).astype(np.uint8))
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    for k, (key, what) in enumerate(KEYS):
        draw.text((6, 6 + 14 * k), f"{key:>12}  {what}", fill=(255, 255, 255), font=font)
    return np.asarray(img, np.uint8)
