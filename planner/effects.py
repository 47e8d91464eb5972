"""Which distribution effects a render has, and why the others are off (paper §4.1, DESIGN.md).

``--effects auto`` turns on what the scene needs: depth of field when the camera has an
aperture (fStop > 0 and a focus distance), motion blur when something moves inside the shutter
interval, soft shadows when an area light shades the scene. An explicit list (``dof,mb``) is
checked: an effect the scene cannot have is an error naming the camera / attribute.
Chromatic aberration (``aberration``) has no USD attribute, so ``auto`` never turns it on; ask
for it by name. Spectral caustics (``caustics``, §4.2.3) are on with ``auto`` when a dielectric
(:attr:`usd_plugin.snapshot.MeshItem.dielectric`) and a light that casts caustics through it
(rect, disk, sphere, distant) shade the scene. Each effect owns sample-domain dimensions:
``time`` (mb), ``lens_u, lens_v`` (dof), ``light_u, light_v`` (shadows), ``wavelength``
(aberration, caustics: one dimension for both).
"""

from __future__ import annotations

from dataclasses import dataclass

from planner.shading import area_lights
from usd_plugin.errors import MinwarpError

EFFECT_NAMES = ("dof", "mb", "shadows", "aberration", "caustics")
EFFECT_DIMENSIONS = {
    "mb": ("time",),
    "dof": ("lens_u", "lens_v"),
    "shadows": ("light_u", "light_v"),
    "aberration": ("wavelength",),
    "caustics": ("wavelength",),
}


@dataclass(frozen=True)
class Effects:
    """The effects of one render and the shutter interval (absolute USD time codes)."""

    dof: bool
    mb: bool
    shadows: bool
    shutter: tuple[float, float]
    skipped: tuple[tuple[str, str], ...] = ()  # (effect, reason) for effects left out
    aberration: bool = False
    caustics: bool = False

    @property
    def root_time(self) -> float:
        """Time code of the root sample: the shutter centre."""
        return 0.5 * (self.shutter[0] + self.shutter[1])

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e for e in EFFECT_NAMES if getattr(self, e))

    @property
    def dimensions(self) -> tuple[str, ...]:
        """Active sample-domain dimensions, in DESIGN.md order."""
        dims = []
        for e in ("mb", "dof", "shadows", "aberration", "caustics"):
            if getattr(self, e):
                dims.extend(d for d in EFFECT_DIMENSIONS[e] if d not in dims)
        return tuple(dims)


def parse_effects(text: str) -> str | tuple[str, ...]:
    """``auto`` | ``none`` | a comma list of :data:`EFFECT_NAMES`; MinwarpError otherwise."""
    text = text.strip().lower()
    if text in ("auto", "none"):
        return text
    names = tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
    bad = [n for n in names if n not in EFFECT_NAMES]
    if bad or not names:
        raise MinwarpError(f"--effects {text!r}: expected auto, none or a list of {', '.join(EFFECT_NAMES)}")
    return names


def resolve_effects(scene, camera: str | None, frame: float, request: str = "auto", shading: str = "lit") -> Effects:
    """Decide the effects of rendering ``frame`` of ``scene`` through ``camera``.

    ``request`` is a string for :func:`parse_effects` or its result.
    """
    req = parse_effects(request) if isinstance(request, str) else request
    cam = scene.camera_at(frame, camera)
    shutter = (frame + cam.shutter_open, frame + cam.shutter_close)
    if shutter[1] < shutter[0]:
        raise MinwarpError(
            f"{cam.prim_path}: shutter:close ({cam.shutter_close}) is before shutter:open ({cam.shutter_open})"
        )
    root = scene.snapshot(0.5 * (shutter[0] + shutter[1]), camera, base_time=frame)
    why_not = {
        "dof": _why_no_dof(root.camera),
        "mb": _why_no_mb(scene, camera, shutter, cam),
        "shadows": _why_no_shadows(root, shading),
        "aberration": None,
        "caustics": _why_no_caustics(root, shading),
    }
    if req == "none":
        on = {e: False for e in EFFECT_NAMES}
        skipped = tuple((e, "--effects none") for e in EFFECT_NAMES)
    elif req == "auto":
        why_not["aberration"] = "no chromatic aberration unless asked for (--effects ...,aberration) → no wavelength dimension"
        on = {e: why_not[e] is None for e in EFFECT_NAMES}
        if on["caustics"]:  # the wavelength dimension is there, for the caustics alone
            why_not["aberration"] = "no chromatic aberration unless asked for (--effects ...,aberration)"
        skipped = tuple((e, why_not[e]) for e in EFFECT_NAMES if why_not[e] is not None)
    else:
        for e in req:
            if why_not[e] is not None:
                raise MinwarpError(f"--effects {e} is impossible: {why_not[e]}")
        on = {e: e in req for e in EFFECT_NAMES}
        skipped = tuple((e, "not requested") for e in EFFECT_NAMES if e not in req)
    return Effects(on["dof"], on["mb"], on["shadows"], shutter, skipped, on["aberration"], on["caustics"])


def _why_no_dof(cam) -> str | None:
    if cam.f_stop <= 0.0:
        return f"{cam.prim_path}.fStop is 0 → no lens dimensions (pinhole)"
    if cam.focus_distance <= 0.0:
        return f"{cam.prim_path}.focusDistance is {cam.focus_distance} → no lens dimensions"
    return None


def _why_no_mb(scene, camera, shutter, cam) -> str | None:
    if shutter[1] <= shutter[0]:
        return (
            f"{cam.prim_path} has an empty shutter interval (shutter:open = shutter:close = "
            f"{cam.shutter_open}) → no time dimension"
        )
    if not scene.has_motion(shutter[0], shutter[1], camera):
        return f"nothing moves in the shutter interval [{shutter[0]}, {shutter[1]}] → no time dimension"
    return None


def _why_no_shadows(root, shading: str) -> str | None:
    if shading not in ("lit", "gi"):
        return f"--shading {shading} has no lights → no light dimensions"
    if not area_lights(root):
        return "no area light (only point, distant or dome lights) → no light dimensions"
    return None


def _why_no_caustics(root, shading: str) -> str | None:
    from planner.caustics import CAUSTIC_LIGHT_KINDS, dielectric_items

    if shading not in ("lit", "gi"):
        return f"--shading {shading} has no lights → no caustics"
    if not dielectric_items(root).any():
        return "no dielectric (a UsdPreviewSurface with opacity < 1 and ior > 1) → no caustics"
    if not any(l.kind in CAUSTIC_LIGHT_KINDS for l in root.lights):
        return "no rect, disk, sphere or distant light → no caustics"
    return None
