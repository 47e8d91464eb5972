"""The sample domain of a shot (paper §4.1): which dimensions it has, and why the others are off.

Dimensions come from the effects (:mod:`planner.effects`: ``time`` for motion blur,
``lens_u, lens_v`` for depth of field, ``light_u, light_v`` for soft shadows, ``wavelength``
for chromatic aberration and spectral caustics) and from the views the outputs need (``view_u`` for a stereo pair,
``view_u, view_v`` for a light field). Each maps to [-1, 1]; a dimension the shot does not
need is left out with its reason (DESIGN.md "Skip what the scene doesn't need").
"""

from __future__ import annotations

from flowschema.domain import DIMENSION_NAMES, SampleDomain
from planner.effects import EFFECT_DIMENSIONS, Effects

VIEW_KINDS = ("none", "stereo", "lightfield")


def build_domain(effects: Effects, views: str = "none") -> SampleDomain:
    """The :class:`SampleDomain` of ``effects`` plus the view dimensions of ``views``."""
    if views not in VIEW_KINDS:
        raise ValueError(f"views must be one of {VIEW_KINDS}")
    active = set(effects.dimensions)
    skipped: list[tuple[str, str]] = []
    for effect, reason in effects.skipped:
        for dim in EFFECT_DIMENSIONS[effect]:
            if dim not in active and dim not in (d for d, _ in skipped):  # wavelength: aberration or caustics
                skipped.append((dim, reason))
    if views in ("stereo", "lightfield"):
        active.add("view_u")
    if views == "lightfield":
        active.add("view_v")
    if "view_u" not in active:
        skipped.append(("view_u", "single view (no stereo or light-field output) → no view dimensions"))
    if "view_v" not in active:
        skipped.append(("view_v", "no light-field output → no vertical view dimension"))
    names = tuple(n for n in DIMENSION_NAMES if n in active)
    return SampleDomain(names, skipped=tuple(skipped))
