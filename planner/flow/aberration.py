"""Aberration flow (paper §4.2.5): transverse chromatic aberration as wavelength-scaled radial distortion.

``x' = c + (x - c) (1 + lambda_s (alpha r + beta r^2))`` with c the image centre, r the distance
from it in units of the half image diagonal (so alpha, beta are resolution-independent) and
``lambda_s`` the ``wavelength`` sample in [-1, 1] (-1 blue, +1 red). Depth is unchanged.
"""

from __future__ import annotations

import numpy as np

#: default distortion coefficients: ~0.5 % radial shift at the image corner for lambda = 1
DEFAULT_ALPHA = 0.003
DEFAULT_BETA = 0.002


def aberrate(screen: np.ndarray, width: int, height: int, wavelength: float, alpha=DEFAULT_ALPHA, beta=DEFAULT_BETA) -> np.ndarray:
    """(n, 3) screen positions (pixels) + depth → the same after radial distortion at ``wavelength``."""
    c = np.array([0.5 * width, 0.5 * height])
    half_diag = 0.5 * np.hypot(width, height)
    d = screen[:, :2] - c
    r = np.linalg.norm(d, axis=-1, keepdims=True) / half_diag
    out = screen.copy()
    out[:, :2] = c + d * (1.0 + wavelength * (alpha * r + beta * r * r))
    return out
