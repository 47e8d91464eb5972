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


def aberrate(screen: np.ndarray, width: int, height: int, wavelength: float, alpha=DEFAULT_ALPHA, beta=DEFAULT_BETA,
             frame: tuple[float, float] | None = None) -> np.ndarray:
    """(n, 3) screen positions (pixels) + depth → the same after radial distortion at ``wavelength``.

    ``width x height`` is the image the positions are in; ``frame`` (default: the image) the
    output frame centred in it, whose half diagonal is the unit of r: an image widened by a
    guard band (:mod:`planner.guard`) is distorted as its frame is.
    """
    fw, fh = (width, height) if frame is None else frame
    c = np.array([0.5 * width, 0.5 * height])
    half_diag = 0.5 * np.hypot(fw, fh)
    d = screen[:, :2] - c
    r = np.linalg.norm(d, axis=-1, keepdims=True) / half_diag
    out = screen.copy()
    out[:, :2] = c + d * (1.0 + wavelength * (alpha * r + beta * r * r))
    return out


def undistort(screen_xy: np.ndarray, width: int, height: int, wavelength, alpha=DEFAULT_ALPHA, beta=DEFAULT_BETA, iterations: int = 8) -> np.ndarray:
    """Inverse of :func:`aberrate` on (n, 2) screen positions: where a pixel's ray leaves the lens.

    Solves ``rho = r (1 + lambda (alpha r + beta r^2))`` for r by Newton's method (monotone for
    the small coefficients used here); ``wavelength`` is a scalar or (n,). Float64.
    """
    c = np.array([0.5 * width, 0.5 * height])
    half_diag = 0.5 * np.hypot(width, height)
    d = (np.asarray(screen_xy, np.float64) - c) / half_diag
    rho = np.linalg.norm(d, axis=-1)
    lam = np.broadcast_to(np.asarray(wavelength, np.float64), rho.shape)
    r = rho.copy()
    for _ in range(iterations):
        g = r * (1.0 + lam * (alpha * r + beta * r * r)) - rho
        dg = 1.0 + lam * (2.0 * alpha * r + 3.0 * beta * r * r)
        r = r - g / dg
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(rho > 0.0, r / rho, 1.0)
    return c + d * half_diag * scale[:, None]


def wavelength_tint(wavelength) -> np.ndarray:
    """(n, 3) linear RGB weight of wavelength samples in [-1, 1] (-1 blue 400 nm, +1 red 700 nm).

    The CIE 1931 response of the sample's wavelength in linear Rec.709, normalised so that its
    mean over a uniform wavelength is (1, 1, 1): averaging all wavelength samples of a white
    surface gives white (:func:`planner.spectral.wavelength_rgb`).
    """
    from planner.spectral import wavelength_rgb

    return wavelength_rgb(wavelength)
