"""The sample domain (paper §4.1; DESIGN.md "Sample domain").

Named dimensions from a closed set, each mapped to [-1, 1]: ``time`` (shutter open..close),
``lens_u, lens_v`` (the unit disk of the aperture through the concentric map), ``light_u,
light_v`` (the area lights' parametrisation), ``wavelength``, ``view_u, view_v`` (stereo
baseline / light-field grid). The root sample is ``s = 0``. A dimension the scene does not need
is not in the domain; ``skipped`` says why.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DIMENSION_NAMES = ("time", "lens_u", "lens_v", "light_u", "light_v", "wavelength", "view_u", "view_v")


@dataclass(frozen=True)
class SampleDomain:
    """Active dimensions (in :data:`DIMENSION_NAMES` order) and their ranges."""

    names: tuple[str, ...]
    lo: tuple[float, ...] = ()
    hi: tuple[float, ...] = ()
    skipped: tuple[tuple[str, str], ...] = field(default=())  # (name, reason)

    def __post_init__(self):
        unknown = [n for n in self.names if n not in DIMENSION_NAMES]
        if unknown:
            raise ValueError(f"unknown sample dimensions {unknown}; expected a subset of {DIMENSION_NAMES}")
        order = [DIMENSION_NAMES.index(n) for n in self.names]
        if order != sorted(order) or len(set(order)) != len(order):
            raise ValueError(f"sample dimensions {self.names} are not in canonical order {DIMENSION_NAMES}")
        if not self.lo:
            object.__setattr__(self, "lo", (-1.0,) * len(self.names))
        if not self.hi:
            object.__setattr__(self, "hi", (1.0,) * len(self.names))
        if not (len(self.lo) == len(self.hi) == len(self.names)):
            raise ValueError("SampleDomain: names, lo and hi differ in length")

    @property
    def n_d(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def to_json(self) -> dict:
        return {
            "domain": [{"name": n, "lo": lo, "hi": hi} for n, lo, hi in zip(self.names, self.lo, self.hi)],
            "skipped_dimensions": [{"name": n, "reason": r} for n, r in self.skipped],
        }

    def contains(self, s: np.ndarray) -> np.ndarray:
        """(n,) bool: whether samples (n, n_d) lie in the domain box."""
        s = np.atleast_2d(s)
        return np.all((s >= np.asarray(self.lo)) & (s <= np.asarray(self.hi)), axis=-1)
