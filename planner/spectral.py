"""Spectral helpers (paper §4.2.3, §4.2.5): wavelength samples, CIE colour matching, dispersion.

The ``wavelength`` dimension's sample ``w`` in [-1, 1] is the wavelength
``lambda = 550 + 150 w`` nm (400 nm blue at -1, 700 nm red at +1; :data:`LAMBDA_MIN`,
:data:`LAMBDA_MAX`), the convention of the lens aberration (:mod:`planner.flow.aberration`).

Colour: a sample at ``lambda`` contributes to linear Rec.709 RGB through the CIE 1931 2-degree
colour matching functions, here the multi-lobe analytic fit of Wyman, Sloan and Shirley 2013
("Simple Analytic Approximations to the CIE XYZ Color Matching Functions", JCGT 2(2), Eq. 2-4:
no data file), taken to linear Rec.709 (D65 white) by the sRGB matrix; negative components
(spectral colours lie outside the Rec.709 gamut) are clipped to 0, and each channel is divided
by its mean over a uniform ``w`` in [-1, 1], so a flat spectrum averages to white (1, 1, 1)
exactly (:func:`wavelength_rgb`).

Dispersion: the two-term Cauchy model ``n(lambda) = A + B / lambda^2`` through the material's
``n_d`` (at the helium d line, 587.56 nm) and Abbe number ``V_d = (n_d - 1) / (n_F - n_C)``
(F 486.13 nm, C 656.27 nm) (:func:`cauchy_ior`). Float64 throughout.
"""

from __future__ import annotations

import numpy as np

LAMBDA_MIN = 400.0  # nm, wavelength sample -1
LAMBDA_MAX = 700.0  # nm, wavelength sample +1
LAMBDA_D = 587.5618  # nm, helium d line (n_d)
LAMBDA_F = 486.1327  # nm, hydrogen F line
LAMBDA_C = 656.2725  # nm, hydrogen C line
#: wavelength bins of the spectral caustic (``--wavelength-bins``) by default
DEFAULT_WAVELENGTH_BINS = 8

#: CIE XYZ -> linear Rec.709 (IEC 61966-2-1, D65)
REC709_FROM_XYZ = np.array([
    [3.2404542, -1.5371385, -0.4985314],
    [-0.9692660, 1.8760108, 0.0415560],
    [0.0556434, -0.2040259, 1.0572252],
])

#: Wyman-Sloan-Shirley 2013 multi-lobe fit: per channel (weight, mu, sigma below mu, sigma above) in nm
_LOBES = (
    ((1.056, 599.8, 37.9, 31.0), (0.362, 442.0, 16.0, 26.7), (-0.065, 501.1, 20.4, 26.2)),
    ((0.821, 568.8, 46.9, 40.5), (0.286, 530.9, 16.3, 31.1)),
    ((1.217, 437.0, 11.8, 36.0), (0.681, 459.0, 26.0, 13.8)),
)
#: nodes of the midpoint rule that normalises :func:`wavelength_rgb` (its mean is 1 to ~1e-9)
_NORMALISATION_NODES = 1 << 16


def wavelength_nm(w) -> np.ndarray:
    """Wavelength sample(s) in [-1, 1] -> wavelength in nm (float64, same shape)."""
    return 0.5 * (LAMBDA_MIN + LAMBDA_MAX) + 0.5 * (LAMBDA_MAX - LAMBDA_MIN) * np.asarray(w, np.float64)


def wavelength_sample(nm) -> np.ndarray:
    """Inverse of :func:`wavelength_nm`."""
    return (np.asarray(nm, np.float64) - 0.5 * (LAMBDA_MIN + LAMBDA_MAX)) / (0.5 * (LAMBDA_MAX - LAMBDA_MIN))


def cie_xyz(nm) -> np.ndarray:
    """(n, 3) CIE 1931 2-degree colour matching functions x, y, z at wavelengths (n,) in nm."""
    lam = np.atleast_1d(np.asarray(nm, np.float64))
    out = np.zeros(lam.shape + (3,))
    for c, lobes in enumerate(_LOBES):
        for a, mu, s1, s2 in lobes:
            t = (lam - mu) / np.where(lam < mu, s1, s2)
            out[..., c] += a * np.exp(-0.5 * t * t)
    return out


def _rgb_unnormalised(w) -> np.ndarray:
    return np.clip(cie_xyz(wavelength_nm(w)) @ REC709_FROM_XYZ.T, 0.0, None)


_MEAN_RGB = _rgb_unnormalised((np.arange(_NORMALISATION_NODES) + 0.5) / _NORMALISATION_NODES * 2.0 - 1.0).mean(axis=0)


def wavelength_rgb(w) -> np.ndarray:
    """(n, 3) non-negative linear Rec.709 weight of wavelength samples ``w`` (n,) in [-1, 1].

    The CIE response of the sample's wavelength (module docstring) per channel divided by its
    mean over a uniform ``w``: averaging every wavelength of a white light gives (1, 1, 1).
    """
    return _rgb_unnormalised(np.atleast_1d(np.asarray(w, np.float64))) / _MEAN_RGB


def bin_centres(k: int = DEFAULT_WAVELENGTH_BINS) -> np.ndarray:
    """(k,) wavelength samples at the centres of k equal bins of [-1, 1] (400-700 nm)."""
    k = check_bins(k)
    return (np.arange(k) + 0.5) / k * 2.0 - 1.0


def check_bins(k) -> int:
    """``--wavelength-bins`` as an int >= 1, else a one-line MinwarpError."""
    from usd_plugin.errors import MinwarpError

    if not (isinstance(k, (int, np.integer)) and k >= 1):
        raise MinwarpError(f"--wavelength-bins {k}: must be an integer >= 1")
    return int(k)


def cauchy_coefficients(n_d: float, abbe: float) -> tuple[float, float]:
    """(A, B nm^2) of ``n(lambda) = A + B / lambda^2`` through ``n_d`` with Abbe number ``abbe``.

    ``abbe`` 0 (or inf) means no dispersion: B = 0.
    """
    if not abbe or not np.isfinite(abbe):
        return float(n_d), 0.0
    b = (n_d - 1.0) / (abbe * (LAMBDA_F**-2 - LAMBDA_C**-2))
    return float(n_d - b / LAMBDA_D**2), float(b)


def cauchy_ior(nm, n_d: float, abbe: float) -> np.ndarray:
    """Index of refraction at wavelengths ``nm`` (any shape) of a glass (n_d, V_d) (Cauchy)."""
    a, b = cauchy_coefficients(n_d, abbe)
    lam = np.asarray(nm, np.float64)
    return a + b / (lam * lam)
